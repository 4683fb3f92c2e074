"""The SYNC master loop of a cell and the parts it is built from.

- :mod:`~drivers.cycle.loop`: :class:`SyncLoop`, the cycle loop of a master-produced SYNC;
  :mod:`~drivers.cycle.echo_loop` the loop when the bus produces the SYNC;
- :mod:`~drivers.cycle.producer`: who sends the SYNC frames;
- :mod:`~drivers.cycle.receive`: the loop thread reading the bus itself while it waits;
- :mod:`~drivers.cycle.answers`, :mod:`~drivers.cycle.echo_book`: which cycle a TPDO answers;
- :mod:`~drivers.cycle.sample`, :mod:`~drivers.cycle.handout`, :mod:`~drivers.cycle.checks`:
  what one cycle gives the master, how it is handed out, what ends a run;
- :mod:`~drivers.cycle.guard`: the last check of a setpoint before the bus.
"""
