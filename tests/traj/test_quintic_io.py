"""Joint moves, holds, sequences, sampled splines and the file format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.errors import LimitViolation, TrajectoryError
from daq.limits import JointLimits, check_trajectory
from daq.traj.fourier import FourierTrajectory
from daq.traj.io import load_trajectory, save_trajectory
from daq.traj.quintic import concatenate, point_to_point, rest
from daq.traj.sampled import SampledTrajectory


def _limits() -> JointLimits:
    return JointLimits(
        ("a", "b", "c"),
        q_min=[-3.0, -3.0, -3.0],
        q_max=[3.0, 3.0, 3.0],
        dq_max=[2.0, 1.0, 3.0],
        ddq_max=[4.0, 2.0, 5.0],
    )


def test_point_to_point_stays_within_speed_fraction() -> None:
    lim = _limits()
    move = point_to_point([0.0, 0.0, 0.0], [1.5, -2.0, 0.1], lim, speed_fraction=0.1)
    np.testing.assert_allclose(move.start_pose, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(move.end_pose, [1.5, -2.0, 0.1])
    rep = check_trajectory(move, lim)
    assert np.all(rep.velocity_margin >= 0.9 - 1e-9)
    assert np.all(rep.acceleration_margin >= 0.9 - 1e-9)
    # and tight: one of them is (almost) at 90 % left
    assert min(rep.velocity_margin.min(), rep.acceleration_margin.min()) < 0.9 + 1e-3
    _, dq, ddq = move.sample(np.array([0.0, move.duration]))
    assert np.max(np.abs(dq)) < 1e-12 and np.max(np.abs(ddq)) < 1e-12


def test_point_to_point_refuses_a_target_outside_the_limits() -> None:
    with pytest.raises(LimitViolation, match="b target position"):
        point_to_point([0.0, 0.0, 0.0], [0.0, 3.5, 0.0], _limits())


def test_concatenate_and_continuity() -> None:
    lim = _limits()
    m1 = point_to_point([0.0, 0.0, 0.0], [1.0, 0.5, 0.0], lim, 0.5)
    hold = rest([1.0, 0.5, 0.0], 1.0)
    m2 = point_to_point([1.0, 0.5, 0.0], [0.0, 0.0, 0.0], lim, 0.5)
    seq = concatenate([m1, hold, m2])
    assert seq.duration == pytest.approx(m1.duration + 1.0 + m2.duration)
    q, dq, _ = seq.sample(np.array([m1.duration + 0.5, m1.duration + 1.0 + 0.5 * m2.duration]))
    np.testing.assert_allclose(q[0], [1.0, 0.5, 0.0])
    np.testing.assert_allclose(dq[0], 0.0)
    np.testing.assert_allclose(q[1], [0.5, 0.25, 0.0], atol=1e-12)
    with pytest.raises(TrajectoryError, match="starts"):
        concatenate([m1, m1])


def test_sampled_spline_is_smooth_and_interpolates() -> None:
    rate = 50.0
    t = np.arange(0, 101) / rate
    u = t / t[-1]
    s = u**3 * (10 - 15 * u + 6 * u**2)
    knots = np.c_[s, 2 * s]
    tr = SampledTrajectory(knots, rate)
    q, dq, ddq = tr.sample(t)
    np.testing.assert_allclose(q, knots, atol=1e-12)
    assert np.max(np.abs(dq[[0, -1]])) < 1e-9 and np.max(np.abs(ddq[[0, -1]])) < 1e-9
    dense = np.linspace(0, tr.duration, 1001)
    _, dq, ddq = tr.sample(dense)
    ds = 30 * (dense / 2) ** 2 * (1 - dense / 2) ** 2 / 2
    np.testing.assert_allclose(dq[:, 0], ds, atol=1e-4)


def test_round_trip_of_every_kind(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    lim = _limits()
    a, b = rng.normal(size=(3, 5)), rng.normal(size=(3, 5))
    four = FourierTrajectory(0.5, a, b, [0.1, 0.2, 0.3], 2)
    samp = SampledTrajectory(rng.normal(size=(20, 3)), 10.0, meta={"path": "line"})
    move = point_to_point(four.end_pose, [0.0, 0.0, 0.0], lim)
    seq = concatenate([four, move, rest([0.0, 0.0, 0.0], 0.5)])
    t = np.linspace(0, 30, 77)
    for traj in (four, samp, move, seq):
        path = tmp_path / f"{traj.kind}.traj.json"
        save_trajectory(traj, path, extra={"note": "x"})
        back = load_trajectory(path)
        assert type(back) is type(traj)
        for x, y in zip(traj.sample(t), back.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)
        assert json.loads(path.read_text())["note"] == "x"
    # by name in a search folder
    assert isinstance(load_trajectory("fourier", search_dir=tmp_path), FourierTrajectory)
    assert not list(tmp_path.glob(".*tmp"))


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("{not json", "not valid JSON"),
        ('{"kind": "spline"}', "unknown trajectory kind"),
        ('{"kind": "fourier", "wf": 1.0, "a": [[0]], "b": [[0]]}', "lacks the field 'q0'"),
        ('{"kind": "fourier", "wf": 1.0, "a": [[0]], "b": [[0, 1]], "q0": [0]}', "do not agree"),
        ('{"kind": "sampled", "rate_hz": 10, "knots": "abc"}', "malformed"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_bad_files_give_one_sentence(tmp_path: Path, content: str, fragment: str) -> None:
    path = tmp_path / "bad.traj.json"
    path.write_text(content)
    with pytest.raises(TrajectoryError) as info:
        load_trajectory(path)
    msg = str(info.value)
    assert fragment in msg and str(path) in msg and "\n" not in msg


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match=r"nope\.traj\.json: trajectory file not found"):
        load_trajectory("nope", search_dir=tmp_path)


def test_save_refuses_overriding_keys_and_keeps_old_file(tmp_path: Path) -> None:
    path = tmp_path / "x.traj.json"
    tr = rest([0.0], 1.0)
    save_trajectory(tr, path)
    before = path.read_text()
    with pytest.raises(TrajectoryError):
        save_trajectory(tr, path, extra={"kind": "other"})
    with pytest.raises(TrajectoryError):
        save_trajectory(tr, path, extra={"x": float("nan")})
    assert path.read_text() == before
