"""ident export: identified inertials into the URDF, refused for inconsistent solutions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ident.cli import main
from ident.model.dynamic import load
from ident.model.friction import FrictionModel
from ident.pipeline import run
from tests.ident import simdata


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[str, Path]:
    sim = simdata.sim_robot()
    d = tmp_path_factory.mktemp("export")
    good, _ = simdata.write(d / "good.parquet", sim, 2, duration=30.0, noise=0.02)
    short = simdata.fourier(sim, 1, fill=0.08)
    bad, _ = simdata.write(d / "bad.parquet", sim, 1, duration=10.0, noise=0.05, traj=short)
    run(good, out_dir=d / "good", methods=("wls", "pc-wls"), progress=False, plots=False,
        friction=FrictionModel(sign="threshold", v0=0.001, offset=True))
    run(bad, out_dir=d / "bad", methods=("wls", "pc-wls"), progress=False, plots=False)
    return {"dir": d, "good": d / "good" / "result.json", "bad": d / "bad" / "result.json"}


def test_exported_urdf_reproduces_the_identified_model(results, tmp_path, capsys) -> None:
    out = tmp_path / "identified.urdf"
    assert main(["export", str(results["good"]), "--urdf", str(out)]) == 0
    model = load(results["good"])  # pc-wls
    pm = pin.buildModelFromUrdf(str(out))
    data = pm.createData()
    rng = np.random.default_rng(9)
    from ident.model.base import random_states

    q, dq, ddq = random_states(model.robot, rng, 100)
    p = model.parameters[: 13 * 6].reshape(6, 13)
    fo = model.parameters[13 * 6:].reshape(6, -1)[:, 0]
    s = model.friction.coulomb_sign(dq)
    rnea = np.array([pin.rnea(pm, data, q[i], dq[i], ddq[i]) for i in range(q.shape[0])])
    tau = rnea + p[:, 10] * ddq + p[:, 11] * s + p[:, 12] * dq + fo
    np.testing.assert_allclose(tau, model.tau(q, dq, ddq), rtol=0, atol=1e-9)
    # the friction levels are written on the joints too
    text = out.read_text()
    assert f'friction="{float(p[0, 11])!r}"' in text


def test_export_of_an_inconsistent_solution_is_refused(results, tmp_path, capsys) -> None:
    out = tmp_path / "x.urdf"
    assert main(["export", str(results["bad"]), "--urdf", str(out), "--method", "wls"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not physically consistent" in err[0] and "refused" in err[0]
    assert not out.exists()
    assert main(["export", str(results["bad"]), "--urdf", str(out)]) == 0  # pc-wls is fine
    pin.buildModelFromUrdf(str(out))


def test_export_never_overwrites_its_inputs(results, capsys) -> None:
    src = results["good"]
    before = src.read_bytes()
    assert main(["export", str(src), "--urdf", str(src)]) == 2
    assert src.read_bytes() == before


def test_export_with_a_locked_joint_moves_its_link_into_the_identified_one(tmp_path) -> None:
    """The gripper is locked (merged into link6 by pinocchio): its own inertial goes, the
    identified link6 holds both, and the reduced exported model is the identified one."""
    urdf = simdata.with_gripper(tmp_path)
    joints = [f"joint{i}" for i in range(1, 7)]
    sim = simdata.sim_robot(urdf, joints)
    path, _ = simdata.write(tmp_path / "g.parquet", sim, 3, duration=30.0, noise=0.01)
    run(path, robot_urdf=urdf, out_dir=tmp_path / "o", methods=("pc-wls",), progress=False,
        plots=False, locked={"gripper": 0.0})  # explicit: the session has no gripper
    out = tmp_path / "g_identified.urdf"
    assert main(["export", str(tmp_path / "o" / "result.json"), "--urdf", str(out)]) == 0
    import xml.etree.ElementTree as ET

    links = {lk.get("name"): lk for lk in ET.parse(out).getroot().findall("link")}
    assert links["gripper_link"].find("inertial") is None
    assert links["link6"].find("inertial") is not None
    full = pin.buildModelFromUrdf(str(out))
    reduced = pin.buildReducedModel(full, [full.getJointId("gripper")], pin.neutral(full))
    model = load(tmp_path / "o" / "result.json")
    from ident.model.base import random_states

    q, dq, ddq = random_states(model.robot, np.random.default_rng(2), 50)
    data = reduced.createData()
    rnea = np.array([pin.rnea(reduced, data, q[i], dq[i], ddq[i]) for i in range(50)])
    p = model.parameters[: 13 * 6].reshape(6, 13)
    tau = rnea + p[:, 10] * ddq + p[:, 11] * np.sign(dq) + p[:, 12] * dq
    np.testing.assert_allclose(tau, model.tau(q, dq, ddq), rtol=0, atol=1e-9)
