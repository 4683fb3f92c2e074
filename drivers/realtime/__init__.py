"""The real-time settings a SYNC loop may run under, each optional and undone at its end.

- :mod:`~drivers.realtime.interpreter`: no garbage-collector pauses, a short GIL switch
  interval;
- :mod:`~drivers.realtime.rtprio`: SCHED_FIFO for the loop and receive threads;
- :mod:`~drivers.realtime.cpu_latency`: a PM QoS CPU wake-up latency request.
"""
