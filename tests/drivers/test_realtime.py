"""drivers.realtime: GC frozen/disabled and the switch interval set inside, restored after."""

from __future__ import annotations

import gc
import sys

import pytest

from drivers.realtime import realtime_interpreter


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
