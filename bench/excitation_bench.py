"""Excitation design benchmark: optimised condition number vs. random feasible Fourier series.

Prints the design time and the condition number of the base observation matrix of the
optimised fifth-order excitation against the best of ``--random`` (100) random Fourier
series of the same order that pass the same limits, margin and floor (dense check).
Target: at least 10x lower, in less than 3 minutes.

    .venv/bin/python bench/excitation_bench.py [--starts 4] [--screen 10] [--seed 0]
        [--random 100] [--floor 0.3] [--keep-out 0.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from daq.config import load_config
from daq.limits import limits_for
from daq.traj.design import DesignProblem, design_excitation
from ident.model.base import compute_base
from ident.model.robot import load_robot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--screen", type=int, default=10)
    ap.add_argument("--random", type=int, default=100)
    ap.add_argument("--margin", type=float, default=0.1)
    ap.add_argument("--criterion", default="cond")
    ap.add_argument("--floor", type=float, default=0.30, help="m; negative: none")
    ap.add_argument("--keep-out", type=float, default=0.30, help="m; 0: none")
    args = ap.parse_args()

    cfg = load_config()
    robot = load_robot(cfg.robot_urdf)
    acc = np.array([j.ddq_max for j in cfg.joints], dtype=float)
    limits = limits_for(robot, acc)

    t0 = time.perf_counter()
    problem = DesignProblem(
        robot,
        limits,
        margin=args.margin,
        criterion=args.criterion,
        floor=None if args.floor < 0 else args.floor,
        keep_out=args.keep_out or None,
    )
    res = design_excitation(problem, starts=args.starts, seed=args.seed, screen=args.screen)
    t_design = time.perf_counter() - t0
    print(f"robot {robot.name}: {robot.n} joints, base parameters r = {compute_base(robot).rank}")
    print(
        f"constraints: Table 1 limits with a {args.margin:.0%} margin, floor "
        f"{problem.floor} m, keep-out radius {problem.keep_out} m"
    )
    print(
        f"design ({args.criterion}, {args.starts} starts, seed {args.seed}): "
        f"{t_design:.1f} s incl. setup, {res.n_evals} objective evaluations"
    )
    print(f"optimised: cond {res.design_grid.cond:10.2f}  (dense grid {res.dense.cond:.2f})")

    rng = np.random.default_rng(1000 + args.seed)
    conds = []
    t1 = time.perf_counter()
    while len(conds) < args.random:
        x = problem.random_start(rng, fill=rng.uniform(0.5, 1.0))
        fixed = problem.make_dense_feasible(x, 1000.0)
        if fixed is None:
            continue
        conds.append(problem.criteria(problem.trajectory(fixed[0])).cond)
    conds_arr = np.array(conds)
    print(
        f"random feasible ({args.random}, {time.perf_counter() - t1:.1f} s): best cond "
        f"{conds_arr.min():.2f}, median {np.median(conds_arr):.2f}"
    )
    ratio = conds_arr.min() / res.design_grid.cond
    verdict = "OK" if ratio >= 10 and t_design < 180 else "MISSED"
    print(f"improvement over the best random: {ratio:.1f}x (target >= 10x, < 180 s): {verdict}")


if __name__ == "__main__":
    main()
