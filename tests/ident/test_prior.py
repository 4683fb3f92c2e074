"""Priors: poorly excited inertial base parameters held at the URDF's values, and reported."""

from __future__ import annotations

import numpy as np

import ident
from ident.model.friction import FrictionModel
from tests.ident import simdata


def test_poorly_excited_parameters_are_held_at_the_urdf_and_the_model_carries_further() -> None:
    sim = simdata.sim_robot()
    rate = 200.0
    t = np.arange(0, 30.0, 1 / rate)
    weak = simdata.fourier(sim, 4, fill=0.06)  # a timid excitation: small moves
    q, dq, ddq = weak.sample(t)
    true = simdata.torque(sim, q, dq, ddq)
    rng = np.random.default_rng(2)
    meas = true + 0.03 * rng.normal(size=true.shape) * np.std(true, axis=0)
    robot = ident.load_robot()
    kw = dict(rate_hz=rate, methods=("wls",), friction=FrictionModel())
    free = ident.identify(robot, t, q, meas, **kw)
    held = ident.identify(robot, t, q, meas, prior_hold_pct=10.0, **kw)
    prior = held.base["prior"]
    assert prior["held"] and len(prior["values"]) == len(prior["held"])
    assert all(x > 10.0 for x in prior["rel_std_pct"])
    beta = np.asarray(held.methods["wls"]["base"])
    names = held.base["names"]
    for nm, v in zip(prior["held"], prior["values"], strict=True):
        assert beta[names.index(nm)] == v  # held exactly at the URDF's value
    assert all(nm + " (prior)" in held.methods["wls"]["held"] for nm in prior["held"])
    # larger moves than the excitation's: the held model carries there better
    tv = np.arange(0, 20.0, 1 / rate)
    qv, dqv, ddqv = simdata.fourier(sim, 9, fill=0.35).sample(tv)
    tv_true = simdata.torque(sim, qv, dqv, ddqv)
    err = {k: np.sqrt(np.mean((r.model("wls").tau(qv, dqv, ddqv) - tv_true) ** 2))
           for k, r in (("free", free), ("held", held))}
    assert err["held"] < 0.5 * err["free"], err
