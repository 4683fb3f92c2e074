"""Physics: exact servo steps, torque = rnea + Im ddq + fc sign + fv dq, current on the bus."""

from __future__ import annotations

import struct
import tomllib

import numpy as np
import pinocchio as pin
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.errors import TrueParametersError
from drivers.sim.physics import RobotPhysics
from drivers.sim.servo import ServoFilter
from drivers.sim.truth import CONTRACT_NAMES, TrueParameters, build_model
from drivers.spec import JointSpec
from tests.sim.helpers import EDS, TRUE_PARAMS, URDF, enable

NAMES = [f"joint{i}" for i in range(1, 7)]


def _expected_inertias() -> list[pin.Inertia]:
    """The true link inertials recomputed here from the URDF and the TOML, by hand."""
    full = pin.buildModelFromUrdf(str(URDF))
    doc = tomllib.loads(TRUE_PARAMS.read_text())["joints"]
    out = []
    for name in NAMES:
        base = full.inertias[full.getJointId(name)]
        t = doc.get(name, {})
        s = t.get("mass_scale", 1.0)
        com = np.array(base.lever) + np.array(t.get("com_shift", [0.0, 0.0, 0.0]))
        out.append(pin.Inertia(base.mass * s, com, np.array(base.inertia) * s))
    return out


def test_servo_filter_is_exact_whatever_the_step_cut() -> None:
    rng = np.random.default_rng(1)
    a, b = ServoFilter(3, [20.0, 40.0, 80.0]), ServoFilter(3, [20.0, 40.0, 80.0])
    q0 = rng.normal(size=3)
    a.reset(q0)
    b.reset(q0)
    r_prev = q0.copy()
    for _ in range(50):
        r = r_prev + rng.normal(scale=0.01, size=3)
        qa = a.step(r, 0.004)
        b.step(0.5 * (r_prev + r), 0.002)
        qb = b.step(r, 0.002)
        r_prev = r
        for x, y in zip(qa, qb, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-12)


def test_servo_filter_settles_on_a_constant_setpoint_without_overshoot() -> None:
    f = ServoFilter(1, 30.0)
    f.reset(np.zeros(1))
    q = [f.step(np.ones(1), 0.001)[0][0] for _ in range(300)]
    assert max(q) <= 1.0 + 1e-12 and abs(q[-1] - 1.0) < 1e-6


def test_true_parameters_are_in_contract_order_about_the_joint_origin() -> None:
    model, _ = build_model(URDF, NAMES)
    true = TrueParameters.from_toml(TRUE_PARAMS, model, NAMES)
    d = true.as_dict()
    assert list(d) == NAMES
    for name, inertia in zip(NAMES, _expected_inertias(), strict=True):
        row = d[name]
        assert tuple(row) == CONTRACT_NAMES
        m, c, ic = inertia.mass, np.array(inertia.lever), np.array(inertia.inertia)
        io = ic + m * (c @ c * np.eye(3) - np.outer(c, c))  # parallel axis, by hand
        assert row["m"] == pytest.approx(m)
        np.testing.assert_allclose([row["mx"], row["my"], row["mz"]], m * c, atol=1e-12)
        got = [row[k] for k in ("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")]
        want = [io[0, 0], io[1, 1], io[2, 2], io[0, 1], io[0, 2], io[1, 2]]
        np.testing.assert_allclose(got, want, atol=1e-12)
    assert d["joint1"]["Im"] == 0.30 and d["joint6"]["fv"] == 0.2
    assert true.vector().shape == (78,)
    assert true.vector()[13 + 10] == d["joint2"]["Im"]
    assert d["joint2"]["m"] != pytest.approx(16.0)  # differs from the URDF


def test_torque_is_rnea_with_true_inertials_plus_rotor_and_friction() -> None:
    model, _ = build_model(URDF, NAMES)
    true = TrueParameters.from_toml(TRUE_PARAMS, model, NAMES)
    physics = RobotPhysics(URDF, NAMES, true)
    check = pin.buildModelFromUrdf(str(URDF))
    for name, inertia in zip(NAMES, _expected_inertias(), strict=True):
        check.inertias[check.getJointId(name)] = inertia
    data = check.createData()
    doc = tomllib.loads(TRUE_PARAMS.read_text())["joints"]
    im, fc, fv = (np.array([doc[n][k] for n in NAMES]) for k in ("Im", "fc", "fv"))
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, dq, ddq = rng.uniform(-1, 1, 6), rng.uniform(-2, 2, 6), rng.uniform(-5, 5, 6)
        want = pin.rnea(check, data, q, dq, ddq) + im * ddq + fc * np.sign(dq) + fv * dq
        np.testing.assert_allclose(physics.torque(q, dq, ddq), want, rtol=1e-10, atol=1e-9)
    # and along the simulated motion: the state's torque is that of its own q, dq, ddq
    physics.reset(np.zeros(6))
    for k in range(1, 50):
        st = physics.step(0.3 * np.sin(0.05 * k) * np.ones(6), 0.004)
        want = pin.rnea(check, data, st.q, st.dq, st.ddq) + im * st.ddq + fc * np.sign(st.dq)
        np.testing.assert_allclose(st.tau, want + fv * st.dq, rtol=1e-10, atol=1e-9)
        np.testing.assert_array_equal(st.tau, st.tau_measured)  # no noise asked for


def test_torque_noise_is_seeded_and_has_the_asked_spread() -> None:
    a = RobotPhysics(URDF, NAMES, torque_noise_nm=0.5, seed=3)
    b = RobotPhysics(URDF, NAMES, torque_noise_nm=0.5, seed=3)
    da = [a.step(np.zeros(6), 0.002) for _ in range(400)]
    db = [b.step(np.zeros(6), 0.002) for _ in range(400)]
    noise = np.array([s.tau_measured - s.tau for s in da])
    np.testing.assert_array_equal(noise, [s.tau_measured - s.tau for s in db])
    assert 0.45 < noise.std() < 0.55


def test_bad_true_parameter_files_name_the_file(tmp_path) -> None:
    model, _ = build_model(URDF, NAMES)
    cases = {
        "x.toml": "[joints.joint9]\nIm = 1.0\n",
        "y.toml": "[joints.joint1]\nIm = 'a lot'\n",
        "z.toml": "[joints.joint1]\ncom_shift = [0.0]\n",
        "w.toml": "[joints.joint1]\nspring = 1.0\n",
        "v.toml": "not toml [",
    }
    for fname, text in cases.items():
        p = tmp_path / fname
        p.write_text(text)
        with pytest.raises(TrueParametersError, match=fname.replace(".", r"\.")):
            TrueParameters.from_toml(p, model, NAMES)


def _rh06_joints() -> list[JointSpec]:
    cell = tomllib.loads((URDF.parent / "cell.toml").read_text())
    keys = ("name", "node_id", "gear_ratio", "kt_nm_per_a", "counts_per_rev", "efficiency",
            "direction", "offset_counts", "rated_torque_nm", "rated_current_a")  # fmt: skip
    return [JointSpec(**{k: j[k] for k in keys}) for j in cell["joints"]]


def test_current_on_the_bus_is_tau_over_dir_n_eta_kt_within_quantisation(bus, master) -> None:
    specs = _rh06_joints()
    model, _ = build_model(URDF, NAMES)
    physics = RobotPhysics(URDF, NAMES, TrueParameters.from_toml(TRUE_PARAMS, model, NAMES))
    q0 = np.array([0.0, -1.2, 0.3, 0.0, 0.4, 0.0])
    with SimCell(bus, specs, EDS, physics=physics, q0=q0) as cell:
        nodes = [master.node(s.node_id) for s in specs]
        for node in nodes:
            node.sdo[0x1006].raw = 4000
            node.sdo[0x6072].raw = 32767  # this fast motion is far beyond 0x6072's default
            enable(node)
            node.nmt.state = "OPERATIONAL"
        ids = tuple(0x180 + s.node_id for s in specs)
        for k in range(1, 61):
            for node, spec, q in zip(nodes, specs, q0, strict=True):
                d = cell.drive(spec.node_id)
                node.sdo[0x607A].raw = d.counts_from_q(q + 0.2 * np.sin(0.1 * k))
            master.sync(1, wait_ids=ids)
        tau = cell.truth[-1].tau_true
        assert np.any(np.abs(tau) > 5.0)
        for j, spec in enumerate(specs):
            pos, cur, _sw = struct.unpack("<ihH", master.log.of(ids[j])[-1][1])
            amps = tau[j] / (spec.direction * spec.gear_ratio * spec.efficiency * spec.kt_nm_per_a)
            assert abs(cur - 1000.0 * amps / spec.rated_current_a) <= 0.5 + 1e-9
            assert pos == cell.drive(spec.node_id).counts_from_q(cell.truth[-1].q[j])
        assert cell.true_parameters()["joint2"]["fc"] == 7.0


def test_without_power_the_brake_holds_and_current_reads_zero(bus, master) -> None:
    specs = _rh06_joints()[:2]
    physics = RobotPhysics(URDF, NAMES[:2])
    with SimCell(bus, specs, EDS, physics=physics, q0=np.array([0.0, -0.5])) as cell:
        node = master.node(2)
        node.nmt.state = "OPERATIONAL"
        master.sync(2, wait_ids=(0x182,))
        assert abs(cell.truth[-1].tau_true[1]) > 10.0  # gravity on joint 2...
        assert struct.unpack("<ihH", master.log.of(0x182)[-1][1])[1] == 0  # ...borne by the brake
        enable(node)
        master.sync(2, wait_ids=(0x182,))
        assert abs(struct.unpack("<ihH", master.log.of(0x182)[-1][1])[1]) > 10
