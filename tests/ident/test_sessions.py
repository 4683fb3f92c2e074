"""Several sessions at once: ``ident run a.parquet b.parquet`` stacks them, each with its own
preprocessing and per-joint weights, and validates across them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import ident
from ident.cli import main
from ident.model.friction import FrictionModel
from ident.pipeline import run
from tests.ident import simdata


def _model_error(result_path: Path, sim: simdata.SimRobot) -> float:
    """Mean over joints of the model's RMS error at the true states of another trajectory,
    relative to each joint's torque RMS."""
    tv = np.arange(0, 20, 1 / 200)
    q, dq, ddq = simdata.fourier(sim, 11).sample(tv)
    true = simdata.torque(sim, q, dq, ddq)
    pred = ident.load_model(result_path, "wls").tau(q, dq, ddq)
    return float(np.mean(np.sqrt(np.mean((pred - true) ** 2, axis=0))
                         / np.sqrt(np.mean(true**2, axis=0))))


@pytest.fixture(scope="module")
def stacked(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("sessions")
    sim = simdata.sim_robot()
    a, _ = simdata.write(d / "a.parquet", sim, 3, duration=30.0, noise=0.03)
    # another day, another trajectory, a noisier logger, another rate
    b, _ = simdata.write(d / "b.parquet", sim, 8, duration=30.0, noise=0.08, rate_hz=250.0)
    out = {}
    for name, paths in (("a", a), ("b", b), ("ab", [a, b])):
        out[name] = run(paths, out_dir=d / name, methods=("wls",), progress=False,
                        plots=False, friction=FrictionModel())
        out[name + "_err"] = _model_error(d / name / "result.json", sim)
    out["dir"], out["a"], out["b"] = d, out["a"], out["b"]
    out["paths"] = (a, b)
    return out


def test_two_sessions_stacked_identify_at_least_as_well_as_the_better_alone(stacked) -> None:
    errs = (stacked["a_err"], stacked["b_err"], stacked["ab_err"])
    assert stacked["ab_err"] <= min(stacked["a_err"], stacked["b_err"]), errs


def test_stacked_result_records_every_session_and_validates_across_them(stacked) -> None:
    res = stacked["ab"]
    assert [Path(s["path"]).name for s in res["sessions"]] == ["a.parquet", "b.parquet"]
    w = np.array([s["weights"] for s in res["sessions"]])
    assert w.shape == (2, 6) and w[1].mean() < w[0].mean()  # the noisier session counts less
    assert res["sessions"][1]["preprocessing"]["rate_hz"] == pytest.approx(250.0)
    cv = res["session_cross_validation"]
    assert cv["split"] == "leave one session out" and len(cv["rms"]) == 2
    assert all(len(r) == 6 for r in cv["rms"])
    assert res["session"]["path"] == res["sessions"][0]["path"]
    ident.result.validate_result(res)


def test_cli_takes_several_sessions(stacked, tmp_path, capsys) -> None:
    a, b = stacked["paths"]
    out = tmp_path / "o"
    code = main(["run", str(a), str(b), "--out", str(out), "--methods", "ols,wls",
                 "--friction", "sign", "--no-plots", "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert len(json.loads((out / "result.json").read_text())["sessions"]) == 2
