"""rt_priority: SCHED_FIFO for the loop and receive threads, refused in one sentence where
it is not permitted (the scheduler calls are faked: no test changes real priorities)."""

from __future__ import annotations

import os
import threading

import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.loop import SyncLoop
from drivers.errors import ConfigurationError
from drivers.realtime import rtprio
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints, wave

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="not Linux")
sim_cell = pytest.importorskip("drivers.sim.cell")


class FakeScheduler:
    def __init__(self, permitted: bool) -> None:
        self.permitted = permitted
        self.policy: dict[int, tuple[int, int]] = {}
        self.calls: list[tuple[int, int, int]] = []

    def install(self, monkeypatch) -> None:
        monkeypatch.setattr(os, "sched_getscheduler",
                            lambda tid: self.policy.get(tid, (os.SCHED_OTHER, 0))[0])
        monkeypatch.setattr(os, "sched_getparam", lambda tid: os.sched_param(
            self.policy.get(tid, (os.SCHED_OTHER, 0))[1]))
        monkeypatch.setattr(os, "sched_setscheduler", self.set)

    def set(self, tid, policy, param) -> None:
        if policy == os.SCHED_FIFO and not self.permitted:
            raise PermissionError(1, "Operation not permitted")
        self.calls.append((tid, policy, param.sched_priority))
        self.policy[tid] = (policy, param.sched_priority)


def test_not_permitted_is_one_sentence(monkeypatch):
    FakeScheduler(permitted=False).install(monkeypatch)
    with pytest.raises(ConfigurationError,
                       match=r"not permitted .* CAP_SYS_NICE .* cell\.rt_priority = 0"):
        rtprio.check_permitted(50)
    rtprio.check_permitted(0)  # nothing asked, nothing checked
    with pytest.raises(ConfigurationError, match=r"must be 1\.\.99"):
        rtprio.check_permitted(120)


def test_start_refuses_before_enabling(channel, monkeypatch):
    FakeScheduler(permitted=False).install(monkeypatch)
    monkeypatch.setattr(SyncLoop, "RT_PRIORITY", 40)
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS) as sim, \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        with pytest.raises(ConfigurationError, match="SCHED_FIFO priority 40 is not permitted"):
            cell.start(RATE)
        assert all(d.state.name != "OPERATION_ENABLED" for d in sim.drives)


def test_loop_and_receive_thread_run_fifo_and_are_restored(channel, monkeypatch):
    fake = FakeScheduler(permitted=True)
    fake.install(monkeypatch)
    monkeypatch.setattr(SyncLoop, "RT_PRIORITY", 30)
    bus = BusSpec("virtual", channel)
    seen = {}
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        cell.start(RATE)
        receivers = [t.native_id for t in cell.loop._receive_threads()]

        def on_sample(s):
            seen.setdefault("loop", fake.policy.get(threading.get_native_id()))

        cell.run(wave, 5, on_sample, RATE)
    me = threading.get_native_id()
    assert receivers and seen["loop"] == (os.SCHED_FIFO, 30)
    assert {tid for tid, pol, _ in fake.calls if pol == os.SCHED_FIFO} >= {me, *receivers}
    assert fake.policy[me] == (os.SCHED_OTHER, 0)  # restored after the run


def test_every_other_thread_runs_one_below_and_is_restored(monkeypatch):
    """The interpreter lock knows no priorities: a thread under the normal policy holding it
    while another process runs would keep the real-time loop waiting, so every other
    Python thread goes one priority below the loop for the body, and back after."""
    fake = FakeScheduler(permitted=True)
    fake.install(monkeypatch)
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, name="helper")
    helper.start()
    try:
        receiver = threading.Thread(target=stop.wait, name="receiver")
        receiver.start()
        me = threading.get_native_id()
        with rtprio.fifo_priority(30, [receiver]):
            inside = dict(fake.policy)
        assert inside[me] == inside[receiver.native_id] == (os.SCHED_FIFO, 30)
        assert inside[helper.native_id] == (os.SCHED_FIFO, 29)
        assert all(fake.policy[t] == (os.SCHED_OTHER, 0)
                   for t in (me, receiver.native_id, helper.native_id))
        with rtprio.fifo_priority(30, [receiver], others=False):
            assert fake.policy[helper.native_id] == (os.SCHED_OTHER, 0)
            assert fake.policy[receiver.native_id] == (os.SCHED_FIFO, 30)
    finally:
        stop.set()
        helper.join()
        receiver.join()


def test_a_thread_that_ended_meanwhile_is_skipped(monkeypatch):
    fake = FakeScheduler(permitted=True)
    fake.install(monkeypatch)
    real_set = fake.set

    def set_or_gone(tid, policy, param):
        if tid == 424242:
            raise ProcessLookupError(3, "No such process")
        real_set(tid, policy, param)

    monkeypatch.setattr(os, "sched_setscheduler", set_or_gone)
    ghost = type("Ghost", (), {"native_id": 424242, "is_alive": lambda self: True})()
    with rtprio.fifo_priority(10, [ghost]):  # type: ignore[list-item]
        assert fake.policy[threading.get_native_id()] == (os.SCHED_FIFO, 10)
    assert 424242 not in fake.policy


def test_a_thread_started_in_the_body_gets_the_original_policy_back(monkeypatch):
    """A receive thread the loop restarts inherits SCHED_FIFO from it (Linux); when the
    body ends it must not stay real-time."""
    fake = FakeScheduler(permitted=True)
    fake.install(monkeypatch)
    stop = threading.Event()
    with rtprio.fifo_priority(30):
        born = threading.Thread(target=stop.wait, name="born")
        born.start()
        fake.policy[born.native_id] = (os.SCHED_FIFO, 30)  # inherited from its creator
    try:
        assert fake.policy[born.native_id] == (os.SCHED_OTHER, 0)
        assert fake.policy[threading.get_native_id()] == (os.SCHED_OTHER, 0)
    finally:
        stop.set()
        born.join()
