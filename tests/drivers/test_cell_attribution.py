"""Which SYNC a TPDO answers: decided by the frame's bus time stamp, not its arrival."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.answers import AnswerBook
from drivers.cycle.guard import SetpointGuard
from drivers.drive.pdo import TpdoValues
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint

N = 2
STALE, FRESH, LATE = TpdoValues(100, 5, 0x1237), TpdoValues(200, 6, 0x1237), TpdoValues(7, 8, 9)


def test_tpdo_sent_before_this_cycles_sync_is_not_its_answer() -> None:
    book = AnswerBook(N)
    c7, late = book.open(7, wall=1000.0)
    assert late is None
    book.offer(0, STALE, 999.998)  # answered SYNC 6 (handed out already), arrived late
    assert c7.got == [None, None] and c7.n_got == 0
    book.offer(0, FRESH, 1000.0004)
    book.offer(1, FRESH, 1000.0006)
    assert c7.got == [FRESH, FRESH] and c7.complete


def test_answer_sent_before_the_next_sync_counts_for_its_own_cycle_when_it_arrives_after() -> None:
    book = AnswerBook(N)
    c7, _ = book.open(7, wall=1000.000)
    book.offer(0, FRESH, 1000.0003)
    c8, late = book.open(8, wall=1000.002)  # drive 1 of cycle 7 not in yet
    assert late is c7 and book.open_cycles() == [c7, c8]
    book.offer(1, LATE, 1000.0019)  # on the wire before SYNC 8, processed after it
    book.offer(0, FRESH, 1000.0021)  # cycle 8's answers
    book.offer(1, FRESH, 1000.0022)
    assert c7.got == [FRESH, LATE] and c7.complete
    assert c8.got == [FRESH, FRESH] and c8.complete
    assert book.close(c7) == [FRESH, LATE] and book.open_cycles() == [c8]
    book.offer(1, STALE, 1000.0019)  # cycle 7 is closed: dropped, not given to cycle 8
    assert c8.got == [FRESH, FRESH]


def test_closed_cycle_takes_nothing_and_foreign_clocks_fall_back_to_arrival() -> None:
    book = AnswerBook(N)
    book.offer(0, FRESH, 1000.0)  # no cycle open: nothing to take it
    c0, _ = book.open(0, wall=1.7e9)
    book.close(c0)
    book.offer(0, FRESH, 1.7e9 + 1e-4)  # its cycle was handed out: dropped
    assert c0.got == [None, None]
    # an adapter whose stamps count from its own start (not wall-clock time)
    c1, late = book.open(1, wall=1.7e9 + 0.002)
    assert late is None
    book.offer(0, FRESH, 12.5)
    assert c1.got[0] is FRESH


def test_wait_wakes_when_the_last_answer_arrives() -> None:
    book = AnswerBook(N)
    c, _ = book.open(0)
    stamp = time.time() + 1e-4

    def answer() -> None:
        time.sleep(0.02)
        book.offer(0, FRESH, stamp)
        book.offer(1, FRESH, stamp)

    t = threading.Thread(target=answer)
    t0 = time.perf_counter()
    t.start()
    assert book.wait(c, 60.0) and time.perf_counter() - t0 < 30.0  # woken, not timed out
    t.join()
    c2, _ = book.open(1)
    assert not book.wait(c2, 0.01)


def test_cell_passes_its_plausibility_window_to_the_book(monkeypatch) -> None:
    monkeypatch.setattr(DriveCell, "STAMP_PLAUSIBLE_S", 0.5)
    guard = SetpointGuard(-np.ones(N), np.ones(N), np.ones(N), np.ones(N), 0.005)
    cell = DriveCell(BusSpec("virtual", "attribution"), [joint(1), joint(2)], GSK_EDS,
                     guard=guard)
    c, _ = cell.loop.book.open(3, wall=1000.0)
    cell._on_tpdo(0, FRESH, 999.0)  # 1 s off: a foreign clock under a 0.5 s window
    cell._on_tpdo(1, FRESH, 999.99)  # 10 ms before the SYNC: an older answer, dropped
    assert c.got == [FRESH, None]


def test_bus_mode_files_by_the_sync_echo_in_the_adapters_clock() -> None:
    from drivers.cycle.answers import StampMode

    book = AnswerBook(N, mode=StampMode.BUS)
    offset = -1.7e9 + 3.0  # the adapter's clock: its own epoch
    period = 0.002
    for k in range(12):  # echoes arrive in order: FIFO, and the clock fit learns
        _, late = book.open(k, wall=1000.0 + k * period)
        if late is not None:
            book.close(late)
        book.echo(offset + 1000.0 + k * period + 1e-5)
    c12, late = book.open(12, wall=1000.0 + 12 * period)
    book.close(late)
    c13, late = book.open(13, wall=1000.0 + 13 * period)  # SYNC 12's echo was lost
    assert late is c12
    book.echo(offset + 1000.0 + 13 * period + 1e-5)  # SYNC 13's echo: not given to 12
    assert c12.bus_t is None and c13.bus_t is not None
    book.offer(0, FRESH, offset + 1000.0 + 13 * period + 3e-4)  # cycle 13's answer
    assert c13.got[0] is FRESH and c12.got[0] is None
    clock = book.adapter_clock()
    assert clock is not None and abs(clock["offset_s"] - (offset + 1e-5)) < 1e-6
    assert abs(clock["drift_ppm"]) < 1.0


def test_bus_mode_answer_read_before_its_syncs_echo_waits_for_the_echo() -> None:
    """A loaded host's receive thread read SYNC 4's echo after drive 1's answer to it; drive
    1's answer to SYNC 3 had been lost (cycle 3 still open, late). Filed at once by the
    echoes in, the answer went to cycle 3: a valid row with the next cycle's sample."""
    from drivers.cycle.answers import StampMode

    book = AnswerBook(N, mode=StampMode.BUS)
    period, offset = 0.02, -0.25
    for k in range(3):
        _, late = book.open(k, wall=1000.0 + k * period)
        if late is not None:
            book.close(late)
        book.echo(offset + 1000.0 + k * period)
        book.offer(0, FRESH, offset + 1000.0 + k * period + 1e-3)
        book.offer(1, FRESH, offset + 1000.0 + k * period + 1.2e-3)
    c3, late = book.open(3, wall=1000.0 + 3 * period)
    book.close(late)
    book.echo(offset + 1000.0 + 3 * period)
    book.offer(0, FRESH, offset + 1000.0 + 3 * period + 1e-3)  # drive 1's answer lost
    c4, late = book.open(4, wall=1000.0 + 4 * period)
    assert late is c3 and not c3.complete
    book.offer(0, LATE, offset + 1000.0 + 4 * period + 1e-3)  # read before SYNC 4's echo
    book.offer(1, LATE, offset + 1000.0 + 4 * period + 1.2e-3)
    assert c3.got == [FRESH, None] and c4.got == [None, None]  # waiting for the echo
    book.echo(offset + 1000.0 + 4 * period)
    assert c3.got == [FRESH, None] and c4.got == [LATE, LATE] and c4.complete
    # an answer stamped before the newest echo in is filed at once, echo pending or not
    c5, _ = book.open(5, wall=1000.0 + 5 * period)  # cycle 3 handed out
    dropped = book.dropped
    book.offer(1, FRESH, offset + 1000.0 + 3 * period + 2e-3)  # cycle 3's, too late
    assert book.dropped == dropped + 1 and c3.got == [FRESH, None]
    book.offer(0, FRESH, offset + 1000.0 + 5 * period + 1e-3)  # waits for SYNC 5's echo
    book.close_all()  # ... which never comes: dropped with the run's end
    assert c5.got == [None, None] and book.dropped == dropped + 2


def test_arrival_mode_files_groups_of_answers_and_uses_an_ambiguous_one_in_neither() -> None:
    from drivers.cycle.answers import StampMode

    book = AnswerBook(N, mode=StampMode.ARRIVAL, max_latency_s=0.006)
    c0, _ = book.open(0, wall=1000.000)
    book.offer(0, FRESH, 1000.0005)  # SYNC 0's answers, in arbitration order
    c1, late = book.open(1, wall=1000.002)
    assert late is c0
    book.offer(1, LATE, 1000.0021)  # drive 1's, read after SYNC 1 left: still group 0
    assert c0.got == [FRESH, LATE] and c0.complete and book.ambiguous == 0
    book.close(c0)
    book.offer(0, FRESH, 1000.0025)  # a new group (rank not above): SYNC 1's
    assert c1.got[0] is FRESH  # drive 1 missed SYNC 1: nothing shifts
    c2, late = book.open(2, wall=1000.004)
    book.close(late)
    c3, _ = book.open(3, wall=1000.006)
    # SYNC 2's answers read only after SYNC 3 left: SYNC 2's, or SYNC 3's if every
    # answer to SYNC 2 was lost? cannot tell
    book.offer(0, STALE, 1000.0062)
    book.offer(1, STALE, 1000.0063)
    assert book.ambiguous == 2
    assert c2.stale == [True, True] and c3.stale == [True, True] and c2.complete
    assert book.close(c2) == [None, None]  # never handed out as valid
    c4, late = book.open(4, wall=1000.008)
    assert late is c3
    book.offer(0, FRESH, 1000.0081)  # read before SYNC 5: SYNC 3's (the group after 2's)?
    # no: groups after the ambiguous one count from its oldest candidate (SYNC 2), so
    # this group is SYNC 3's or SYNC 4's: still ambiguous until the host catches up
    assert book.ambiguous == 3
    book.close(c3)
    book.offer(0, FRESH, 1000.0095)  # SYNC 4's, read before SYNC 5: tied again
    book.offer(1, FRESH, 1000.0096)
    assert c4.got == [FRESH, FRESH] and not any(c4.stale)  # so the group before was 3's
    c5, late = book.open(5, wall=1000.010)
    book.close(late)
    book.offer(0, FRESH, 1000.0101)  # the next group: SYNC 5's
    book.offer(1, FRESH, 1000.0102)
    assert c5.got == [FRESH, FRESH] and not any(c5.stale) and book.ambiguous == 3


def test_arrival_groups_read_after_a_host_stall_longer_than_the_latency() -> None:
    """The host does not read the port for 7 ms: SYNC 1, 2 and 3's answers come in one
    burst after SYNC 3 left, SYNC 1's and 2's past their latency window. Filed by latency
    alone, SYNC 1's answers would be SYNC 3's: a stale sample in a valid row. SYNC 1 and 2
    had no answer yet, so each group could be theirs: used in none until the groups are
    tied to cycles again (SYNC 3's, the only one left)."""
    from drivers.cycle.answers import StampMode

    book = AnswerBook(N, mode=StampMode.ARRIVAL, max_latency_s=0.005)
    c0, _ = book.open(0, wall=1000.000)
    book.offer(0, FRESH, 1000.0005)
    book.offer(1, FRESH, 1000.0006)
    assert c0.complete
    book.close(c0)
    c1, _ = book.open(1, wall=1000.002)
    c2, late = book.open(2, wall=1000.004)
    book.close(late)  # SYNC 1 handed out without answers
    c3, late = book.open(3, wall=1000.006)
    book.close(late)  # SYNC 2 too
    for t, values in ((1000.0090, STALE), (1000.0092, STALE)):  # SYNC 1's, then 2's
        book.offer(0, values, t)
        book.offer(1, values, t + 0.00005)
    assert book.ambiguous == 4 and c3.stale == [True, True]
    assert c1.got == c2.got == [None, None]  # handed out before: nothing reaches them late
    book.offer(0, FRESH, 1000.0094)  # SYNC 3's: only SYNC 3 is left after 2
    book.offer(1, FRESH, 1000.0095)
    assert c3.got == [FRESH, FRESH] and not any(c3.stale) and book.ambiguous == 4
    # had SYNC 3's own answers been lost, its row would hold no stale sample either
    assert all(v is None or v is FRESH for v in book.close(c3))


def test_device_mode_files_a_late_delivered_answer_by_its_stamp(monkeypatch) -> None:
    """Adapter stamps (ms, own clock, no echo): the clock is learnt from answers read
    before the next SYNC; then an answer read two SYNCs late still goes to its own cycle,
    and one whose stamp cannot tell two close SYNCs apart goes to neither."""
    from drivers.cycle.answers import StampMode

    now = [0.0]
    monkeypatch.setattr("drivers.cycle.answers.time.time", lambda: now[0])
    period, offset = 0.005, 37.0  # 200 Hz; the adapter's clock: its own epoch
    book = AnswerBook(N, mode=StampMode.DEVICE, max_latency_s=3 * period, period_s=period)

    def stamp(host: float) -> float:  # whole milliseconds, floored, as Lawicel's
        return int((host + offset) * 1000) / 1000

    cycles = []
    for k in range(8):  # answered 0.3 ms after each SYNC, read at once
        wall = 1000.0 + k * period
        c, late = book.open(k, wall=wall)
        if late is not None:
            book.close(late)
        now[0] = wall + 0.0005
        book.offer(0, FRESH, stamp(wall + 0.0003))
        book.offer(1, FRESH, stamp(wall + 0.0004))
        assert c.complete and c.got == [FRESH, FRESH]
        cycles.append(c)
    assert book.ambiguous == 0 and book._dev_fit is not None
    c8, late = book.open(8, wall=1000.040)
    book.close(late)
    c9, late = book.open(9, wall=1000.045)  # cycle 8 still open (late)
    c10, _ = book.open(10, wall=1000.050)  # ... and now closed with nothing
    assert c8.closed
    now[0] = 1000.0502  # SYNC 9's answers read only after SYNC 10 left: by arrival,
    book.offer(0, LATE, stamp(1000.0453))  # SYNC 9's or 10's; by the stamp: 9's
    book.offer(1, LATE, stamp(1000.0454))
    book.offer(0, FRESH, stamp(1000.0503))  # and SYNC 10's
    assert c9.got == [LATE, LATE] and c10.got == [FRESH, None] and book.ambiguous == 0
    book.close(c9)
    c11, _ = book.open(11, wall=1000.0551)  # a late SYNC 10 ...
    book.close(c10)
    c12, _ = book.open(12, wall=1000.0556)  # ... and the next right after it: 0.5 ms apart
    now[0] = 1000.0562
    book.offer(0, STALE, stamp(1000.0559))
    assert book.ambiguous == 1 and c11.stale[0] and c12.stale[0]
    now[0] = 1000.0563
    book.offer(1, STALE, stamp(1000.0559 - 0.05))  # before every cycle remembered
    assert book.off_fit == 1 and c11.got[1] is None and c12.got[1] is None
    book.close(c11)
    c13, _ = book.open(13, wall=1000.0650)
    now[0] = 1000.0700
    book.offer(0, FRESH, stamp(1000.0650 + 0.0033))  # 3 ms after SYNC 13: or SYNC 12's?
    assert book.ambiguous == 2 and c13.stale[0] and c12.stale[0]
    book.offer(1, FRESH, stamp(1000.0654))
    assert c13.got[1] is FRESH and book.ambiguous == 2
    clock = book.adapter_clock()
    assert clock is not None and clock["offset_s"] == pytest.approx(offset, abs=1.5e-3)


def test_device_mode_fits_the_adapter_drift_from_millisecond_stamps() -> None:
    """Millisecond-floored stamps spread a fit's residuals over a whole millisecond; an
    outlier cut at microseconds kept only the pairs of one rounding phase and once
    reported 0.8 ppm for an adapter 300 ppm fast (a loaded run of test_cell_stamps)."""
    from drivers.cycle.answers import StampMode

    period, drift = 0.02, 300e-6
    for seed in range(20):
        rng = np.random.default_rng(seed)
        book = AnswerBook(N, mode=StampMode.DEVICE, period_s=period)
        k = np.arange(150)
        late = rng.exponential(5e-4, k.size) * (rng.random(k.size) < 0.5)  # host sends late
        host = 1000.0 + k * period + late
        wire = 42.0 + (k * period + late) * (1 + drift) + rng.uniform(0, 3e-4, k.size)
        for h, w in zip(host, np.floor(wire * 1000) / 1000, strict=True):
            book._dev_pair(float(h), float(w))
        clock = book.adapter_clock()
        assert clock is not None
        assert abs(clock["drift_ppm"] - drift * 1e6) < 150, (seed, clock)
