"""The driver brings up simulated drives built from dictionaries with the objects the
EPOS4 and iPOS EDS files declare (tests/drivers/vendor_dicts.py), and refuses clearly
what they cannot do."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.guard import SetpointGuard
from drivers.errors import ConfigurationError, MasterStalled
from drivers.spec import BusSpec

from .conftest import joint
from .hung import hung_master
from .vendor_dicts import epos4_like, export, ipos_like

sim_cell = pytest.importorskip("drivers.sim.cell")
RATE = 50.0


def _joints(tmp_path, ipos_csp: bool = True):
    js = []
    for nid in (1, 2):
        js.append(joint(nid, rated_current_a=None, rated_torque_nm=1.0, counts_per_rev=4096,
                        eds=export(epos4_like(nid), tmp_path / f"epos4_{nid}.eds")))
    for nid in (3, 4):
        js.append(joint(nid, rated_current_a=3.2, rated_torque_nm=1.27, counts_per_rev=2000,
                        eds=export(ipos_like(nid, csp=ipos_csp), tmp_path / f"ipos_{nid}.eds")))
    return js


def _guard(n: int) -> SetpointGuard:
    return SetpointGuard(-np.full(n, 3.0), np.full(n, 3.0), np.full(n, 2.0), np.full(n, 20.0),
                         1 / RATE)


@pytest.fixture
def env(channel, monkeypatch):
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.3)
    bus = BusSpec("virtual", channel)
    made = []

    def make(js, **kw):
        sim = sim_cell.SimCell(bus, js, [j.eds for j in js])
        cell = DriveCell(bus, js, js[0].eds, guard=_guard(len(js)), **kw)
        made.append((cell, sim))
        return cell, sim

    yield make
    for cell, sim in made:
        cell.shutdown()
        sim.shutdown()


def test_epos4_and_ipos_like_drives_come_up_and_run(env, tmp_path):
    cell, sim = env(_joints(tmp_path))
    cell.start(RATE)
    assert cell.torque_sources() == ("torque", "torque", "current", "current")
    samples = []
    cell.run(lambda k: 0.1 * (1 - np.cos(2 * k / RATE)) * np.ones(4), 30, samples.append, RATE)
    assert sum(s.valid for s in samples) >= 29
    last = samples[-1]
    assert np.all(np.abs(last.q - last.q_cmd) < 0.05) and np.all(last.q > 0.005)
    # EPOS4: watched by heartbeat (no RPDO event timer); iPOS: by its RPDO deadline
    for nid in (1, 2):
        assert sim.drive(nid)._read(0x1016, 1) == (127 << 16) | 250
    for nid in (3, 4):
        assert sim.drive(nid)._read(0x1400, 5) == 250  # the consumer time, > 10 periods
        assert sim.drive(nid)._read(0x6092, 1) == 2000  # a position unit is an increment
    assert not [w for w in cell.warnings if "cannot notice" in str(w["text"])]


def test_ipos_like_drives_quick_stop_on_their_rpdo_deadline_when_the_master_hangs(env, tmp_path):
    js = _joints(tmp_path)[2:]
    cell, sim = env(js)
    cell.start(RATE)
    with hung_master(cell, lambda k: np.zeros(2), 100, 10, RATE, hang_s=10.0) as errors:
        t_hang = time.time()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not all(d.connection_events for d in sim.drives):
            time.sleep(0.01)
        for d in sim.drives:
            assert d.connection_events, d.node_id
            t, kind, cob, state = d.connection_events[0]
            assert (kind, cob, state) == ("rpdo", 0x200 + d.node_id, "OPERATION_ENABLED")
            assert t - t_hang <= 0.25 + 0.05 + 1 / RATE
            assert d.state.name == "QUICK_STOP_ACTIVE"
    # no heartbeat consumer here: it is the stopped setpoint stream the master owns up to
    assert errors and isinstance(errors[0], MasterStalled) and "setpoints" in str(errors[0])
    assert all(d.state.name == "QUICK_STOP_ACTIVE" for d in sim.drives)


def test_ipos_without_csp_refused(env, tmp_path):
    cell, _ = env(_joints(tmp_path, ipos_csp=False))
    with pytest.raises(ConfigurationError, match="drive 3 does not support cyclic synchronous"):
        cell.start(RATE)


def test_epos4_without_0x1019_refuses_a_sync_counter(env, tmp_path):
    cell, _ = env(_joints(tmp_path)[:2], sync_counter=10)
    with pytest.raises(ConfigurationError, match="no 0x1019"):
        cell.start(RATE)
