"""Time-base check and repair (ident.session.timebase, ident.session.scan) and its report.

Sessions here are sampled on an exact 500 Hz grid (the drives latch on SYNC) but
stamped with uniform jitter of ± a fraction of the period around it (host-arrival
stamping), optionally with a ``cycle`` column, stalls and real gaps; every variant
shares the torque noise of the same nominal samples, so what differs is only the time
base.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ident.cli import main
from ident.config import PreprocessSettings
from ident.errors import InputError, TimeBaseError
from ident.model.robot import load_robot
from ident.pipeline import run
from ident.prep.preprocess import nominal_period, plan_preprocess, preprocess
from ident.session.files import read_session, write_session
from ident.session.scan import scan_session
from ident.session.timebase import block_offsets, fit_blocks, fit_grid, grid_labels, motion_residual
from tests.ident import simdata

RATE = 500.0
T = 1.0 / RATE
DURATION = 20.0
KW: dict[str, Any] = {"methods": ("wls",), "progress": False, "plots": False}
OFF = PreprocessSettings(repair_time_base=False)


@pytest.fixture(scope="module")
def sim() -> simdata.SimRobot:
    return simdata.sim_robot()


@pytest.fixture(scope="module")
def traj(sim) -> simdata.Fourier:
    return simdata.fourier(sim, 11)


def _stamped(path: Path, sim, traj, *, jitter: float = 0.0, cycle: bool = False,
             seed: int = 3, keep: Callable[[np.ndarray], np.ndarray] | None = None,
             stalls: tuple[int, ...] = (), delay: float = 0.0) -> Path:
    """Samples at ``k·T`` (k = nominal slot, ``keep`` selects the recorded ones), stamped
    at ``k·T`` ± ``jitter``·T; a stall at slot c stamps the samples of the next 50 ms
    when it ends, in a burst; ``delay``: one-sided arrival delay U(0, delay)·T."""
    k = np.arange(round(DURATION * RATE))
    if keep is not None:
        k = k[keep(k)]
    ts = k * T
    frame, _ = simdata.make_frame(sim, traj, ts, noise=0.005, seed=5, index=k)
    rng = np.random.default_rng(seed)
    st = ts + rng.uniform(-jitter, jitter, k.size) * T + rng.uniform(0, delay, k.size) * T
    for c in stalls:
        late = (k >= c) & (k < c + 25)
        st[late] = np.maximum(st[late], c * T + 0.050)
    if stalls or delay:  # a queue drains in order: at least 1 µs apart
        idx = np.arange(k.size) * 1e-6
        st = np.maximum.accumulate(st - idx) + idx
    frame["t"] = st - st[0]
    if cycle:
        frame["cycle"] = k.astype(np.int64) + 7
    write_session(path, frame, simdata.meta_for(sim, traj, RATE))
    return path


@pytest.fixture(scope="module")
def exact(tmp_path_factory, sim, traj) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("exact")
    path = _stamped(d / "exact.parquet", sim, traj)
    return {"path": path, "result": run(path, out_dir=d / "out", **KW)}


def _z(result: dict[str, Any], ref: dict[str, Any]) -> np.ndarray:
    """|base - base_ref| in units of the reference's WLS base_std."""
    b = np.asarray(result["methods"]["wls"]["base"])
    b0 = np.asarray(ref["methods"]["wls"]["base"])
    return np.abs(b - b0) / np.asarray(ref["methods"]["wls"]["base_std"])


# --- array functions ---------------------------------------------------------------


def test_fit_grid_ignores_stall_bursts_and_follows_drift() -> None:
    rng = np.random.default_rng(0)
    k = np.arange(20000)
    period = T * (1 + 50e-6)  # a clock 50 ppm off the nominal period
    t = 0.3 + k * period + rng.uniform(-0.2, 0.2, k.size) * T
    for c in range(1000, 20000, 1000):  # 50 ms stalls, their stamps late in a burst
        late = (k >= c) & (k < c + 25)
        t[late] = c * T + 0.05
    a, b = fit_grid(*fit_blocks(k, t, T), T)
    # over the whole segment, the fitted grid stays within 1 % of a period of the true one
    assert abs(b - period) * k.size < 0.01 * T
    assert abs(a - 0.3) < 0.01 * T


def test_fit_grid_of_a_staircase_keeps_the_nominal_slope() -> None:
    """Skipped slots with a SYNC counter: steps, no drift; the slope stays nominal."""
    k = np.arange(10000)
    t = k * T + 0.05 * (k // 1000)  # 50 ms every 2 s
    _, b = fit_grid(*fit_blocks(k, t, T), T, declared=T)
    assert b == T
    _, b = fit_grid(*fit_blocks(k, t, T), T)  # no declared rate: the fit is all there is
    assert b == pytest.approx(T * 1.025, rel=2e-3)


def test_an_estimated_period_off_by_more_than_drift_does_not_hold_the_slope() -> None:
    """The median interval of jittered stamps may be off by a few 1e-3: only a declared
    rate may hold the slope, an estimate must not."""
    rng = np.random.default_rng(4)
    k = np.arange(10000)
    t = k * T + rng.uniform(-0.25, 0.25, k.size) * T
    estimate = T * (1 + 3e-3)
    _, b = fit_grid(*fit_blocks(k, t, estimate), estimate)
    assert b == pytest.approx(T, rel=1e-5)


def test_grid_labels_keep_lost_samples_as_gaps() -> None:
    rng = np.random.default_rng(1)
    slots = np.flatnonzero(rng.random(5000) > 0.02)  # 2 % lost, some in runs
    t = 1.7 + slots * T * (1 - 30e-6) + rng.uniform(-0.3, 0.3, slots.size) * T
    k = grid_labels(t, block_offsets(t, T), T)
    np.testing.assert_array_equal(k - k[0], slots - slots[0])


def test_motion_residual_tells_the_true_time_base() -> None:
    rng = np.random.default_rng(2)
    true = np.arange(2000) * T
    stamps = true + rng.uniform(-0.05, 0.05, true.size) * T
    q = np.sin(2 * np.pi * 0.5 * true)[:, None]
    on_grid, on_stamps = motion_residual(q, true, stamps)
    assert on_stamps > 100 * on_grid
    q_irregular = np.sin(2 * np.pi * 0.5 * stamps)[:, None]  # sampled at the stamps
    on_grid, on_stamps = motion_residual(q_irregular, true, stamps)
    assert on_grid > 100 * on_stamps


# --- sessions: identification with and without the repair -------------------------


@pytest.mark.parametrize("cycle", [False, True], ids=["stamps", "cycle"])
@pytest.mark.parametrize("jitter", [0.05, 0.10, 0.15, 0.25])
def test_jittered_stamps_identify_within_2_sigma_of_exact_ones(tmp_path: Path, sim, traj,
                                                               exact, jitter, cycle) -> None:
    path = _stamped(tmp_path / "j.parquet", sim, traj, jitter=jitter, cycle=cycle)
    fixed = run(path, out_dir=tmp_path / "fixed", **KW)
    raw = run(path, out_dir=tmp_path / "raw", settings=OFF, **KW)
    z_fixed, z_raw = _z(fixed, exact["result"]), _z(raw, exact["result"])
    assert z_fixed.max() < 2.0, z_fixed.max()
    # not vacuous: without the repair the same file is several sigma off
    assert z_raw.max() > 5.0 and z_raw.max() > 20 * z_fixed.max(), (z_raw.max(), z_fixed.max())
    tb = fixed["preprocessing"]["time_base"]
    assert tb["method"] == "grid" and tb["repaired_samples"] == DURATION * RATE
    assert tb["slots_from"] == ("cycle column" if cycle else "stamps (nearest grid slot)")
    assert tb["jitter_before"]["max_pct"] == pytest.approx(100 * jitter, rel=0.05)
    assert tb["jitter_before"]["p50_pct"] == pytest.approx(50 * jitter, rel=0.1)
    assert tb["jitter_after"]["max_s"] == 0.0
    assert raw["preprocessing"]["time_base"]["method"] == "off"
    assert np.all(np.asarray(fixed["methods"]["wls"]["train_rms"])
                  <= 1.05 * np.asarray(exact["result"]["methods"]["wls"]["train_rms"]))


def test_exact_stamps_are_left_exactly_as_they_are(tmp_path: Path, sim, traj, exact) -> None:
    robot = load_robot()
    for cycle in (False, True):
        path = _stamped(tmp_path / f"e{cycle}.parquet", sim, traj, cycle=cycle)
        s = read_session(path, robot)
        scan = scan_session(s, nominal_period(s), 3.5, 0.01)
        assert scan.source is s and scan.time_base["method"] == "as_given"
        on, off = preprocess(s), preprocess(s, OFF)
        for key in ("t", "q", "dq", "ddq", "tau", "coulomb"):
            np.testing.assert_array_equal(getattr(on, key), getattr(off, key))
    res = exact["result"]
    assert res["preprocessing"]["resample"].startswith("none")
    assert res["preprocessing"]["time_base"]["jitter_before"]["max_pct"] < 1e-6
    assert "no 'timing' block: t was taken as given" in \
        res["preprocessing"]["time_base"]["statement"]
    assert res["warnings"] == []


def test_truly_irregular_samples_keep_their_stamps(tmp_path: Path, sim, traj) -> None:
    """Samples really taken at jittered instants: the motion fits the stamps, so they stay
    (and are resampled as before)."""
    path, _ = simdata.write(tmp_path / "irr.parquet", sim, 11, traj=traj, duration=20.0,
                            rate_hz=RATE, jitter=0.2)
    s = read_session(path, load_robot())
    scan = scan_session(s, nominal_period(s), 3.5, 0.01)
    assert scan.source is s and scan.time_base["method"] == "stamps"
    assert scan.time_base["motion_check"]["stamps_over_grid"] < 0.01


def test_stalls_with_a_cycle_column_are_repaired(tmp_path: Path, sim, traj, exact) -> None:
    stalls = tuple(range(1000, 10000, 1000))  # 50 ms every 2 s
    path = _stamped(tmp_path / "stall.parquet", sim, traj, jitter=0.05, cycle=True,
                    stalls=stalls)
    fixed = run(path, out_dir=tmp_path / "fixed", **KW)
    raw = run(path, out_dir=tmp_path / "raw", settings=OFF, **KW)
    tb = fixed["preprocessing"]["time_base"]
    assert tb["method"] == "grid" and tb["segments"] == 1
    assert tb["late_stamps"] >= 9 * 20  # most of each burst more than a period late
    assert tb["jitter_before"]["max_s"] == pytest.approx(0.050, rel=0.02)
    assert _z(fixed, exact["result"]).max() < 2.0
    assert _z(raw, exact["result"]).max() > 10.0
    assert any("after their slot" in w for w in fixed["warnings"])
    assert fixed["preprocessing"]["segments"] == 1  # the bursts are no gaps


def test_stalls_without_a_cycle_column_are_put_back_in_order(tmp_path: Path, sim, traj,
                                                             exact) -> None:
    """A stalled host logger: 50 ms without stamps, then the queued samples stamped in a
    burst, nothing lost. No slot can be told stamp by stamp, but the order can."""
    stalls = tuple(range(1000, 10000, 1000))
    path = _stamped(tmp_path / "stall.parquet", sim, traj, jitter=0.05, stalls=stalls)
    fixed = run(path, out_dir=tmp_path / "fixed", **KW)
    raw = run(path, out_dir=tmp_path / "raw", settings=OFF, **KW)
    tb = fixed["preprocessing"]["time_base"]
    assert tb["method"] == "order" and tb["repaired_samples"] == DURATION * RATE
    assert _z(fixed, exact["result"]).max() < 2.0
    assert _z(raw, exact["result"]).max() > 10.0


@pytest.mark.parametrize("cycle", [False, True], ids=["stamps", "cycle"])
def test_real_gaps_stay_gaps_and_split_segments(tmp_path: Path, sim, traj, cycle) -> None:
    lost = np.random.default_rng(9).random(round(DURATION * RATE)) < 0.01

    def keep(k: np.ndarray) -> np.ndarray:  # 1 s lost at 6 s, 1 % single losses
        return ((k < 3000) | (k >= 3500)) & (~lost[k] | (k == 0))

    path = _stamped(tmp_path / "gap.parquet", sim, traj, jitter=0.2, cycle=cycle, keep=keep)
    s = read_session(path, load_robot())
    scan = scan_session(s, nominal_period(s), 3.5, 0.01)
    tb = scan.time_base
    assert tb["method"] == "grid" and tb["segments"] == 2 and tb["gaps"] == 1
    slots = np.flatnonzero(keep(np.arange(round(DURATION * RATE))))
    d = np.diff(slots)
    across = int(np.argmax(slots >= 3500)) - 1  # the interval over the gap
    assert tb["lost_samples"] == np.sum(d - 1) - (d[across] - 1)
    t = scan.source.t
    for seg in (slots < 3000, slots >= 3500):  # every sample back on its own slot
        off = t[seg] - slots[seg] * T
        # the fit through 6 s of ±20 % stamps: within 2 % of a period end to end
        assert np.ptp(off) < 0.02 * T
        np.testing.assert_array_equal(np.rint((t[seg] - off[0]) / T), slots[seg])
    step = (t[np.argmax(slots >= 3500)] - t[np.argmax(slots >= 3500) - 1]) / T
    first_after = slots[slots >= 3500][0]
    assert step == pytest.approx(first_after - slots[slots < 3000][-1], abs=0.05)
    plan = plan_preprocess(s)
    assert plan.info["segments"] == 2


def test_a_cycle_column_that_goes_back_is_refused(tmp_path: Path, sim, traj) -> None:
    path = _stamped(tmp_path / "c.parquet", sim, traj, jitter=0.1, cycle=True)
    import pandas as pd

    frame = pd.read_parquet(path)
    frame.loc[4000, "cycle"] = frame.loc[3999, "cycle"]
    write_session(path, frame, simdata.meta_for(sim, traj, RATE))
    with pytest.raises(TimeBaseError, match=r"cycle is not strictly increasing .* row 4000"):
        plan_preprocess(read_session(path, load_robot()))


def test_stamps_too_far_off_any_grid_are_refused_with_one_sentence(tmp_path: Path, sim,
                                                                   traj, capsys) -> None:
    """Regular samples stamped on arrival with delays up to 1.5 periods, 1 % of them
    lost, and no cycle column: no sample's slot can be told, the stamps do not fit the
    motion, and the order does not place the samples either."""
    lost = np.random.default_rng(9).random(round(DURATION * RATE)) < 0.01

    def keep(k: np.ndarray) -> np.ndarray:
        return ~lost[k] | (k == 0)

    path = _stamped(tmp_path / "broken.parquet", sim, traj, delay=1.5, keep=keep)
    with pytest.raises(TimeBaseError) as info:
        run(path, out_dir=tmp_path / "o", **KW)
    assert isinstance(info.value, InputError)
    msg = str(info.value)
    assert "too broken to identify from" in msg and msg.count(". ") == 0
    code = main(["run", str(path), "--out", str(tmp_path / "o2"), "--methods", "wls",
                 "--quiet", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "too broken" in err[0], err
    assert not (tmp_path / "o2" / "result.json").exists()
    # the same arrivals with the cycle counter are repairable, and so are they without
    # it when no sample was lost (their order places them)
    for name, kw, method in (("cyc", {"cycle": True, "keep": keep}, "grid"),
                             ("none_lost", {}, "order")):
        ok = _stamped(tmp_path / f"{name}.parquet", sim, traj, delay=1.5, **kw)
        res = run(ok, out_dir=tmp_path / f"o_{name}", **KW)
        assert res["preprocessing"]["time_base"]["method"] == method


# --- report and result fields ------------------------------------------------------


def test_timing_block_and_data_quality_reach_result_and_report(tmp_path: Path, sim,
                                                               traj) -> None:
    path = _stamped(tmp_path / "q.parquet", sim, traj, jitter=0.15, cycle=True)
    import pandas as pd

    frame = pd.read_parquet(path)
    n = len(frame)
    frame["stale"] = False
    frame.loc[100:129, "stale"] = True
    frame.loc[100:129, "valid"] = False
    frame["clipped"] = False
    frame.loc[2000:2099, "clipped"] = True
    top = frame["tau2"].abs().max() * 1.2  # a flat top on joint 2: 40 samples at the limit
    frame.loc[5000:5039, "tau2"] = top
    frame.loc[7000:9999, [f"q{i}" for i in range(1, 7)]] = \
        frame.loc[7000, [f"q{i}" for i in range(1, 7)]].to_numpy()  # 6 s at standstill
    meta = simdata.meta_for(sim, traj, RATE)
    meta["timing"] = {"t_source": "master_clock", "period_s": T, "skipped_sync_slots": 40,
                      "stamp_jitter_s": {"p50": 1.5e-4, "p99": 3e-4, "max": 3e-4},
                      "stale_rows": 30, "ambiguous_answers": 200}
    write_session(path, frame, meta)
    res = run(path, out_dir=tmp_path / "out", **KW)
    on_disk = json.loads((tmp_path / "out" / "result.json").read_text())
    assert on_disk["warnings"] == res["warnings"]
    tb = on_disk["preprocessing"]["time_base"]
    assert tb["timing"]["t_source"] == "master_clock"
    assert "'master_clock'" in tb["statement"]
    dq = on_disk["data_quality"]
    assert dq["invalid_rows"] == 30 and dq["stale_rows"] == 30 and dq["stale_rows_valid"] == 0
    assert dq["clipped_rows"] == 100 and dq["clipped_rows_valid"] == 100
    assert dq["skipped_sync_slots"] == 40 and dq["ambiguous_answers_meta"] == 200
    assert dq["torque_at_max_longest_run"][1] == 40
    assert dq["standstill_fraction"] == pytest.approx(3000 / n, abs=0.01)
    assert dq["thresholds"]["standstill_fraction"] == 0.2
    text = " | ".join(res["warnings"])
    for what in ("SYNC slots", "stale rows or ambiguous", "stamp jitter", "flagged clipped",
                 "joint2 sits at its largest", "standstill"):
        assert what in text, what
    assert "invalid" not in text  # 0.3 % invalid rows: under the 1 % threshold
    report = (tmp_path / "out" / "report.md").read_text()
    for what in ("## Time base", "## Data quality", "## Warnings", "jitter before",
                 "timing block: t_source", "master_clock"):
        assert what in report, what


def test_a_clean_session_warns_nothing(exact) -> None:
    res = exact["result"]
    assert res["warnings"] == [] and res["data_quality"]["standstill_fraction"] == 0.0
    assert res["data_quality"]["torque_at_max_longest_run"] == [1] * 6


@pytest.mark.parametrize("physics", ["sync_clocked", "real_time"])
def test_skipped_slots_follow_the_time_base_the_motion_fits(tmp_path: Path, sim, traj, exact,
                                                            physics) -> None:
    """A master 50 ms late every 2 s, its SYNC counter consecutive: stamps with steps.
    Drives clocked by SYNC moved one period per cycle (the grid is true); drives on their
    own clock moved on meanwhile (the stamps are true). The motion check tells them apart."""
    k = np.arange(round(DURATION * RATE))
    stamps = k * T + 0.050 * (k // 1000)
    times = k * T if physics == "sync_clocked" else stamps
    frame, _ = simdata.make_frame(sim, traj, times, noise=0.005, seed=5, index=k)
    frame["t"] = stamps
    frame["cycle"] = k
    path = tmp_path / "skip.parquet"
    write_session(path, frame, simdata.meta_for(sim, traj, RATE))
    res = run(path, out_dir=tmp_path / "o", **KW)
    tb = res["preprocessing"]["time_base"]
    if physics == "sync_clocked":
        assert tb["method"] == "grid" and tb["fitted_period_s"] == T
        assert _z(res, exact["result"]).max() < 2.0
        assert res["preprocessing"]["segments"] == 1
    else:
        assert tb["method"] == "stamps"
        assert res["preprocessing"]["segments"] == 10  # split at every 50 ms hole


def test_keep_stamps_flag_turns_the_repair_off(tmp_path: Path, sim, traj) -> None:
    path = _stamped(tmp_path / "j.parquet", sim, traj, jitter=0.1)
    for flags, method in (([], "grid"), (["--keep-stamps"], "off")):
        out = tmp_path / f"o{len(flags)}"
        assert main(["run", str(path), "--out", str(out), "--methods", "wls", "--quiet",
                     "--no-plots", *flags]) == 0
        res = json.loads((out / "result.json").read_text())
        assert res["preprocessing"]["time_base"]["method"] == method
        assert res["preprocessing"]["settings"]["repair_time_base"] is (not flags)


def test_streamed_repair_equals_the_in_memory_one(tmp_path: Path, sim, traj,
                                                  monkeypatch) -> None:
    """Small row groups and batches: the file streamed through RetimedSessionFile gives
    the arrays of the in-memory repaired session, bit for bit."""
    import ident.session.files
    import ident.session.rules
    from ident.session.stream import open_session

    monkeypatch.setattr(ident.session.files, "ROW_GROUP_ROWS", 700)
    monkeypatch.setattr(ident.session.rules, "BATCH_ROWS", 300)
    robot = load_robot()
    for cycle in (False, True):
        path = _stamped(tmp_path / f"s{cycle}.parquet", sim, traj, jitter=0.2, cycle=cycle,
                        keep=lambda k: (k < 4000) | (k >= 4300))
        import pandas as pd

        frame = pd.read_parquet(path)
        frame.loc[6000:6010, "valid"] = False
        write_session(path, frame, simdata.meta_for(sim, traj, RATE))
        mem = preprocess(read_session(path, robot), chunk=500)
        streamed = preprocess(open_session(path, robot), chunk=500)
        assert mem.info == streamed.info
        assert mem.info["time_base"]["method"] == "grid" and mem.info["segments"] == 3
        for key in ("t", "q", "dq", "ddq", "tau", "coulomb", "segment"):
            np.testing.assert_array_equal(getattr(streamed, key), getattr(mem, key))


def test_rows_outside_the_phase_are_not_counted_invalid(tmp_path: Path, sim, traj) -> None:
    path = _stamped(tmp_path / "p.parquet", sim, traj, jitter=0.1, cycle=True)
    import pandas as pd

    frame = pd.read_parquet(path)
    frame["phase"] = ["approach"] * 2000 + ["trajectory"] * (len(frame) - 2000)
    frame.loc[5000:5004, "valid"] = False
    write_session(path, frame, simdata.meta_for(sim, traj, RATE))
    res = run(path, out_dir=tmp_path / "o", phase="trajectory", **KW)
    dq = res["data_quality"]
    assert dq["invalid_rows"] == 5 and dq["used_rows"] == len(frame) - 2005
    assert not any("invalid" in w for w in res["warnings"])
    assert res["preprocessing"]["time_base"]["method"] == "grid"


def test_show_prints_time_base_data_quality_and_warnings(tmp_path: Path, sim, traj,
                                                         capsys) -> None:
    path = _stamped(tmp_path / "w.parquet", sim, traj, jitter=0.2, cycle=True,
                    stalls=(3000,))
    res = run(path, out_dir=tmp_path / "o", **KW)
    assert main(["show", str(tmp_path / "o" / "result.json")]) == 0
    text = capsys.readouterr().out
    assert "Time base" in text and "Data quality" in text and "jitter before" in text
    assert text.rstrip().endswith(res["warnings"][-1])
    assert any(w.startswith("stamp jitter p99 is 19.9 %") for w in res["warnings"])


def test_no_declared_rate_the_period_comes_from_the_fit(tmp_path: Path, sim, traj,
                                                        exact) -> None:
    """Without rate_hz the nominal period is the median interval, off by ~1e-3 with
    ±25 % jitter: the fitted slope, not that estimate, must set the grid."""
    path = _stamped(tmp_path / "j.parquet", sim, traj, jitter=0.25)
    import pandas as pd

    frame = pd.read_parquet(path)
    write_session(path, frame, simdata.meta_for(sim, traj))  # no rate_hz
    res = run(path, out_dir=tmp_path / "o", **KW)
    tb = res["preprocessing"]["time_base"]
    assert tb["method"] == "grid" and tb["period_s"] != T
    assert tb["fitted_period_s"] == pytest.approx(T, rel=1e-5)
    assert _z(res, exact["result"]).max() < 2.0


def test_without_rate_lost_samples_do_not_bias_the_period(tmp_path: Path, sim, traj) -> None:
    """±30 % jitter, 2 % lost, no rate_hz: the median interval is 0.7 % long (the lost
    samples' double intervals), too far for the local grids; the scan's own period
    leaves the lost ones out."""
    lost = np.random.default_rng(5 + 2).random(round(DURATION * RATE)) < 0.02

    def keep(k: np.ndarray) -> np.ndarray:
        return ~lost[k] | (k == 0)

    path = _stamped(tmp_path / "j.parquet", sim, traj, jitter=0.3, keep=keep, seed=8)
    import pandas as pd

    write_session(path, pd.read_parquet(path), simdata.meta_for(sim, traj))  # no rate_hz
    s = read_session(path, load_robot())
    assert nominal_period(s) > T * 1.004
    scan = scan_session(s, nominal_period(s), 3.5, 0.01)
    assert scan.time_base["method"] == "grid"
    slots = np.flatnonzero(keep(np.arange(round(DURATION * RATE))))
    assert scan.time_base["lost_samples"] == slots[-1] - slots[0] + 1 - slots.size


def test_a_session_built_from_arrays_is_scanned_too(sim, traj) -> None:
    """No file behind it (an array API's Session): no extra columns, the stamps alone."""
    import dataclasses

    from ident.session.files import Session

    k = np.arange(5000)
    frame, _ = simdata.make_frame(sim, traj, k * T, index=k)
    rng = np.random.default_rng(1)
    t = k * T + rng.uniform(-0.2, 0.2, k.size) * T
    q = frame[[f"q{i}" for i in range(1, 7)]].to_numpy()
    tau = frame[[f"tau{i}" for i in range(1, 7)]].to_numpy()
    s = Session(path=Path("<arrays>"), sha256="", t=t, q=q, tau=tau, dq=None,
                valid=np.ones(k.size, dtype=bool), joint_names=tuple(sim.joint_names),
                meta={"format": "dynid.session/1", "rate_hz": RATE})
    scan = scan_session(s, T, 3.5, 0.01)
    assert scan.time_base["method"] == "grid" and scan.time_base["slots_from"].startswith("st")
    assert isinstance(scan.source, Session) and dataclasses.is_dataclass(scan.source)
    assert np.ptp(scan.source.t - k * T) < 0.02 * T


def test_validation_sets_are_repaired_and_warn_under_their_label(tmp_path: Path, sim, traj,
                                                                 exact) -> None:
    val = _stamped(tmp_path / "val.parquet", sim, simdata.fourier(sim, 13), jitter=0.2,
                   cycle=True)
    res = run(exact["path"], out_dir=tmp_path / "o", validations=[("v", val)], **KW)
    rec = res["validation"][0]
    assert rec["preprocessing"]["time_base"]["method"] == "grid"
    assert any(w.startswith("validation set 'v': stamp jitter p99") for w in res["warnings"])
    rel = np.asarray(rec["rms"]["wls"]) / np.asarray(rec["torque_rms"])
    assert np.all(rel < 0.01), rel
