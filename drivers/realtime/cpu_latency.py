"""Optional CPU wake-up latency request (Linux PM QoS) while the SYNC loop runs.

An idle CPU sleeps (a C-state on a bare-metal PC, a halted virtual CPU on a VM) and needs
time to come back when an interrupt wakes it: a TPDO arriving, the cycle timer firing.
Deep C-states cost 50-200 us to leave on a PC; a halted vCPU waits for the host to run it
again, which on the 2-vCPU test VM was measured (``perf sched timehist``) at a whole
millisecond: the loop thread, woken by a TPDO, sat runnable for 1.0 ms while its CPU
showed idle, and the cycle after it was lost. The probes of ``bench/daq_bench.py`` do not
see this: their own timer wakes the CPU, and so they are late only when their wake-up
falls in such a window.

``cpu_latency_us`` (``[cell] cpu_latency_us``; None, the default: nothing requested) is
the most any CPU may take to wake while :func:`cpu_latency` holds its request: the kernel
then keeps every CPU out of idle states slower than that; 0 keeps them polling (the
``haltpoll`` cpuidle governor of a KVM guest polls instead of halting). That costs power,
and on a VM the host sees busy vCPUs, only while a recording runs. The request is the
standard one (``/dev/cpu_dma_latency``, held open; cyclictest does the same) and ends when
the file is closed, also when the process dies. Where it is not permitted (the device is
root's by default: a udev rule or group for the recorder's user), :func:`check_permitted`
says so in one sentence before any drive is enabled.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from drivers.errors import ConfigurationError

__all__ = ["DEVICE", "check_permitted", "cpu_latency"]

log = logging.getLogger(__name__)

#: the PM QoS CPU latency request device (a 32-bit int in us, held while the file is open)
DEVICE = Path("/dev/cpu_dma_latency")

_HOW = ("let the recorder's user write it (a udev rule: KERNEL==\"cpu_dma_latency\", "
        "GROUP=\"dynid\", MODE=\"0660\") or leave cell.cpu_latency_us unset")


def _open(us: int) -> int:
    """The device opened for writing; :raises ConfigurationError: one sentence."""
    if us < 0:
        raise ConfigurationError(f"cpu_latency_us must be 0 or more, not {us}")
    try:
        return os.open(DEVICE, os.O_WRONLY)
    except PermissionError as exc:
        raise ConfigurationError(
            f"a CPU latency request ({DEVICE}) is not permitted for this process: {_HOW}"
        ) from exc
    except OSError as exc:
        raise ConfigurationError(
            f"cannot request a CPU latency of {us} us: {DEVICE}: {exc.strerror or exc}"
        ) from exc


def check_permitted(us: int | None) -> None:
    """Raise :class:`ConfigurationError` (one sentence) unless a request for ``us`` can be
    made; changes nothing. None: nothing to check."""
    if us is None:
        return
    os.close(_open(us))


@contextmanager
def cpu_latency(us: int | None) -> Iterator[None]:
    """No CPU slower than ``us`` microseconds to wake during the body (None: unchanged);
    the request ends on exit."""
    if us is None:
        yield
        return
    fd = _open(us)
    try:
        try:
            os.write(fd, struct.pack("=i", us))
        except OSError as exc:
            raise ConfigurationError(
                f"cannot request a CPU latency of {us} us: {DEVICE}: {exc.strerror or exc}"
            ) from exc
        log.info("CPU wake-up latency of at most %d us requested (%s)", us, DEVICE)
        yield
    finally:
        os.close(fd)
