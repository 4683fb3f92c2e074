"""The n CiA 402 drives of one robot on one CAN bus, from bring-up to the controlled stop.

- :mod:`~drivers.cell.drive_cell`: :class:`DriveCell`, the bus, the drives and the
  notifier side; it owns its SYNC loop (:mod:`drivers.cycle`);
- :mod:`~drivers.cell.bringup`: the steps of ``connect()`` and ``start()``;
- :mod:`~drivers.cell.supervision`, :mod:`~drivers.cell.heartbeat`: the drives watch the
  master, the master watches the drives;
- :mod:`~drivers.cell.stopping`: the stop path;
- :mod:`~drivers.cell.scan`: who is on the bus (``daq bus scan``).
"""
