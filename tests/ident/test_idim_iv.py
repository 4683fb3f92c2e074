"""IDIM-IV removes the bias least squares has on closed-loop data whose noise is fed back.

The data come from this file's own closed loop (pinocchio forward dynamics of the
simulator's robot, a PD position loop on a Fourier reference, a coloured torque
disturbance entering the plant and not the measurement): the disturbance moves the
positions the regressor is built from, so it correlates with the regressor.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import ident
from ident.estimators.idim_iv import PDController, Reference
from ident.model.friction import FrictionModel
from tests.ident import simdata

RATE = 200.0
SUB = 5  # integration steps per sample
#: The loop's Coulomb friction is fc·tanh(dq/V0): a hard sign chatters through the stick
#: phases of a 1 ms Euler loop, which no sign model of the sampled velocity describes.
V0 = 0.01
FRICTION = FrictionModel(sign="tanh", v0=V0)


def closed_loop(sim: simdata.SimRobot, traj: simdata.Fourier, duration: float,
                kp: np.ndarray, kd: np.ndarray, level: float, seed: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, q, tau_cmd)``: sampled positions and the drive's torque command."""
    model = sim.model.copy()
    model.armature = sim.im.copy()
    data = model.createData()
    n_s = round(duration * RATE)
    h = 1.0 / (RATE * SUB)
    tf = np.arange(n_s * SUB) * h
    qr, dqr, ddqr = traj.sample(tf)
    scale = np.std(simdata.torque(sim, qr[::SUB], dqr[::SUB], ddqr[::SUB]), axis=0)
    rng = np.random.default_rng(seed)
    # coloured disturbance: white noise through a first-order low-pass of 2 Hz
    alpha = np.exp(-2 * np.pi * 2.0 * h)
    white = rng.normal(size=(*tf.shape, sim.n))
    d = np.empty_like(white)
    acc = np.zeros(sim.n)
    for k in range(tf.size):
        acc = alpha * acc + (1 - alpha) * white[k]
        d[k] = acc
    d *= level * scale / np.std(d, axis=0)
    q, dq = qr[0].copy(), dqr[0].copy()
    t_out, q_out, tau_out = np.empty(n_s), np.empty((n_s, sim.n)), np.empty((n_s, sim.n))
    for k in range(tf.size):
        tau = kp * (qr[k] - q) + kd * (dqr[k] - dq)
        if k % SUB == 0:
            i = k // SUB
            t_out[i], q_out[i], tau_out[i] = tf[k], q, tau
        fr = sim.fc * np.tanh(dq / V0) + sim.fv * dq
        ddq = pin.aba(model, data, q, dq, tau + d[k] - fr)
        dq = dq + h * ddq
        q = q + h * dq
    return t_out, q_out, tau_out


def _identify(rounding: float = 0.0) -> dict:
    """The closed-loop session identified by OLS, WLS and IDIM-IV; ``rounding``: a relative
    change of that size (seeded) of every torque sample."""
    sim = simdata.sim_robot()
    traj = simdata.fourier(sim, 7)
    m = np.diag(pin.crba(sim.model, sim.model.createData(), traj.q0)) + sim.im
    kp = 400.0 * m  # ~20 rad/s position loop
    kd = 2 * 0.7 * np.sqrt(kp * m)
    t, q, tau = closed_loop(sim, traj, 120.0, kp, kd, level=0.3, seed=1)
    _, dq_r, _ = traj.sample(t)
    q_r = traj.sample(t)[0]
    if rounding:
        tau = tau * (1 + rounding * np.random.default_rng(1).normal(size=tau.shape))
    robot = ident.load_robot()
    # the drive model integrates once per sample (the loop above: SUB times)
    ref = Reference(t=t, q=q_r, dq=dq_r, controller=PDController(tuple(kp), tuple(kd), 1))
    res = ident.identify(robot, t, q, tau, rate_hz=RATE, friction=FRICTION,
                         methods=("ols", "wls", "idim-iv"), reference=ref)
    # the model error at the true states of another trajectory
    tv = np.arange(0, 10, 1 / RATE)
    qv, dqv, ddqv = simdata.fourier(sim, 11).sample(tv)
    true = simdata.torque(sim, qv, dqv, ddqv) + sim.fc * (np.tanh(dqv / V0) - np.sign(dqv))
    err = {mm: np.sqrt(np.mean((res.model(mm).tau(qv, dqv, ddqv) - true) ** 2)) /
           np.sqrt(np.mean(true**2)) for mm in ("ols", "wls", "idim-iv")}
    return {"res": res, "err": err}


@pytest.fixture(scope="module")
def runs() -> dict:
    return _identify()


def test_idim_iv_removes_the_least_squares_bias_on_closed_loop_data(runs) -> None:
    err = runs["err"]
    assert err["wls"] > 0.02, err  # the bias is there (noise-free, WLS is exact to 0.3 %)
    assert err["idim-iv"] < 0.6 * min(err["ols"], err["wls"]), err


def test_idim_iv_has_the_result_fields_of_the_others(runs) -> None:
    rec = runs["res"].methods["idim-iv"]
    assert set(runs["res"].methods["wls"]) - {"extra"} <= set(rec)
    assert rec["extra"]["iterations"] >= 2
    assert len(rec["base_std"]) == len(rec["base"])


def test_idim_iv_on_a_session_file_says_what_it_needs(tmp_path, capsys) -> None:
    from ident.cli import main

    sim = simdata.sim_robot()
    path, _ = simdata.write(tmp_path / "s.parquet", sim, 1, duration=20.0)
    code = main(["run", str(path), "--out", str(tmp_path / "o"), "--methods", "idim-iv",
                 "--friction", "sign", "--no-plots", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "reference" in err and "Traceback" not in err


def test_idim_iv_does_not_hang_on_the_rounding_of_the_data(runs) -> None:
    """The iteration does not settle on this loop; its last iterate once moved from 1.0 %
    to 3.2 % model error with a 1e-12 change of the torque. The iterate the data
    contradict least is the estimate: the same to a few percent either way."""
    other = _identify(rounding=1e-12)["err"]
    err = runs["err"]
    assert other["idim-iv"] < 0.6 * min(other["ols"], other["wls"]), other
    assert abs(other["idim-iv"] - err["idim-iv"]) < 0.1 * err["idim-iv"], (err, other)
