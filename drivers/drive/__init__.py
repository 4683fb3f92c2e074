"""One CiA 402 servo drive over canopen, and the vocabulary of its object dictionary.

- :mod:`~drivers.drive.cia402`: :class:`CiA402Drive`, configuration and the power state
  machine (:mod:`~drivers.drive.states`: states, modes, controlwords, statusword);
- :mod:`~drivers.drive.pdo`: the process data layout chosen from the drive's dictionary;
- :mod:`~drivers.drive.units`, :mod:`~drivers.drive.encoder`, :mod:`~drivers.drive.torque`:
  position units, counts <-> radians, current or torque readings -> joint torque;
- :mod:`~drivers.drive.emcy`: CiA 301 / 402 emergency codes explained;
- :mod:`~drivers.drive.commissioning`: expected identity and DCF values;
- :mod:`~drivers.drive.lss`: CiA 305 LSS, master side.

Nothing here knows of other drives or of the SYNC loop.
"""
