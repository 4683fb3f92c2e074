"""Simulated CiA 402 drives and robot cell, as real CANopen peers on a CAN bus.

- :class:`drivers.sim.cell.SimCell`: n drives + the robot's physics on one bus.
- :class:`drivers.sim.drive.SimDrive`: one drive (``canopen.LocalNode`` from any EDS).
  Its layers: :mod:`~drivers.sim.drive_core`, :mod:`~drivers.sim.drive_motion`,
  :mod:`~drivers.sim.drive_pdo`, :mod:`~drivers.sim.drive_sdo`.
- :mod:`drivers.sim.plant`: the robot as a physical plant (forward dynamics of the
  truth under :mod:`drivers.sim.cascade`, each drive's CSP position / velocity / current
  loops); :mod:`drivers.sim.effects`: what makes its data unlike the model, presets.
- :mod:`drivers.sim.physics`: the physics protocol; kinematic servo lag (``ServoPhysics``,
  and ``RobotPhysics``: lag + ``rnea``, the simulator before the plant).
- :mod:`drivers.sim.truth`: the true parameters (``true_params.toml``).
- :mod:`drivers.sim.faults`: fault injection (``kind:node=N:at=K``).
- :mod:`drivers.sim.slcan_bridge`: a loopback TCP server speaking slcan.

Import the submodules you need; this package imports nothing heavy.
"""
