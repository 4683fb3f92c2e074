"""Every fault kind has an observable effect on the bus; the CLI string form parses."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.errors import FaultSpecError
from drivers.sim.faults import (
    FAULT_KINDS,
    Fault,
    FaultPlan,
    MasterStall,
    parse_fault,
    parse_faults,
)
from drivers.sim.statemachine import DriveState, state_from_statusword
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, enable

PACE = (0x182,)  # drive 2 is never faulted (except by emcy): its TPDO paces the SYNCs


def _cell(bus, master, text: str, *, hb_ms: int = 0):
    cell = SimCell(bus, [joint(1), joint(2)], EDS, faults=FaultPlan.parse(text))
    nodes = [master.node(1), master.node(2)]
    for node in nodes:
        node.sdo[0x1006].raw = 2000
        if hb_ms:
            node.sdo[0x1017].raw = hb_ms
        enable(node)
        node.nmt.state = "OPERATIONAL"
    return cell, nodes


def test_parse_fault_strings() -> None:
    f = parse_fault("heartbeat_stop:node=2:at=100")
    assert (f.kind, f.node_id, f.at_cycle) == ("heartbeat_stop", 2, 100)
    f = parse_fault(" emcy:node=1:at=50:code=0x3210 ")
    assert f.params["code"] == 0x3210
    assert parse_fault(str(f)) == f  # round trip
    plan = parse_faults("drop_tpdo:node=3:at=7:cycles=2,sdo_late:node=1:at=1:delay_ms=20.5")
    assert [p.kind for p in plan] == ["drop_tpdo", "sdo_late"]
    assert plan[1].params["delay_ms"] == 20.5 and plan[0].params["p"] == 0.0
    assert parse_faults("") == []
    assert set(FAULT_KINDS) == {"heartbeat_stop", "emcy", "drop_tpdo", "fault", "sdo_late",
                                "following_error", "corrupt_frame", "bus_off",
                                "error_passive", "master_stall"}  # fmt: skip


def test_master_stall_parses_without_node_and_fires_at_its_cycles() -> None:
    f = parse_fault("master_stall:at=400:every=400:ms=50")
    assert (f.kind, f.at_cycle, f.params["ms"], f.params["every"]) == ("master_stall", 400, 50, 400)
    assert parse_fault(str(f)) == f  # round trip, no node
    stall = MasterStall.parse("master_stall:at=3:every=4:ms=20,emcy:node=1:at=2")
    slept = [stall(k) for k in range(12)]  # k: the run's 0-based cycle, at/every 1-based
    assert slept == [0, 0, 0.02, 0, 0, 0, 0.02, 0, 0, 0, 0.02, 0]
    assert stall.fired == 3
    assert not MasterStall.parse("emcy:node=1:at=2")
    assert FaultPlan.parse("master_stall:at=3").faults == []  # never fired on a drive
    for bad in ("master_stall:node=1:at=3", "master_stall:at=3:ms=-1",
                "master_stall:at=3:every=1.5"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)


@pytest.mark.parametrize(
    "text",
    ["", "explode:node=1:at=1", "emcy:node=1", "emcy:at=3", "emcy:node=1:at=3:colour=2",
     "emcy:node=x:at=3", "emcy:node=1:at=0", "emcy:node=300:at=3", "emcy:node=1:at=3:code"],
)  # fmt: skip
def test_bad_fault_strings_are_input_errors(text: str) -> None:
    with pytest.raises(FaultSpecError):
        parse_fault(text)


def test_heartbeat_stop_silences_the_drive(bus, master) -> None:
    cell, _ = _cell(bus, master, "heartbeat_stop:node=1:at=3", hb_ms=10)
    with cell:
        master.log.wait_count(0x701, 5)
        master.sync(3, wait_ids=PACE)
        n1, n2 = len(master.log.of(0x701)), len(master.log.of(0x702))
        # five more heartbeats of drive 2 (10 ms each): drive 1, as fast, sent none of its own
        assert len(master.log.wait_count(0x702, n2 + 5, timeout=30.0)) >= n2 + 5  # 2 alive
        assert len(master.log.of(0x701)) <= n1 + 1  # at most one already on its way
        assert cell.faults.fired and cell.drive(1).heartbeat.suspended


def test_emcy_fault_sends_the_code(bus, master) -> None:
    cell, _ = _cell(bus, master, "emcy:node=2:at=2:code=0x3210")
    with cell:
        master.sync(3, wait_ids=PACE)
        frames = master.log.wait_count(0x82, 1)
        code, reg = struct.unpack_from("<HB", frames[-1][1])
        assert code == 0x3210 and reg & 0x04  # voltage class bit
        assert cell.drive(2).state == DriveState.OPERATION_ENABLED


def test_drop_tpdo_skips_k_cycles(bus, master) -> None:
    cell, _ = _cell(bus, master, "drop_tpdo:node=1:at=3:cycles=4")
    with cell:
        master.sync(10, wait_ids=PACE)  # one thread answers both, 0x181 before 0x182
        assert len(master.log.of(0x182)) == 10
        assert len(master.log.of(0x181)) == 6


def test_fault_goes_to_fault_state_with_code_and_emcy(bus, master) -> None:
    cell, nodes = _cell(bus, master, "fault:node=1:at=2:code=0x2310")
    with cell:
        master.sync(4, wait_ids=PACE)
        frames = master.log.wait_count(0x81, 1)
        assert struct.unpack_from("<H", frames[-1][1])[0] == 0x2310
        master.log.wait(lambda: len(master.log.of(0x181)) >= 4, 0.5)
        sw = struct.unpack("<ihH", master.log.of(0x181)[-1][1])[2]
        assert state_from_statusword(sw) == DriveState.FAULT
        assert nodes[0].sdo[0x603F].raw == 0x2310


def test_sdo_late_answers_after_the_delay(bus, master) -> None:
    cell, nodes = _cell(bus, master, "sdo_late:node=1:at=1:delay_ms=400")
    with cell:
        master.sync(1, wait_ids=PACE)
        nodes[1].sdo[0x1000].raw  # noqa: B018  (drive 2: prompt)
        t0 = time.monotonic()
        assert nodes[0].sdo[0x1000].raw == 0x00020192
        assert time.monotonic() - t0 >= 0.4  # drive 1 answers no sooner than its delay
        # drive 2 stays prompt: its answer comes while drive 1's is still held back (a
        # second listener on the channel sees drive 1's request go out first)
        import threading

        import can

        spy = can.Bus(interface="virtual", channel=bus.channel)
        try:
            late = threading.Thread(target=lambda: nodes[0].sdo[0x1000].raw)
            n581 = len(master.log.of(0x581))
            late.start()
            msg = spy.recv(30.0)
            while msg is not None and msg.arbitration_id != 0x601:
                msg = spy.recv(30.0)
            assert msg is not None, "drive 1's request never went out"
            nodes[1].sdo[0x1000].raw  # noqa: B018
            held = len(master.log.of(0x581)) == n581
            late.join(30.0)
        finally:
            spy.shutdown()
        assert held, "drive 2's answer waited for drive 1's late one"


def test_following_error_sets_bit_13_once_beyond_the_window(bus, master) -> None:
    cell, nodes = _cell(bus, master, "following_error:node=1:at=5")
    with cell:
        nodes[0].sdo[0x6065].raw = 5000
        drive = cell.drive(1)
        bits = []
        for k in range(1, 41):
            master.send(0x201, struct.pack("<iH", drive.counts_from_q(0.002 * k), 0x0F))
            master.sync(1, wait_ids=PACE)
            master.log.wait(lambda k=k: len(master.log.of(0x181)) >= k, 0.5)
            bits.append(bool(struct.unpack("<ihH", master.log.of(0x181)[-1][1])[2] & 1 << 13))
        assert not any(bits[:6])
        assert bits[-1]
        q = np.array(
            [drive.q_from_counts(struct.unpack("<ihH", d)[0]) for _, d in master.log.of(0x181)]
        )
        assert np.ptp(q[-10:]) < 1e-3  # frozen


def test_corrupt_frame_sends_a_short_tpdo(bus, master) -> None:
    cell, _ = _cell(bus, master, "corrupt_frame:node=1:at=3")
    with cell:
        master.sync(5, wait_ids=PACE)
        master.log.wait(lambda: len(master.log.of(0x181)) >= 5, 0.5)
        lengths = [len(d) for _, d in master.log.of(0x181)]
        assert lengths == [8, 8, 7, 8, 8]


def test_fault_plan_fires_each_fault_once_and_ignores_unknown_nodes(bus) -> None:
    plan = FaultPlan([Fault("emcy", 9, 1), Fault("corrupt_frame", 1, 1, count=2)])
    with SimCell(bus, [joint(1)], EDS, faults=plan) as cell:
        plan.fire(1, cell)
        plan.fire(1, cell)
        assert [f.kind for f in plan.fired] == ["corrupt_frame"]


def test_drop_tpdo_with_a_probability_drops_about_that_share(bus, master) -> None:
    cell, _ = _cell(bus, master, "drop_tpdo:node=1:at=1:p=0.5")
    with cell:
        master.sync(200, wait_ids=PACE)
        master.log.wait(lambda: False, 0.05)
        n = len(master.log.of(0x181))
        assert 60 < n < 140  # seeded: the same count every run
        assert len(master.log.of(0x182)) == 200


def test_random_plan_is_seeded_and_valid() -> None:
    from drivers.sim.faults import random_plan

    a = random_plan([1, 2, 3], 500, 10, seed=4).faults
    b = random_plan([1, 2, 3], 500, 10, seed=4).faults
    assert a == b and len(a) == 10
    assert all(
        f.kind in FAULT_KINDS and f.node_id in (1, 2, 3) and 1 <= f.at_cycle <= 500 for f in a
    )


def test_following_error_reported_only_after_its_time_out(bus, master) -> None:
    """CiA 402 0x6066: beyond the window for longer than the time out, not at once."""
    cell, nodes = _cell(bus, master, "following_error:node=1:at=5")
    with cell:
        nodes[0].sdo[0x1006].raw = 10_000  # 10 ms per SYNC
        nodes[0].sdo[0x6065].raw = 5000
        nodes[0].sdo[0x6066].raw = 100  # ms: ten SYNC periods
        drive = cell.drive(1)
        beyond, bits = [], []
        for k in range(1, 61):
            target = drive.counts_from_q(0.002 * k)
            master.send(0x201, struct.pack("<iH", target, 0x0F))
            master.sync(1, wait_ids=PACE)
            master.log.wait(lambda k=k: len(master.log.of(0x181)) >= k, 0.5)
            pos, _, sw = struct.unpack("<ihH", master.log.of(0x181)[-1][1])
            beyond.append(abs(drive.target_counts - pos) > 5000)
            bits.append(bool(sw & 1 << 13))
        first_beyond, first_bit = beyond.index(True), bits.index(True)
        assert 10 <= first_bit - first_beyond <= 11, (first_beyond, first_bit)
