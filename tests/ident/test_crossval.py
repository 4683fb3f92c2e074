"""K-fold cross-validation over trajectory periods."""

from __future__ import annotations

import numpy as np
import pytest

from ident.estimators.crossval import FoldBuilders, merge, trajectory_period_s
from ident.estimators.lsq import LSQBuilder
from ident.pipeline import run
from tests.ident import simdata


def test_merged_fold_factors_equal_the_whole_problem() -> None:
    rng = np.random.default_rng(0)
    n, r = 3, 5
    whole = LSQBuilder(n, r)
    parts = [LSQBuilder(n, r) for _ in range(3)]
    for k in range(6):
        yb, tau = rng.normal(size=(40, n, r)), rng.normal(size=(40, n))
        whole.add(yb, tau)
        parts[k % 3].add(yb, tau)
    merged, ref = merge([p.build() for p in parts]), whole.build()
    for _ in range(5):
        beta = rng.normal(size=r)
        np.testing.assert_allclose(merged.residual_ss(beta), ref.residual_ss(beta), rtol=1e-12)
    np.testing.assert_array_equal(merged.rows, ref.rows)


def test_folds_hold_whole_periods_or_contiguous_spans() -> None:
    t = np.arange(0, 40, 0.5)
    fb = FoldBuilders(1, 1, 4, 0.0, 40.0, period=5.0)
    f = fb.fold_of(t)
    assert fb.by_period and np.all(f == (t // 5).astype(int) % 4)
    fc = FoldBuilders(1, 1, 4, 0.0, 40.0, period=None)
    assert not fc.by_period and np.all(fc.fold_of(t) == (t // 10).astype(int))
    # fewer periods than folds: contiguous
    assert not FoldBuilders(1, 1, 4, 0.0, 40.0, period=15.0).by_period
    assert trajectory_period_s({"trajectory": {"base_frequency_hz": 0.1}}) == 10.0
    assert trajectory_period_s({}) is None


def test_interleaved_blocks_rotate_through_the_folds_and_spread_standstills() -> None:
    """Model selection's folds: blocks of ~2 s, never a whole number of folds per period
    (each fold sees every phase of the excitation), so two standstills in periods of the
    same residue (one fold, dealt by period) reach several folds.
    """
    # 10 s periods: 5 blocks of 2 s per period (5 is no multiple of 4)
    assert FoldBuilders.block_length(2.0, 10.0, 4) == 2.0
    # 8 s periods: 4 blocks would lock each phase to one fold; 5 blocks of 1.6 s instead
    assert FoldBuilders.block_length(2.0, 8.0, 4) == pytest.approx(1.6)
    assert FoldBuilders.block_length(2.0, None, 4) == 2.0
    fb = FoldBuilders(1, 1, 4, 0.0, 80.0, period=10.0, block_s=2.0)
    assert not fb.by_period and "interleaved blocks of 2 s" in fb.split
    t = np.arange(0, 80, 0.01)
    f = fb.fold_of(t)
    np.testing.assert_array_equal(f, (t // 2.0).astype(int) % 4)
    phase = (t % 10.0) // 2.0
    for k in range(4):  # every fold holds every fifth of the period
        assert set(phase[f == k]) == {0, 1, 2, 3, 4}
    rest = ((t >= 25) & (t < 28)) | ((t >= 65) & (t < 68))  # periods 2 and 6
    by_period = FoldBuilders(1, 1, 4, 0.0, 80.0, period=10.0).fold_of(t)
    assert set(by_period[rest]) == {2}  # held out together: no training set has a rest
    for k in range(4):  # with blocks, every training set holds some standstill
        assert np.any(rest & (f != k))


def test_cross_validation_rms_is_the_noise_level(tmp_path) -> None:
    sim = simdata.sim_robot()
    clean, _ = simdata.write(tmp_path / "c.parquet", sim, 1, duration=40.0)
    res = run(clean, out_dir=tmp_path / "oc", methods=("ols", "wls"), progress=False,
              plots=False, cv_folds=4)
    cv = res["cross_validation"]
    assert cv["folds"] == 4 and "periods of 10 s" in cv["split"]
    # noise-free: what is left is the preprocessing's own error, held out or not
    train = np.asarray(res["methods"]["wls"]["train_rms"])
    assert np.all(np.asarray(cv["rms"]["wls"]) < 2.0 * train), (cv["rms"], train)
    noisy, _ = simdata.write(tmp_path / "n.parquet", sim, 1, duration=40.0, noise=0.05)
    res = run(noisy, out_dir=tmp_path / "on", methods=("wls",), progress=False, plots=False,
              cv_folds=4)
    cv_rms = np.asarray(res["cross_validation"]["rms"]["wls"])
    train = np.asarray(res["methods"]["wls"]["train_rms"])
    # held out: a little above the training residual (the filtered noise), never below
    assert np.all(cv_rms >= train) and np.all(cv_rms < 1.3 * train), (cv_rms, train)
    from ident.report.markdown import tables

    assert "Cross-validation torque RMS" in tables(res)


def test_poorly_identified_base_parameters_are_flagged(tmp_path) -> None:
    sim = simdata.sim_robot()
    short = simdata.fourier(sim, 1, fill=0.08)
    path, _ = simdata.write(tmp_path / "s.parquet", sim, 1, duration=10.0, noise=0.05,
                            traj=short)
    res = run(path, out_dir=tmp_path / "o", methods=("wls",), progress=False, plots=False)
    rec = res["methods"]["wls"]
    rel = np.asarray([np.inf if x is None else x for x in rec["base_rel_std_pct"]])
    flagged = rec["base_poorly_identified"]
    assert flagged == [i for i, x in enumerate(rel) if not x <= 10.0] and flagged
    assert len(flagged) < len(rel)
    from ident.report.markdown import tables

    assert "(poor)" in tables(res)
