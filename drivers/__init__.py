"""CANopen CiA 402 servo drives, bus interfaces and the simulated cell's drives."""
