"""ident.prep.preprocess: derived settings, resampling, gaps, derivatives, trimming, decimation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ident.config import PreprocessSettings
from ident.errors import ConfigError
from ident.model.robot import load_robot
from ident.prep.preprocess import (
    preprocess,
    resolve_settings,
    segments_of,
    trajectory_bandwidth_hz,
)
from ident.session.files import read_session, write_session
from tests.ident import simdata


@pytest.fixture(scope="module")
def sim() -> simdata.SimRobot:
    return simdata.sim_robot()


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _session(tmp: Path, sim, robot, *, meta_traj: bool = True, frame_fn=None, **kw):
    traj = simdata.fourier(sim, 5)
    t, k = simdata.sample_indices(kw.pop("duration", 20.0), kw.pop("rate", 200.0),
                                  jitter=kw.pop("jitter", 0.0), drop=kw.pop("drop", 0.0),
                                  seed=5)
    frame, _ = simdata.make_frame(sim, traj, t, index=k, **kw)
    if frame_fn is not None:
        frame = frame_fn(frame)
    meta = simdata.meta_for(sim, traj if meta_traj else None, 200.0)
    path = tmp / "s.parquet"
    write_session(path, frame, meta)
    return read_session(path, robot), traj


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((a - b) ** 2, axis=0)) / np.sqrt(np.mean(b**2, axis=0))


def test_segments_split_at_long_gaps_only() -> None:
    t = np.r_[np.arange(10) * 0.01, 0.09 + 0.03 + np.arange(5) * 0.01, 1.0 + np.arange(4) * 0.01]
    segs = segments_of(t, 0.01, 3.5)
    assert [(s.start, s.stop) for s in segs] == [(0, 15), (15, 19)]


def test_bandwidth_from_metadata_in_hz_rad_or_kind() -> None:
    assert trajectory_bandwidth_hz({"trajectory": {"order": 5, "base_frequency_hz": 0.1}}) == \
        pytest.approx(0.5)
    assert trajectory_bandwidth_hz({"trajectory": {"kind": "fourier5", "wf": 2 * math.pi * 0.2}}) \
        == pytest.approx(1.0)
    assert trajectory_bandwidth_hz({"trajectory": {"kind": "line"}}) is None
    assert trajectory_bandwidth_hz({}) is None


def test_bandwidth_from_the_trajectory_file_daq_names(tmp_path: Path) -> None:
    (tmp_path / "f5.traj.json").write_text(
        json.dumps({"kind": "fourier", "order": 5, "wf": 2 * math.pi * 0.05, "a": [], "b": []})
    )
    meta = {"trajectory": {"kind": "fourier", "file": "f5.traj.json", "periods": 2}}
    assert trajectory_bandwidth_hz(meta, tmp_path) == pytest.approx(0.25)
    assert trajectory_bandwidth_hz(meta) is None  # no folder: the file is not looked for
    (tmp_path / "f5.traj.json").write_text("{broken")
    assert trajectory_bandwidth_hz(meta, tmp_path) is None


def test_cutoff_from_metadata_and_from_spectrum(tmp_path: Path, sim, robot) -> None:
    s, _ = _session(tmp_path, sim, robot)
    r = resolve_settings(s, PreprocessSettings())
    assert r.cutoff_hz == pytest.approx(10 * 5 * 0.1)
    assert r.rate_hz == pytest.approx(200.0)
    assert r.trim_s == pytest.approx(3.0 / r.cutoff_hz + 2 / 200.0)
    s2, _ = _session(tmp_path, sim, robot, meta_traj=False)
    r2 = resolve_settings(s2, PreprocessSettings())
    # the spectrum of a 0.1 Hz fundamental, 5 harmonics: 99 % of velocity energy by 0.5 Hz
    assert 0.1 * 10 <= r2.cutoff_hz <= 0.55 * 10
    assert preprocess(s2).info["cutoff_source"].startswith("10 x frequency holding 99%")


def test_cutoff_capped_below_nyquist(tmp_path: Path, sim, robot) -> None:
    s, _ = _session(tmp_path, sim, robot)
    r = resolve_settings(s, PreprocessSettings(bandwidth_factor=1000.0, decimate=2))
    assert r.cutoff_hz == pytest.approx(0.8 * 200 / 2 / 2)
    capped = preprocess(s, PreprocessSettings(bandwidth_factor=1000.0, decimate=2))
    assert capped.info["cutoff_source"].startswith("capped at 80%")
    with pytest.raises(ConfigError, match="Nyquist"):
        preprocess(s, PreprocessSettings(cutoff_hz=60.0, decimate=2))


def test_states_and_torque_match_the_truth(tmp_path: Path, sim, robot) -> None:
    s, traj = _session(tmp_path, sim, robot)
    p = preprocess(s)
    q, dq, ddq = traj.sample(p.t)
    assert np.all(_rel(p.q, q) < 1e-5)
    assert np.all(_rel(p.dq, dq) < 1e-4)
    assert np.all(_rel(p.ddq, ddq) < 2e-3)
    assert p.info["resample"].startswith("none") and p.info["segments"] == 1
    trim = p.settings.trim_s
    assert p.t[0] >= trim - 1e-9 and p.t[-1] <= s.t[-1] - trim + 1e-9
    # the filtered torque equals the model with the filtered Coulomb column
    tau = simdata.torque(sim, q, dq, ddq) - sim.fc * np.sign(dq) + sim.fc * p.coulomb
    assert np.all(_rel(p.tau, tau) < 0.01)


def test_jittered_samples_are_resampled_onto_a_uniform_grid(tmp_path: Path, sim, robot) -> None:
    s, traj = _session(tmp_path, sim, robot, jitter=0.2, drop=0.01)
    p = preprocess(s)
    assert p.info["resample"].startswith("cubic")
    np.testing.assert_allclose(np.diff(p.t), 1 / 200.0, rtol=1e-9)
    q, dq, ddq = traj.sample(p.t)
    assert np.all(_rel(p.q, q) < 1e-5)
    assert np.all(_rel(p.dq, dq) < 2e-4)
    assert np.all(_rel(p.ddq, ddq) < 5e-3)


def test_gap_splits_segments_and_invalid_rows_are_excluded(tmp_path: Path, sim, robot) -> None:
    def cut(frame: pd.DataFrame) -> pd.DataFrame:
        f = frame[(frame.t < 8.0) | (frame.t > 9.0)].reset_index(drop=True)
        f.loc[(f.t > 14.0) & (f.t < 14.5), "valid"] = False
        f.loc[(f.t > 14.0) & (f.t < 14.5), "tau3"] = np.nan
        return f

    s, traj = _session(tmp_path, sim, robot, frame_fn=cut)
    p = preprocess(s)
    assert p.info["segments"] == 3
    trim = p.settings.trim_s
    assert not np.any((p.t > 8.0 - trim + 1e-9) & (p.t < 9.0 + trim - 1e-9))
    assert not np.any((p.t > 14.0 - trim + 1e-9) & (p.t < 14.5 + trim - 1e-9))
    assert np.all(np.isfinite(p.tau))
    q, _, _ = traj.sample(p.t)
    assert np.all(_rel(p.q, q) < 1e-5)


def test_decimation_and_given_settings_are_recorded(tmp_path: Path, sim, robot) -> None:
    s, _ = _session(tmp_path, sim, robot)
    full = preprocess(s, PreprocessSettings(cutoff_hz=4.0, trim_s=0.5))
    half = preprocess(s, PreprocessSettings(cutoff_hz=4.0, trim_s=0.5, decimate=2))
    assert half.samples == pytest.approx(full.samples / 2, abs=1)
    np.testing.assert_allclose(np.diff(half.t), 2 / 200.0, rtol=1e-9)
    assert half.info["decimate"] == 2 and half.info["cutoff_hz"] == 4.0
    assert half.info["trim_s"] == 0.5 and half.info["cutoff_source"] == "given"
    np.testing.assert_allclose(half.q, full.q[::2][: half.samples])


def test_drive_velocity_option(tmp_path: Path, sim, robot) -> None:
    s, traj = _session(tmp_path, sim, robot, with_dq=True)
    p = preprocess(s, PreprocessSettings(use_drive_velocity=True))
    assert p.info["derivative"].startswith("drive dq")
    _, dq, ddq = traj.sample(p.t)
    assert np.all(_rel(p.dq, dq) < 1e-4) and np.all(_rel(p.ddq, ddq) < 2e-3)
    s2, _ = _session(tmp_path, sim, robot)
    with pytest.raises(ConfigError, match="no dq columns"):
        preprocess(s2, PreprocessSettings(use_drive_velocity=True))


def test_bad_settings_are_config_errors() -> None:
    for kw in ({"filter_order": 0}, {"cutoff_hz": -1.0}, {"decimate": 0}, {"trim_s": -0.1}):
        with pytest.raises(ConfigError):
            PreprocessSettings(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_blocks_equal_the_whole_segment_result(tmp_path: Path, sim, robot, jitter) -> None:
    def cut(frame: pd.DataFrame) -> pd.DataFrame:  # a gap: two segments
        return frame[(frame.t < 9.0) | (frame.t > 9.5)].reset_index(drop=True)

    s, _ = _session(tmp_path, sim, robot, jitter=jitter, drop=0.01 if jitter else 0.0,
                    frame_fn=cut, with_dq=True)
    for settings in (PreprocessSettings(), PreprocessSettings(decimate=3, cutoff_hz=4.0),
                     PreprocessSettings(use_drive_velocity=True)):
        whole = preprocess(s, settings, chunk=10**9)
        blocks = preprocess(s, settings, chunk=377)
        assert blocks.samples == whole.samples and whole.info["segments"] == 2
        np.testing.assert_array_equal(blocks.t, whole.t)
        np.testing.assert_array_equal(blocks.segment, whole.segment)
        for key in ("q", "dq", "ddq", "tau", "coulomb"):
            a, b = getattr(blocks, key), getattr(whole, key)
            scale = np.abs(b).max(axis=0) + 1e-12
            assert np.max(np.abs(a - b) / scale) < 1e-9, key


def test_streamed_median_is_numpys_median() -> None:
    from ident.session.stats import median as _median

    rng = np.random.default_rng(3)
    cases = [rng.uniform(0.8e-3, 1.2e-3, 200_001),  # jitter: every interval distinct
             np.repeat([0.002, 0.002 + 1e-18, 0.0021], [70_000, 70_001, 3]),  # near-uniform
             np.r_[np.full(5, 1e-3), 50.0], np.array([2e-3]),
             rng.permutation(np.arange(1, 11) * 1e-3)]  # even: the two middle ones differ
    for x in cases:
        def blocks(x: np.ndarray = x):
            return iter(np.array_split(x, 7))
        assert _median(blocks, x.size) == float(np.median(x))


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_file_streamed_plan_equals_the_in_memory_one(tmp_path: Path, sim, robot, monkeypatch,
                                                     jitter) -> None:
    import ident.session.files
    import ident.session.rules
    from ident.session.stream import open_session

    def cut(frame: pd.DataFrame) -> pd.DataFrame:  # a gap and invalid rows
        f = frame[(frame.t < 9.0) | (frame.t > 9.5)].reset_index(drop=True)
        f.loc[(f.t > 14.0) & (f.t < 14.3), "valid"] = False
        return f

    monkeypatch.setattr(ident.session.files, "ROW_GROUP_ROWS", 700)  # many row groups
    monkeypatch.setattr(ident.session.rules, "BATCH_ROWS", 300)
    s, _ = _session(tmp_path, sim, robot, jitter=jitter, drop=0.01 if jitter else 0.0,
                    frame_fn=cut, with_dq=True, meta_traj=False)
    src = open_session(s.path, robot)
    for settings in (PreprocessSettings(), PreprocessSettings(use_drive_velocity=True,
                                                              decimate=2)):
        mem = preprocess(s, settings, chunk=500)
        streamed = preprocess(src, settings, chunk=500)
        assert mem.info == streamed.info and mem.info["segments"] == 3
        for key in ("t", "q", "dq", "ddq", "tau", "coulomb", "segment"):
            np.testing.assert_array_equal(getattr(streamed, key), getattr(mem, key))
