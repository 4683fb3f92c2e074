import threading
import time

import pytest

from drivers.cell.heartbeat import HeartbeatWatchdog
from drivers.errors import DriveError, HeartbeatLost


class FakeNmt:
    def __init__(self, node_id):
        self.id = node_id
        self.callbacks = []

    def add_heartbeat_callback(self, cb):
        self.callbacks.append(cb)

    def beat(self, state):
        for cb in self.callbacks:
            cb(state)


class FakeNode:
    def __init__(self, node_id):
        self.nmt = FakeNmt(node_id)


@pytest.fixture
def setup():
    nodes = [FakeNode(1), FakeNode(2)]
    faults: list[DriveError] = []
    dog = HeartbeatWatchdog(nodes, faults.append, timeout_s=0.2)
    yield nodes, faults, dog
    dog.close()


def test_silent_node_reported_once(setup):
    _, faults, dog = setup
    assert dog.check(time.perf_counter() + 10.0) is None  # not armed: silent
    dog.arm()
    t0 = time.perf_counter()
    assert dog.check(t0 + 0.1) is None
    first = dog.check(t0 + 10.0)
    second = dog.check(t0 + 10.0)
    assert isinstance(first, HeartbeatLost) and isinstance(second, HeartbeatLost)
    assert {first.node_id, second.node_id} == {1, 2}
    assert dog.check(t0 + 20.0) is None  # each node reported once
    assert faults == [first, second]


def test_beats_keep_it_quiet_and_thread_fires(setup):
    nodes, faults, dog = setup
    dog.timeout_s = 0.1
    dog.arm()
    stop = threading.Event()

    def beat_node_1():
        while not stop.wait(0.02):
            nodes[0].nmt.beat(5)

    t = threading.Thread(target=beat_node_1)
    t.start()
    try:
        deadline = threading.Event()
        deadline.wait(0.35)
    finally:
        stop.set()
        t.join()
    assert [f.node_id for f in faults] == [2]
    assert isinstance(faults[0], HeartbeatLost) and faults[0].timeout_s == 0.1


def test_leaving_operational_is_a_fault(setup):
    nodes, faults, dog = setup
    dog.arm()
    nodes[1].nmt.beat(127)  # never was operational: not a fault yet
    assert faults == []
    nodes[1].nmt.beat(5)
    nodes[1].nmt.beat(0)  # rebooted
    assert len(faults) == 1 and "left NMT OPERATIONAL" in str(faults[0])
    assert faults[0].node_id == 2 and dog.nmt_state(2) == 0


def test_bootup_wait():
    nodes = [FakeNode(3), FakeNode(4)]
    dog = HeartbeatWatchdog(nodes, lambda e: None, timeout_s=0.2)
    nodes[0].nmt.beat(0)
    assert dog.wait_bootup(0.05) == [4]
    dog.close()
    dog.close()
