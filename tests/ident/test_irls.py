"""Robust IRLS: saturated and outlying torque samples move WLS, much less IRLS."""

from __future__ import annotations

import numpy as np

import ident
from ident.model.friction import FrictionModel
from tests.ident import simdata


def test_irls_resists_saturation_and_outliers_that_move_wls() -> None:
    sim = simdata.sim_robot()
    traj = simdata.fourier(sim, 5)
    rate = 200.0
    t = np.arange(0, 40.0, 1 / rate)
    q, dq, ddq = traj.sample(t)
    true = simdata.torque(sim, q, dq, ddq)
    rng = np.random.default_rng(3)
    meas = true + 0.01 * rng.normal(size=true.shape) * np.std(true, axis=0)
    # joint 2's drive saturates at 90 % of its peak torque; gross errors on 1 % of samples
    lim = 0.9 * np.abs(true[:, 1]).max()
    meas[:, 1] = np.clip(meas[:, 1], -lim, lim)
    bad = rng.random(t.size) < 0.01
    meas[bad] += rng.normal(size=(int(bad.sum()), sim.n)) * 3.0 * np.std(true, axis=0)
    robot = ident.load_robot()
    res = ident.identify(robot, t, q, meas, rate_hz=rate, methods=("wls", "irls"),
                         friction=FrictionModel())
    err = {}
    for m in ("wls", "irls"):
        model = res.model(m)
        err[m] = np.sqrt(np.mean((model.tau(q, dq, ddq) - true) ** 2, axis=0))
    rec = res.methods["irls"]
    assert rec["extra"]["weights"] == "huber" and len(rec["base_std"]) == len(rec["base"])
    assert set(rec) >= set(res.methods["wls"]) - {"extra"}
    # the model error against the noise-free truth, summed over joints
    assert np.all(err["irls"] < 0.7 * err["wls"]), err  # saturated joint 2: 0.57x
