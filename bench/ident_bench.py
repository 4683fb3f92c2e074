"""Speed figures of the identification numerics (printed, never asserted).

Run: ``.venv/bin/python bench/ident_bench.py [--samples 4000] [--repeat 3]``

* regressor build time per sample against a bare loop of
  ``pinocchio.computeJointTorqueRegressor`` on the same states (target ratio ≤ 1.5);
* WLS-GA with the paper's settings on the RH06 base, for two session lengths
  (target ≤ 0.2 s, and independent of the length: the GA works on ``JointLSQ``);
* pc-wls solve time on the RH06 (target < 5 s);
* ``ident.identify`` wall time against the bare estimator chain it wraps.

Engineer B's ``ident run`` timings live in ``bench/ident_run_bench.py``
(``bench_ident_run()``); :func:`main` calls it when that file exists.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
import pinocchio

from ident.estimators import GASettings, wls, wls_ga
from ident.estimators.lsq import LSQBuilder
from ident.model.base import compute_base, random_states
from ident.model.params import model_parameters
from ident.model.regressor import regressor, regressor_chunks
from ident.model.robot import RobotModel, load_robot


def _best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def bench_regressor(robot: RobotModel, n_samples: int, repeat: int) -> dict[str, float]:
    """Per-sample time of :func:`ident.model.regressor.regressor` vs the bare pinocchio loop."""
    rng = np.random.default_rng(0)
    q, dq, ddq = random_states(robot, rng, n_samples)
    model = robot.model

    def bare() -> None:
        data = model.createData()
        reg = pinocchio.computeJointTorqueRegressor
        for k in range(n_samples):
            reg(model, data, q[k], dq[k], ddq[k])

    # interleaved, best of `repeat` each: the machine is shared, so take the quietest run
    t_bare, t_ours = np.inf, np.inf
    for _ in range(repeat):
        t_bare = min(t_bare, _best_of(bare, 1))
        t_ours = min(t_ours, _best_of(lambda: regressor(robot, q, dq, ddq), 1))
    return {
        "samples": n_samples,
        "bare_us": 1e6 * t_bare / n_samples,
        "ours_us": 1e6 * t_ours / n_samples,
        "ratio": t_ours / t_bare,
    }


def _session_lsq(robot: RobotModel, n_samples: int, seed: int = 0):
    """JointLSQ of a synthetic noisy session of ``n_samples`` (streamed in chunks)."""
    base = compute_base(robot)
    rng = np.random.default_rng(seed)
    p = model_parameters(robot, np.full(robot.n, 0.1), np.ones(robot.n), np.ones(robot.n))
    noise = np.linspace(1.0, 0.1, robot.n)
    q, dq, ddq = random_states(robot, rng, n_samples)
    builder = LSQBuilder(robot.n, base.rank)
    for _, y in regressor_chunks(robot, q, dq, ddq):
        tau = y @ p + rng.normal(size=y.shape[:2]) * noise
        builder.add(base.reduce(y), tau)
    return builder.build()


def bench_ga(robot: RobotModel, lengths: list[int], repeat: int) -> list[dict[str, float]]:
    """WLS-GA time (paper settings) for sessions of the given lengths."""
    rows = []
    settings = GASettings()
    for n_samples in lengths:
        lsq = _session_lsq(robot, n_samples)
        seed = wls(lsq)
        t = _best_of(lambda lsq=lsq, seed=seed: wls_ga(lsq, seed, settings), repeat)
        rows.append({"samples": n_samples, "rank": lsq.r, "ga_s": t,
                     "wls_s": seed.seconds})
    return rows


def bench_pcwls(robot: RobotModel, n_samples: int, repeat: int) -> dict[str, float]:
    """pc-wls (cvxpy + Clarabel, full 13n parameters, n LMIs) solve time on the robot."""
    from ident.estimators.pcwls import pc_wls
    from ident.model.design import Design
    from ident.model.friction import FrictionModel

    lsq = _session_lsq(robot, n_samples)
    design = Design(robot, compute_base(robot), FrictionModel())
    sigma = np.asarray(wls(lsq).extra["sigma"])
    t = _best_of(lambda: pc_wls(lsq, design, sigma=sigma), repeat)
    return {"samples": n_samples, "rank": lsq.r, "full": 13 * robot.n, "pcwls_s": t}


def _trajectory_arrays(robot: RobotModel, seconds: float, rate: float):
    """A smooth multi-sine motion inside the limits and its torque (arrays for identify)."""
    from ident.model.regressor import predict

    t = np.arange(round(seconds * rate)) / rate
    rng = np.random.default_rng(1)
    mid, half = (robot.q_min + robot.q_max) / 2, (robot.q_max - robot.q_min) / 2
    w = 2 * np.pi * 0.1 * np.arange(1, 6)
    amp = rng.normal(size=(5, robot.n)) / np.arange(1, 6)[:, None]
    ph = np.outer(t, w)
    raw = np.sin(ph) @ amp
    scale = np.minimum(0.3 * np.minimum(half, np.pi) / np.abs(raw).max(axis=0),
                       0.4 * robot.dq_max / np.abs(np.cos(ph) @ (amp * w[:, None])).max(axis=0))
    a = amp * scale
    q = mid + np.sin(ph) @ a
    dq = np.cos(ph) @ (a * w[:, None])
    ddq = -np.sin(ph) @ (a * w[:, None] ** 2)
    p = model_parameters(robot, np.full(robot.n, 0.1), np.ones(robot.n), np.ones(robot.n))
    tau = predict(robot, p, q, dq, ddq) + rng.normal(size=q.shape) * 0.05
    return t, q, tau


def bench_identify(robot: RobotModel, seconds: float, repeat: int) -> dict[str, float]:
    """``ident.identify`` (ols, wls) against the bare chain it wraps: preprocess, base
    regressor, LSQ, ols, wls, done by hand on the same arrays."""
    import ident
    from ident.api import _array_session
    from ident.estimators import ols
    from ident.pipeline import base_blocks
    from ident.prep.preprocess import preprocess

    t, q, tau = _trajectory_arrays(robot, seconds, 200.0)
    base = compute_base(robot)

    def bare() -> None:
        prep = preprocess(_array_session(robot, t, q, tau, None, None, 200.0, "<bench>"))
        builder = LSQBuilder(robot.n, base.rank)
        for rows, yb in base_blocks(robot, base, prep):
            builder.add(yb, prep.tau[rows])
        lsq = builder.build()
        ols(lsq)
        wls(lsq)

    def api() -> None:
        ident.identify(robot, t, q, tau, rate_hz=200.0, methods=("ols", "wls"))

    t_bare, t_api = np.inf, np.inf
    for _ in range(repeat):  # interleaved: the machine is shared
        t_bare = min(t_bare, _best_of(bare, 1))
        t_api = min(t_api, _best_of(api, 1))
    return {"samples": t.size, "bare_s": t_bare, "api_s": t_api}


def bench_ident_run_if_present() -> None:
    """Run ``bench/ident_run_bench.py`` (``ident run`` wall time and peak memory for 1, 5
    and 10 minutes at 500 Hz) in this same run, so one command prints every figure."""
    path = Path(__file__).with_name("ident_run_bench.py")
    if not path.is_file():
        print("ident run: bench/ident_run_bench.py not present")
        return
    spec = importlib.util.spec_from_file_location("ident_run_bench", path)
    if spec is None or spec.loader is None:
        print(f"ident run: cannot load {path}")
        return
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4000, help="regressor samples")
    ap.add_argument("--repeat", type=int, default=7, help="best of this many runs")
    ap.add_argument("--lengths", type=int, nargs="+", default=[2000, 20000],
                    help="session lengths for the GA timing")
    args = ap.parse_args(argv)
    robot = load_robot()
    r = bench_regressor(robot, args.samples, args.repeat)
    print(f"regressor ({robot.name}, n={robot.n}, {r['samples']} samples): "
          f"bare pinocchio loop {r['bare_us']:.1f} us/sample, ident.model.regressor "
          f"{r['ours_us']:.1f} us/sample, ratio {r['ratio']:.2f} (target <= 1.5)")
    for g in bench_ga(robot, args.lengths, args.repeat):
        print(f"wls-ga ({robot.name}, rank {g['rank']}, session {g['samples']} samples, "
              f"paper settings): {g['ga_s']:.3f} s (target <= 0.2 s); wls {g['wls_s']*1e3:.1f} ms")
    pc = bench_pcwls(robot, args.lengths[0], min(args.repeat, 3))
    print(f"pc-wls ({robot.name}, {pc['full']} full parameters, rank {pc['rank']}, "
          f"cvxpy/Clarabel): {pc['pcwls_s']:.3f} s (target < 5 s)")
    ov = bench_identify(robot, 30.0, min(args.repeat, 3))
    print(f"ident.identify (ols, wls; {ov['samples']} samples): {ov['api_s']:.3f} s against "
          f"{ov['bare_s']:.3f} s for the bare chain; overhead {ov['api_s'] - ov['bare_s']:.3f} s "
          "(the physical-consistency check of each method)")
    bench_ident_run_if_present()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
