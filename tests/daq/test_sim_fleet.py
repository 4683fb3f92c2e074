"""``daq sim fleet``: offline sessions from the simulator's truth, robots and events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.cli import main as daq_main
from daq.config import load_config
from daq.sim_fleet import FleetSpec, FrictionDrift, Payload, truth_on_day, write_fleet


@pytest.fixture(scope="module")
def small_fleet(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("simfleet")
    spec = FleetSpec(robots=2, days=3, rate_hz=25.0,
                     events=(FrictionDrift(2, "joint3", 1, 0.1), Payload(1, 2, 3.0)))
    return out, write_fleet(spec, load_config(), out)


def test_sessions_are_contract_valid_and_name_their_robot(small_fleet) -> None:
    from ident.model.robot import load_robot
    from ident.session.files import read_session

    out, paths = small_fleet
    assert len(paths) == 6 and all(p.parent.parent == out for p in paths)
    robot = load_robot()
    serials = set()
    for p in paths:
        s = read_session(p, robot)
        assert s.valid.all() and s.t[0] == 0.0 and np.allclose(np.diff(s.t), 1 / 25.0)
        serials.add(s.meta["robot"]["serial"])
        assert s.meta["robot"]["cell"].startswith("cell-") and s.meta["created"].endswith("Z")
    assert serials == {"RH06-0001", "RH06-0002"}


def test_torque_is_the_simulators_physics(small_fleet) -> None:
    """The offline torque (less its noise) is what drivers.sim.physics computes for the
    same truth and state: robot 2 on day 2, joint 3's friction drift (+10 %/day from
    day 1) applied; and the drift is really in the data."""
    import pandas as pd

    from drivers.sim.physics import RobotPhysics
    from drivers.sim.truth import PIN_NAMES, TrueParameters

    out, _ = small_fleet
    doc = json.loads((out / "fleet_truth.json").read_text())
    truth = doc["robots"][1]["truth"]
    cfg = load_config()
    names = tuple(cfg.joint_names)
    frame = pd.read_parquet(out / "RH06-0002" / "RH06-0002_d002_0.parquet")
    q, dq, tau = (frame[[f"{c}{i}" for i in range(1, 7)]].to_numpy() for c in ("q", "dq", "tau"))
    ddq = np.gradient(dq, 1 / 25.0, axis=0)
    day0 = TrueParameters(names, np.array([[truth[j][nm] for nm in PIN_NAMES] for j in names]),
                          *(np.array([truth[j][t] for j in names]) for t in ("Im", "fc", "fv")))
    day2 = truth_on_day(day0, [FrictionDrift(2, "joint3", 1, 0.1)], 2)
    assert day2.fc[2] == pytest.approx(day0.fc[2] * 1.2)
    k = np.arange(50, 450, 40)
    expect = np.array([RobotPhysics(cfg.robot_urdf, names, day2).torque(q[i], dq[i], ddq[i])
                       for i in k])
    noise = np.array(doc["noise_nm"])
    assert np.all(np.abs(tau[k] - expect) < 6 * noise + 0.05 * np.abs(expect) + 0.5)
    before = np.array([RobotPhysics(cfg.robot_urdf, names, day0).torque(q[i], dq[i], ddq[i])
                       for i in k])
    assert np.max(np.abs(before[:, 2] - expect[:, 2])) > 0.5


def test_payload_adds_mass_to_the_last_body() -> None:
    from drivers.sim.truth import TrueParameters

    n = 6
    dyn = np.zeros((n, 10))
    dyn[:, 0] = 1.0
    t = TrueParameters(tuple(f"joint{i}" for i in range(1, 7)), dyn, np.zeros(n), np.ones(n),
                       np.ones(n))
    ev = Payload(1, 3, 2.0, (0.1, 0.0, 0.2))
    assert np.array_equal(truth_on_day(t, [ev], 2).dynamic, dyn)
    after = truth_on_day(t, [ev], 3).dynamic
    assert after[-1, 0] == pytest.approx(3.0) and after[-1, 1] == pytest.approx(0.2)
    assert after[-1, 3] == pytest.approx(0.4) and after[-1, 9] == pytest.approx(2.0 * 0.01)
    assert np.array_equal(after[:-1], dyn[:-1])


@pytest.mark.parametrize("flags", [
    ["--drift", "2:joint2:x:0.1"], ["--drift", "1:joint2:5:0.1"], ["--payload", "1:0"],
    ["--robots", "0"],
])
def test_bad_flags_are_one_sentence_and_exit_2(tmp_path: Path, flags, capsys) -> None:
    args = ["sim", "fleet", "--robots", "1", "--days", "2", "--out", str(tmp_path / "f"),
            *flags]
    assert daq_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("daq: ")
    assert not (tmp_path / "f").exists() or not any((tmp_path / "f").rglob("*.parquet"))
