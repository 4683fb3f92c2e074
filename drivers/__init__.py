"""CANopen CiA 402 servo drives of one robot cell, the CAN buses they hang on, and their simulation.

The package is laid out by concern, from the wire up (each folder's ``__init__`` says what
it holds):

- :mod:`drivers.bus`: CAN bus backends chosen by name, and the bus's health;
- :mod:`drivers.drive`: one CiA 402 drive over canopen (state machine, PDO layout, units,
  encoder, torque chain, EMCY codes, commissioning, LSS);
- :mod:`drivers.cycle`: the SYNC master loop and its parts (who sends SYNC, which cycle an
  answer belongs to, the checks and the hand-out of each cycle, the setpoint guard);
- :mod:`drivers.cell`: the n drives of one robot on one bus (:class:`DriveCell`): bring-up,
  supervision both ways, the stop path, the bus scan;
- :mod:`drivers.realtime`: the optional real-time settings a run is made under;
- :mod:`drivers.sim`: simulated drives and robot, real CANopen peers on a bus.

:mod:`drivers.errors` (the exception tree's drive branch) and :mod:`drivers.spec` (frozen
descriptions of a bus and a joint's drive) are the vocabulary every folder shares.
"""
