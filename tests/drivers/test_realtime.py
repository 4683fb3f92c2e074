"""drivers.realtime.interpreter: GC frozen/disabled and the switch interval set inside, restored
after."""

from __future__ import annotations

import gc
import sys

import pytest

from drivers.realtime.interpreter import realtime_interpreter


@pytest.fixture(autouse=True)
def clean_interpreter():
    interval, enabled = sys.getswitchinterval(), gc.isenabled()
    yield
    sys.setswitchinterval(interval)
    gc.unfreeze()
    if enabled:
        gc.enable()


def test_inside_frozen_disabled_short_switch_then_restored():
    gc.enable()
    before = sys.getswitchinterval()
    with realtime_interpreter(0.0007, True):
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
        assert sys.getswitchinterval() == pytest.approx(0.0007)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == before


def test_restored_after_an_exception():
    gc.enable()
    before = sys.getswitchinterval()
    with pytest.raises(ZeroDivisionError), realtime_interpreter(0.0007, True):
        1 / 0  # noqa: B018
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == before


def test_disabled_gc_stays_disabled_and_nothing_changes_without_options():
    gc.disable()
    before = sys.getswitchinterval()
    with realtime_interpreter(None, False):
        assert sys.getswitchinterval() == before and gc.get_freeze_count() == 0
    with realtime_interpreter(0.0007, True):
        pass
    assert not gc.isenabled() and sys.getswitchinterval() == before


def test_someone_elses_freeze_is_left_alone():
    gc.enable()
    gc.freeze()
    frozen = gc.get_freeze_count()
    with realtime_interpreter(0.0007, True):
        assert not gc.isenabled()
    assert gc.get_freeze_count() >= frozen > 0 and gc.isenabled()


def test_nested_users_restore_at_the_last_exit():
    gc.enable()
    before = sys.getswitchinterval()
    with realtime_interpreter(0.0007, True):
        with realtime_interpreter(0.002, True):
            assert sys.getswitchinterval() == pytest.approx(0.0007)  # the first one's
        assert not gc.isenabled() and sys.getswitchinterval() == pytest.approx(0.0007)
    assert gc.isenabled() and sys.getswitchinterval() == before


def test_quiet_windows_wait_only_for_a_loop_that_offers_them():
    import threading
    import time

    from drivers.realtime.interpreter import QuietWindows

    q = QuietWindows()
    t0 = time.perf_counter()
    assert not q.wait(0.0, 5.0)  # no loop offers its waits: at once
    assert time.perf_counter() - t0 < 1.0
    with q.offers():
        assert not q.wait(0.0, 0.02)  # offered, none open: after max_s
        q.open(time.perf_counter() + 0.0001)
        assert not q.wait(0.05, 0.02)  # open, but not with min_s left
        q.open(time.perf_counter() + 10.0)
        assert q.wait(0.05, 0.0)
        q.close()
        assert not q.wait(0.0, 0.0)
        got: list[bool] = []
        waiter = threading.Thread(target=lambda: got.append(q.wait(0.001, 5.0)))
        waiter.start()
        time.sleep(0.02)
        assert got == []  # still waiting for a window
        q.open(time.perf_counter() + 1.0)  # wakes it
        waiter.join(2.0)
        assert got == [True]
        q.close()
        waiter = threading.Thread(target=lambda: got.append(q.wait(0.001, 5.0)))
        waiter.start()
        time.sleep(0.02)
    waiter.join(2.0)  # the loop ended: nothing to wait for
    assert got == [True, False]
