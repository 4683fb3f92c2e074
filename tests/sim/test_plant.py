"""The plant: forward dynamics that conserve energy, CSP cascades that follow like a Kv
loop, torque offsets that accelerate by torque / inertia, and each realistic effect
changing the reported torque by its documented amount."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pinocchio as pin
import pytest

from drivers.sim.effects import EFFECT_NAMES, PRESETS, Effects, cad_truth
from drivers.sim.errors import SimError
from drivers.sim.plant import DriveInputs, Plant
from drivers.sim.truth import TrueParameters, build_model
from drivers.spec import ServoGains
from tests.sim.conftest import joint
from tests.sim.helpers import TRUE_PARAMS, URDF

NAMES = [f"joint{i}" for i in range(1, 7)]
DT = 0.002  # a 500 Hz SYNC period
#: loops so soft they do nothing within a test: the drive delivers its torque offset only
OPEN_LOOP = ServoGains(kp_per_s=1e-9, vel_bw_hz=1e-9, vel_ti_ms=1e9)


def _true(names: list[str], **over: object) -> TrueParameters:
    """The URDF's inertials of the (reduced) model with true_params.toml's Im, fc, fv."""
    doc = tomllib.loads(TRUE_PARAMS.read_text())["joints"]
    model, _ = build_model(URDF, names)
    t = TrueParameters.from_model(model, names, *([doc[n][k] for n in names]
                                                  for k in ("Im", "fc", "fv")))
    return dataclasses.replace(t, **over)  # type: ignore[arg-type]


def _plant(names: list[str], *, effects: Effects | None = None, true: TrueParameters | None = None,
           servo: ServoGains | None = None, **kw: object) -> Plant:
    joints = [joint(int(n[-1]), name=n, servo=servo or ServoGains()) for n in names]
    return Plant(URDF, joints, true if true is not None else _true(names), effects=effects,
                 **kw)  # type: ignore[arg-type]


def _energy(p: Plant) -> float:
    """Kinetic (rotor inertia included: pinocchio's armature is in crba) plus potential, J."""
    data = p.model.createData()
    m = pin.crba(p.model, data, p.q)
    m = np.triu(m) + np.triu(m, 1).T
    return float(0.5 * p.dq @ m @ p.dq + pin.computePotentialEnergy(p.model, data, p.q))


def test_a_free_swinging_joint_without_friction_conserves_energy_over_10_s() -> None:
    """Tolerance: 0.01 % of the swing's largest kinetic energy (Heun's method at 2 kHz:
    the error grows like h^2; it is ~1e-5 of the swing here)."""
    names = ["joint2", "joint3"]
    z = np.zeros(2)
    p = _plant(names, true=_true(names, fc=z, fv=z), brake=False)
    p.reset(np.array([-0.6, 0.4]))
    free = DriveInputs.idle(2, powered=False)
    e0 = _energy(p)
    energies, kinetic = [], []
    for _ in range(int(10.0 / DT)):
        p.step_driven(p.q, DT, free)
        energies.append(_energy(p))
        kinetic.append(energies[-1] - pin.computePotentialEnergy(p.model, p.model.createData(),
                                                                 p.q))
    swing = max(kinetic)
    assert swing > 5.0  # it really swung
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-4 * swing


def test_friction_takes_energy_out_of_the_swing() -> None:
    names = ["joint2"]
    p = _plant(names, brake=False)
    p.reset(np.array([-0.6]))
    e0 = _energy(p)
    for _ in range(int(3.0 / DT)):
        p.step_driven(p.q, DT, DriveInputs.idle(1, powered=False))
    assert _energy(p) < e0 - 1.0


@pytest.mark.parametrize("offset_nm", [24.0, -12.0])
def test_a_torque_offset_accelerates_by_torque_over_effective_inertia(offset_nm: float) -> None:
    names = ["joint1", "joint2"]
    z = np.zeros(2)
    p = _plant(names, true=_true(names, fc=z, fv=z), servo=OPEN_LOOP)
    q0 = np.array([0.2, -0.4])
    p.reset(q0)
    for _ in range(5):
        p.step(q0, DT)
    a_before = p.ddq[0]
    inputs = DriveInputs(np.zeros(2), np.array([offset_nm, 0.0]), np.ones(2, bool),
                         np.full(2, np.inf))
    for _ in range(3):  # the current loop (1 kHz) settles within a period
        p.step_driven(q0, DT, inputs)
    data = p.model.createData()
    m = pin.crba(p.model, data, p.q)
    m = np.triu(m) + np.triu(m, 1).T
    # joint 1 (vertical axis) with joint 2's coupling: the acceleration the offset causes
    # is M^-1 tau; for joint 1 alone that is tau / (M11 + Im) when joint 2 is held still
    want = np.linalg.solve(m, np.array([offset_nm, 0.0]))[0]
    assert p.ddq[0] - a_before == pytest.approx(want, rel=0.02)
    assert abs(want) > 0.5


def test_following_error_at_constant_speed_is_v_over_kv() -> None:
    """``q_cmd - q`` settles at ``v (1/Kp - h)`` (h: the plant's substep, the feedback's
    age), within 2 %, for three gains and two speeds; at rest it is below 1 count."""
    names = ["joint1"]
    for kp in (30.0, 50.0, 80.0):
        for v in (0.2, -0.8):
            p = _plant(names, servo=ServoGains(kp_per_s=kp, vel_bw_hz=max(40.0, kp * 0.8)))
            p.reset(np.zeros(1))
            for _ in range(200):
                p.step(np.zeros(1), DT)
            counts = p.cascade.k_tau * 0 + 12 * 131072 / (2 * math.pi)
            assert abs(p.q[0]) * counts[0] < 1.0
            for k in range(1, int(2.0 / DT)):
                p.step(np.array([v * k * DT]), DT)
            err = v * (int(2.0 / DT) - 1) * DT - p.q[0]
            h = 1.0 / p.rate_hz
            assert err == pytest.approx(v * (1.0 / kp - h), rel=0.02), (kp, v, err)


def test_a_joint_without_power_is_held_by_its_brake_and_reads_no_current() -> None:
    p = _plant(["joint2"])
    p.reset(np.array([-0.5]))
    st = p.step_driven(np.array([-0.5]), DT, DriveInputs.idle(1, powered=False))
    assert st.q[0] == -0.5 and st.dq[0] == 0.0 and st.tau[0] == 0.0 and st.tau_measured[0] == 0.0


def test_the_plant_refuses_a_rate_below_2_khz() -> None:
    with pytest.raises(SimError, match="2000 Hz"):
        _plant(["joint1"], rate_hz=1000.0)


# ---------------------------------------------------------------------- effects
def _cruise(effects: Effects, v: float, *, names: tuple[str, ...] = ("joint1",),
            q0: float = 0.0, seconds: float = 1.5, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    """Joint 1 (vertical axis: no gravity) at constant ``v``; (q, reported torque) of the
    last half second, noise-free unless the effect is noise."""
    p = _plant(list(names), effects=effects, **kw)
    p.reset(np.full(len(names), q0))
    n = int(seconds / DT)
    qs, taus = [], []
    for k in range(1, n + 1):
        st = p.step(np.full(len(names), q0 + v * k * DT), DT)
        if k > n // 2:
            qs.append(st.q[0])
            taus.append(st.tau_measured[0])
    return np.array(qs), np.array(taus)


IDEAL = PRESETS["ideal"]
FC1, FV1 = 8.0, 6.0  # joint 1 in true_params.toml
RATED1 = 10.0 * 12.0  # joint side rated torque of the conftest joint (10 N·m, 12:1)
K1 = 12.0 * 1.33  # N·m joint side per A


def test_stribeck_adds_its_hump_at_low_speed() -> None:
    e = IDEAL.with_switches(stribeck=True)
    v = 0.01
    _, on = _cruise(e, v, seconds=3.0)
    _, off = _cruise(IDEAL, v, seconds=3.0)
    want = (e.stribeck_ratio - 1.0) * FC1 * math.exp(-(v / e.stribeck_velocity) ** 2)
    assert on.mean() - off.mean() == pytest.approx(want, rel=0.05)


@pytest.mark.parametrize("v", [0.3, -0.3])
def test_direction_dependent_coulomb(v: float) -> None:
    e = IDEAL.with_switches(coulomb_asymmetry=True)
    _, on = _cruise(e, v)
    _, off = _cruise(IDEAL, v)
    assert on.mean() - off.mean() == pytest.approx(e.coulomb_asymmetry_frac * FC1, rel=0.03)


def test_load_dependent_friction_grows_with_the_transmitted_torque() -> None:
    e = IDEAL.with_switches(load_friction=True)
    v = 0.3
    _, on = _cruise(e, v)
    _, off = _cruise(IDEAL, v)
    mu = e.load_friction_frac
    # tau = fc + fv v + mu |tau|  ->  tau = (fc + fv v) / (1 - mu)
    assert on.mean() - off.mean() == pytest.approx(mu * off.mean() / (1 - mu), rel=0.03)


def test_viscous_drift_lowers_viscous_friction_with_time() -> None:
    e = dataclasses.replace(IDEAL.with_switches(viscous_drift=True), viscous_drift_tau_s=1.0)
    v, seconds = 0.5, 4.0
    _, on = _cruise(e, v, seconds=seconds)
    _, off = _cruise(IDEAL, v, seconds=seconds)
    t = np.arange(int(seconds / DT) // 2 + 1, int(seconds / DT) + 1) * DT
    want = -FV1 * v * e.viscous_drift_frac * (1 - np.exp(-t / 1.0))
    assert np.mean(on - off) == pytest.approx(want.mean(), rel=0.05)


def test_reducer_ripple_follows_the_output_position() -> None:
    e = IDEAL.with_switches(ripple=True)
    q, on = _cruise(e, 1.0, seconds=3.0)
    _, off = _cruise(IDEAL, 1.0, seconds=3.0)
    want = sum(a * RATED1 * np.sin(k * q + ph)
               for k, a, ph in zip(e.ripple_cycles, e.ripple_frac, e.ripple_phase, strict=True))
    diff = on - off
    assert np.ptp(want) > 1.0
    # the loop answers the ripple with a small lag: within 15 % of its range
    assert np.max(np.abs(diff - want)) < 0.15 * np.ptp(want)


def test_current_offset_shifts_the_reading_only() -> None:
    e = IDEAL.with_switches(current_offset=True)
    q_on, on = _cruise(e, 0.3)
    q_off, off = _cruise(IDEAL, 0.3)
    np.testing.assert_allclose(q_on, q_off, atol=1e-12)  # the motion is the same
    np.testing.assert_allclose(on - off, e.current_offset_frac * 7.5 * K1, rtol=1e-9)


def test_coloured_noise_keeps_its_spread_and_gains_memory() -> None:
    sigma = 0.05
    e = IDEAL.with_switches(coloured_noise=True)
    _, white = _cruise(IDEAL, 0.3, seconds=8.0, current_noise_a=sigma)
    _, col = _cruise(e, 0.3, seconds=8.0, current_noise_a=sigma)
    _, clean = _cruise(IDEAL, 0.3, seconds=8.0)
    nw, nc = (white - clean) / K1, (col - clean) / K1
    assert nw.std() == pytest.approx(sigma, rel=0.1) and nc.std() == pytest.approx(sigma, rel=0.25)
    phi = math.exp(-2 * math.pi * e.noise_corner_hz * DT)
    lag1 = np.corrcoef(nc[:-1], nc[1:])[0, 1]
    assert lag1 == pytest.approx(phi, abs=0.05)
    assert abs(np.corrcoef(nw[:-1], nw[1:])[0, 1]) < 0.1


def test_adc_quantises_the_current_reading() -> None:
    e = IDEAL.with_switches(adc=True)
    _, on = _cruise(e, 0.3, current_noise_a=0.05)
    lsb = 2 * e.adc_full_scale * 7.5 / 2**e.adc_bits
    steps = on / K1 / lsb
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_encoder_noise_and_quantisation_reach_the_loop_and_the_reading() -> None:
    e = IDEAL.with_switches(encoder=True)
    p = _plant(["joint1"], effects=e)
    p.reset(np.zeros(1))
    counts = 12 * 131072 / (2 * math.pi)
    reads, trues, taus = [], [], []
    for _ in range(1500):
        st = p.step(np.zeros(1), DT)
        assert st.q_measured is not None
        reads.append(st.q_measured[0])
        trues.append(st.q[0])
        taus.append(st.tau_measured[0])
    noise = (np.array(reads) - np.array(trues)) * counts
    assert noise.std() == pytest.approx(e.encoder_noise_counts, rel=0.1)
    # at rest the loop hunts around the quantised position (within a few counts) and
    # the quantised velocity feedback puts noise into the current
    assert 0.01 < np.std(np.array(trues) * counts) < 3.0
    assert np.std(taus) > 0.1


def test_cad_error_moves_every_body_10_to_30_percent_off_the_urdf() -> None:
    base = _true(NAMES)
    e = IDEAL.with_switches(cad_error=True)
    cad = cad_truth(base, e)
    ratio = cad.dynamic[:, 0] / base.dynamic[:, 0]
    assert np.all((np.abs(ratio - 1) >= 0.1 - 1e-12) & (np.abs(ratio - 1) <= 0.3 + 1e-12))
    for a, b in zip(cad.dynamic, base.dynamic, strict=True):
        shift = a[1:4] / a[0] - b[1:4] / b[0]
        assert np.linalg.norm(shift) == pytest.approx(e.cad_com_shift_m, rel=1e-9)
    np.testing.assert_array_equal(cad.fc, base.fc)
    assert cad_truth(base, IDEAL) is base
    # the plant runs on (and reports) that truth
    p = _plant(NAMES, effects=e, true=base)
    assert p.true_parameters()["joint2"]["m"] == pytest.approx(cad.as_dict()["joint2"]["m"])


def test_presets_ideal_has_no_effect_and_realistic_has_them_all() -> None:
    assert PRESETS["ideal"].on() == ()
    assert PRESETS["realistic"].on() == EFFECT_NAMES
    with pytest.raises(SimError, match="no simulated effect"):
        IDEAL.with_switches(backlash=True)
