"""Simulated CiA 402 drives and robot cell, as real CANopen peers on a CAN bus.

- :class:`drivers.sim.cell.SimCell`: n drives + the robot's physics on one bus.
- :class:`drivers.sim.drive.SimDrive`: one drive (``canopen.LocalNode`` from any EDS).
  Its layers: :mod:`~drivers.sim.drive_core`, :mod:`~drivers.sim.drive_motion`,
  :mod:`~drivers.sim.drive_pdo`, :mod:`~drivers.sim.drive_sdo`.
- :mod:`drivers.sim.physics`: servo lag, ``rnea`` + rotor inertia + friction.
- :mod:`drivers.sim.truth`: the true parameters (``true_params.toml``).
- :mod:`drivers.sim.faults`: fault injection (``kind:node=N:at=K``).
- :mod:`drivers.sim.slcan_bridge`: a loopback TCP server speaking slcan.

Import the submodules you need; this package imports nothing heavy.
"""
