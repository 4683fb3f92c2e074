"""The drive cell over buses whose stamps are not ideal wire times: every valid sample is
the answer to its own SYNC (checked against the simulator's truth), whatever the stamps."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.cell.drive_cell import CycleSample, DriveCell
from drivers.cycle.answers import StampMode
from drivers.spec import BusSpec

from . import stampbus
from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints

sim_cell = pytest.importorskip("drivers.sim.cell")
sim_faults = pytest.importorskip("drivers.sim.faults")

PERIOD = 1.0 / RATE
DRIFT_PPM = 300.0
OFFSET_S = -1.7e9  # an adapter clock counting from its own start
NEAR_OFFSET_S = -0.25  # an adapter clock set to the host's at open, now 250 ms behind
CASES = {  # case: (backend, its options, how the cell must file answers)
    "virtual": ("virtual", {}, StampMode.HOST),
    # a serial-line adapter: frames 0.05-0.3 periods late, now and then 0.8-1.4, stamped
    # on arrival
    "arrival": ("test_arrival", {"delay_min_s": 0.05 * PERIOD, "delay_max_s": 0.3 * PERIOD,
                      "hiccup_p": 0.03, "hiccup_min_s": 0.8 * PERIOD,
                      "hiccup_max_s": 1.4 * PERIOD, "seed": 3}, StampMode.ARRIVAL),
    "skew": ("test_skew", {"offset_s": OFFSET_S, "drift_ppm": DRIFT_PPM}, StampMode.BUS),
    "skew_near": ("test_skew", {"offset_s": NEAR_OFFSET_S, "drift_ppm": -DRIFT_PPM},
                  StampMode.BUS),
}
TOL = 1e-4  # rad: far above encoder resolution, far below one cycle's motion


def moving(k: int) -> np.ndarray:
    """(6,) rad: moving fast enough that consecutive SYNCs' positions differ by >> TOL."""
    t = k / RATE
    return 0.15 * (1.0 - np.cos(4.0 * t)) * np.linspace(1.0, 0.6, 6)


@pytest.fixture(params=sorted(CASES))
def stamped(request, channel, monkeypatch):
    """(cell, sim, case): simulated drives on plain ``virtual``, the master on the
    backend under test, same channel."""
    stampbus.register(monkeypatch)
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    case = request.param
    name, options, _ = CASES[case]
    sim = sim_cell.SimCell(BusSpec("virtual", channel), joints(), GSK_EDS,
                           faults=sim_faults.FaultPlan([]))
    cell = DriveCell(BusSpec(name, channel, options=options), joints(), GSK_EDS, guard=guard())
    yield cell, sim, case
    cell.shutdown()
    sim.shutdown()


def _own_sync_errors(samples: list[CycleSample], sim) -> tuple[np.ndarray, np.ndarray]:
    """Per valid sample: |q - truth at its own SYNC| (max over joints), and the same
    against the SYNC before (what a stale answer would match)."""
    truth = sim.truth_arrays()
    row = {int(s): i for i, s in enumerate(truth["sync_index"])}
    tq = truth["q"]
    valid = [s for s in samples if s.valid]
    best = None
    for shift in range(-2, 4):  # run cycle k is the simulator's SYNC k + 1 + shift
        pairs = [(s, row.get(s.cycle + 1 + shift)) for s in valid]
        pairs = [(s, i) for s, i in pairs if i is not None and i > 0]
        if len(pairs) < 0.9 * len(valid):
            continue
        q = np.stack([s.q for s, _ in pairs])
        idx = np.array([i for _, i in pairs])
        own = np.max(np.abs(q - tq[idx]), axis=1)
        prev = np.max(np.abs(q - tq[idx - 1]), axis=1)
        if best is None or np.median(own) < np.median(best[0]):
            best = (own, prev)
    assert best is not None
    return best


def test_no_stale_sample_in_a_valid_row(stamped) -> None:
    cell, sim, name = stamped
    assert cell.stamp_mode == CASES[name][2]
    cell.start(RATE)
    samples: list[CycleSample] = []
    cell.run(moving, 150, samples.append, RATE)
    own, prev = _own_sync_errors(samples, sim)
    assert np.all(own < TOL), (name, int(np.sum(own >= TOL)), float(own.max()))
    assert np.median(prev) > 10 * TOL  # a stale answer would have been seen
    stale = [s for s in samples if s.stale]
    assert all(not s.valid for s in stale)
    n_valid = sum(s.valid for s in samples)
    if name == "arrival":
        # answers up to 1.4 periods late; a group of them read only after the next SYNC
        # could belong to two SYNCs and is used in neither (how often depends on this
        # machine's timing; test_cell_attribution.py pins the rule down)
        assert not stale or cell.ambiguous_answers > 0  # stale rows come from those only
        assert n_valid > 0.6 * len(samples)
    else:
        assert cell.ambiguous_answers == 0 and not stale
        assert n_valid >= len(samples) - 3  # a loaded 2-core box may miss a deadline
    if name.startswith("skew"):
        offset, drift = CASES[name][1]["offset_s"], CASES[name][1]["drift_ppm"]
        clock = cell.adapter_clock()
        assert clock is not None
        assert clock["drift_ppm"] == pytest.approx(drift, abs=30.0)
        # the adapter's stamp minus the host's at the first SYNC
        assert clock["offset_s"] == pytest.approx(offset, abs=0.01)
        t_bus = np.array([s.t_bus for s in samples])
        assert t_bus[0] == 0.0 and np.all(np.diff(t_bus) > 0)


def test_adapter_clock_fit_ignores_a_stalled_pair() -> None:
    """One SYNC whose host send time a scheduling stall put 5 ms off the line must not
    move the fitted drift (a plain least-squares line moved it by ~600 ppm here)."""
    from drivers.cycle.answers import clock_fit

    rng = np.random.default_rng(3)
    host = np.arange(150) / 200.0  # 0.75 s of SYNCs at 200 Hz
    bus = 0.25 + (1 + DRIFT_PPM * 1e-6) * host + rng.normal(0.0, 2e-6, host.size)
    bus[140] += 5e-3  # the stalled pair, near the end where it weighs most
    plain = (np.polyfit(host, bus, 1)[0] - 1.0) * 1e6
    assert abs(plain - DRIFT_PPM) > 100.0  # the case this fit exists for
    slope, icpt, resid = clock_fit(host, bus)
    assert (slope - 1.0) * 1e6 == pytest.approx(DRIFT_PPM, abs=5.0)
    assert icpt == pytest.approx(0.25, abs=1e-5)
    assert resid.size == host.size - 1 and np.sqrt(np.mean(resid**2)) < 1e-5
    # exact pairs keep every point
    slope, _, resid = clock_fit(host, 0.25 + (1 + DRIFT_PPM * 1e-6) * host)
    assert resid.size == host.size and (slope - 1.0) * 1e6 == pytest.approx(DRIFT_PPM)
