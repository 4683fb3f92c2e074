"""The SYNC loop reads the bus itself during the cycles (drivers/cycle/receive.py): frames
reach the same listeners, in the loop thread; the notifier is back for the stop."""

from __future__ import annotations

import threading
import time

import can
import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.receive import LoopReceiver
from drivers.errors import BusError
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")


class Seen(can.Listener):
    def __init__(self) -> None:
        self.threads: set[int] = set()
        self.ids: list[int] = []
        self.stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        self.threads.add(threading.get_native_id())
        self.ids.append(msg.arbitration_id)

    def stop(self) -> None:
        self.stopped = True


def run_watched(cell: DriveCell) -> tuple[Seen, list, set[int]]:
    """Connect, start and run ``cell`` 20 cycles with a :class:`Seen` on its notifier;
    returns it, the rows, and the threads that read the frames of cycles 2.. (the notifier
    may have read the first answers before it stopped)."""
    cell.connect()
    seen = Seen()
    cell.network.notifier.add_listener(seen)  # type: ignore[union-attr]
    cell.start(RATE)
    rows: list = []
    during: set[int] = set()

    def on_sample(s) -> None:
        rows.append(s)
        if s.cycle >= 2:
            during.update(seen.threads)
        seen.threads.clear()

    cell.run(wave, 20, on_sample, RATE)
    return seen, rows, during


def test_frames_reach_the_listeners_in_the_loop_thread_during_the_run(channel):
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        seen, rows, during = run_watched(cell)
        loop_thread = threading.get_native_id()
        assert len(rows) == 20 and all(r.valid for r in rows)
        # every frame of the cycles (TPDOs, heartbeats) was read by the loop thread
        assert during == {loop_thread}
        assert any(0x181 <= i <= 0x186 for i in seen.ids)
        # afterwards a notifier thread reads again, with the same listeners, none stopped
        notifier = cell.network.notifier  # type: ignore[union-attr]
        assert notifier is not None and seen in notifier.listeners and not seen.stopped
        seen.threads.clear()
        deadline = time.monotonic() + 2.0
        while not seen.threads and time.monotonic() < deadline:
            time.sleep(0.02)  # heartbeats keep coming
        assert seen.threads and loop_thread not in seen.threads


class FailingBus(can.BusABC):
    def __init__(self, error: Exception) -> None:
        self.error = error
        self.channel_info = "failing"
        super().__init__(channel="failing")

    def send(self, msg, timeout=None) -> None:
        pass

    def _recv_internal(self, timeout):
        raise self.error


class Net:
    def __init__(self, bus, listeners) -> None:
        self.bus = bus
        self.listeners = listeners
        self.notifier = None
        self.NOTIFIER_CYCLE = 0.05


class TakesErrors(can.Listener):
    def __init__(self) -> None:
        self.errors: list[Exception] = []

    def on_message_received(self, msg) -> None:
        pass

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


def test_a_receive_error_nobody_takes_is_a_bus_error_and_a_taken_one_is_not():
    bus = FailingBus(can.CanOperationError("adapter unplugged"))
    try:
        rx = LoopReceiver(Net(bus, [Seen()]), threading.Event()).__enter__()
        with pytest.raises(BusError, match="adapter unplugged"):
            rx.wait(time.perf_counter() + 0.5)
        taker = TakesErrors()
        rx = LoopReceiver(Net(bus, [taker]), threading.Event()).__enter__()
        assert rx.wait(time.perf_counter() + 0.01) is False
        assert taker.errors and all("unplugged" in str(e) for e in taker.errors)
    finally:
        bus.shutdown()


def test_wake_from_another_thread_ends_a_wait_early(channel):
    from drivers.bus import open_bus

    bus = open_bus(BusSpec("virtual", channel))
    wake = threading.Event()
    net = Net(bus, [Seen()])
    try:
        with LoopReceiver(net, wake) as rx:
            threading.Timer(0.05, wake.set).start()
            t0 = time.perf_counter()
            assert rx.wait(t0 + 5.0, lambda: False) is False
            assert time.perf_counter() - t0 < 1.0
        assert net.notifier is not None  # resumed on exit
    finally:
        if net.notifier is not None:
            net.notifier.stop()
        bus.shutdown()


def test_on_an_arrival_stamping_bus_the_notifier_keeps_reading(channel, monkeypatch):
    """slcan-like stamps are when a frame was read: only a thread always waiting on the bus
    reads it on arrival, so there the notifier reads through the run."""
    from . import stampbus

    stampbus.register(monkeypatch)
    sim_bus = BusSpec("virtual", channel)
    master_bus = BusSpec("test_arrival", channel,
                         options={"delay_min_s": 0.05 / RATE, "delay_max_s": 0.2 / RATE, "seed": 1})
    with sim_cell.SimCell(sim_bus, joints(), GSK_EDS), \
            DriveCell(master_bus, joints(), GSK_EDS, guard=guard()) as cell:
        _, _, during = run_watched(cell)
    assert during and threading.get_native_id() not in during
