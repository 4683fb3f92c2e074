"""``daq traj``: design, check, plot and make trajectories.

Sub-commands (each sets ``func(args) -> int``; ``daq.cli`` turns an ``InputError`` into
one sentence on stderr and exit status 2):

- ``design``: optimal rest-to-rest Fourier excitation (``daq.traj.design``);
- ``line`` / ``arc``: validation tool paths converted to joint space by IK;
- ``check``: a trajectory file against a cell's joint limits (exit 2 on violation);
- ``plot``: q, dq, ddq per joint and the tool path to a PNG.

Limits: positions and velocities from the URDF, accelerations from the cell
configuration's ``ddq_max_deg_s2`` (or ``--ddq-max``). Precedence: flags, then the
environment (``DYNID_CONFIG``, ``DYNID_URDF``, ``DYNID_MARGIN``), then the file.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import ConfigError, TrajectoryError
from daq.limits import JointLimits, check_trajectory, limits_for
from ident.kit.clikit import add_deprecated_alias, spelling

__all__ = ["register"]


@dataclass(frozen=True)
class _Cell:
    robot: Any
    limits: JointLimits
    margin: float
    config_path: Path
    rate_hz: float  # the cell's recording rate


def _floats(text: str, what: str, count: int | None = None) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in text.replace(" ", "").split(",") if v != ""])
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated numbers, got {text!r}.") from None
    if count is not None and vals.size != count:
        raise ConfigError(f"{what} needs {count} comma-separated numbers, got {vals.size}.")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{what} must be finite numbers, got {text!r}.")
    return vals


def _cell(args: argparse.Namespace) -> _Cell:
    """Robot, limits (without margin) and the margin to apply, from flags, env and file."""
    from daq.config import load_config
    from ident.model.robot import load_robot

    robot_flag = getattr(args, "robot", None)
    # a path given on the command line is relative to the working folder, not the config's
    overrides = {"robot.urdf": None if robot_flag is None else str(Path(robot_flag).resolve())}
    cfg = load_config(getattr(args, "config", None), overrides=overrides)
    robot = load_robot(cfg.robot_urdf)
    if getattr(args, "ddq_max", None):
        acc = np.radians(_floats(args.ddq_max, "--ddq-max (deg/s²)", robot.n))
    else:
        by_name = {j.name: j.ddq_max for j in cfg.joints}
        missing = [n for n in robot.joint_names if by_name.get(n) is None]
        if missing:
            raise ConfigError(
                f"{cfg.path}: no ddq_max_deg_s2 for joint {missing[0]}; set it or pass --ddq-max."
            )
        acc = np.array([by_name[n] for n in robot.joint_names], dtype=float)
    margin = cfg.margin if getattr(args, "margin", None) is None else float(args.margin)
    if not 0.0 <= margin < 1.0:
        raise ConfigError(f"--margin must be in [0, 1), got {margin}.")
    cell = _Cell(robot, limits_for(robot, acc), margin, cfg.path, cfg.rate_hz)
    args._cell = cell  # _out_path compares --out with the files read
    return cell


def _robot_info(robot: Any) -> dict[str, Any]:
    path = Path(robot.urdf_path)
    sha = getattr(robot, "urdf_sha256", None) or hashlib.sha256(path.read_bytes()).hexdigest()
    return {"name": robot.name, "urdf": path.name, "urdf_sha256": sha}


def _provenance(args: argparse.Namespace, cell: _Cell, command: str) -> dict[str, Any]:
    return {
        "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "tool": f"daq traj {command}",
        "command": " ".join(["daq", *getattr(args, "argv", sys.argv[1:])]),
        "robot": _robot_info(cell.robot),
        "joint_names": list(cell.robot.joint_names),
        "limits": cell.limits.to_dict(),
        "margin": cell.margin,
        "config": cell.config_path.name,
    }


def _out_path(args: argparse.Namespace, inputs: Sequence[tuple[str, Path]] = ()) -> Path:
    """``--out``, refused when it is a folder, an input (the config, the URDF, a read
    trajectory) or in a folder that takes no new file -- before any work is done."""
    from ident.kit.paths import check_folder_writable, check_outputs

    out = Path(args.out)
    if out.is_dir():
        raise TrajectoryError(f"{out}: --out is a folder, give a file name.")
    ins = list(inputs)
    cfg = getattr(args, "_cell", None)
    if cfg is not None:
        ins += [("cell configuration", cfg.config_path), ("URDF", Path(cfg.robot.urdf_path))]
    folder = out.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # save_trajectory makes the missing folders
    check_outputs({"output (--out)": out}, ins, writable=False)
    check_folder_writable(folder)
    return out


# ---------------------------------------------------------------------------- commands


def _cmd_design(args: argparse.Namespace) -> int:
    from daq.bounds import check_check_rate
    from daq.traj.design import DesignProblem, design_excitation
    from daq.traj.io import save_trajectory

    check_check_rate(args.check_rate, what="--check-rate")
    cell = _cell(args)
    out = _out_path(args)
    problem = DesignProblem(
        cell.robot,
        cell.limits,
        order=args.order,
        freq_hz=args.freq,
        margin=cell.margin,
        floor=None if args.no_floor else args.floor,
        keep_out=None if args.no_keep_out else args.keep_out,
        criterion=args.criterion,
        n_obj=args.n_obj,
        n_con=args.n_con,
        n_ws=args.n_ws,
    )

    def progress(msg: str) -> None:
        if not getattr(args, "quiet", False):  # -q hides progress, as everywhere
            print(msg, file=sys.stderr, flush=True)

    res = design_excitation(
        problem,
        starts=args.starts,
        seed=args.seed,
        maxiter=args.maxiter,
        periods=args.periods,
        rate_hz=args.check_rate,
        screen=args.screen,
        progress=progress,
    )
    extra = _provenance(args, cell, "design")
    extra.update(
        {
            "design": res.report(),
            "achieved": res.design_grid.to_dict(),
            "seed": args.seed,
            "starts": args.starts,
            "screen": args.screen,
            "floor_m": None if args.no_floor else args.floor,
            "keep_out_radius_m": None if args.no_keep_out else args.keep_out,
            "sample_rate_hz": cell.rate_hz if args.sample_rate is None else args.sample_rate,
            "check_rate_hz": args.check_rate,
            "n_obj": args.n_obj,
            "n_con": args.n_con,
            "n_ws": args.n_ws,
        }
    )
    traj = res.trajectory
    rep = check_trajectory(traj, cell.limits, margin=cell.margin, rate_hz=args.check_rate)
    rep.raise_if_violated()
    save_trajectory(traj, out, extra)
    print(rep.table())
    print(
        f"{out}: order {traj.order}, {traj.period:.1f} s period x {traj.periods}, "
        f"cond {res.design_grid.cond:.2f} (dense {res.dense.cond:.2f}), "
        f"log det {res.design_grid.logdet:.2f}, {res.seconds:.1f} s"
    )
    return 0


def _seed_pose(args: argparse.Namespace, n: int) -> np.ndarray:
    return np.radians(_floats(args.seed_deg, "--seed-deg", n))


def _save_cartesian(args: argparse.Namespace, cell: _Cell, traj: Any, command: str) -> int:
    from daq.traj.cartesian import tracking_error
    from daq.traj.io import save_trajectory

    out = _out_path(args)
    pos_err, rot_err = tracking_error(cell.robot, traj)
    extra = _provenance(args, cell, command)
    extra["tracking_error"] = {"position_m": pos_err, "rotation_rad": rot_err}
    rep = check_trajectory(traj, cell.limits, margin=cell.margin)
    rep.raise_if_violated()
    save_trajectory(traj, out, extra)
    print(rep.table())
    print(
        f"{out}: {traj.meta['path']['kind']} of {traj.duration:.2f} s, {traj.knots.shape[0]} "
        f"knots, tool error {pos_err * 1e3:.2e} mm / {np.degrees(rot_err):.2e}°"
    )
    return 0


def _cmd_line(args: argparse.Namespace) -> int:
    from daq.traj.cartesian import IKSolver, LinePath, cartesian_trajectory

    cell = _cell(args)
    _out_path(args)  # refused before the IK work
    seed = _seed_pose(args, cell.robot.n)
    start = IKSolver(cell.robot.model, cell.robot.tcp_frame).forward(seed).translation
    if (args.to is None) == (args.delta is None):
        raise ConfigError("give exactly one of --to X,Y,Z and --delta DX,DY,DZ.")
    end = _floats(args.to, "--to", 3) if args.to else start + _floats(args.delta, "--delta", 3)
    traj = cartesian_trajectory(
        cell.robot, LinePath(start, end), seed, cell.limits,
        speed=args.speed, accel=args.accel, legs=args.legs, rate_hz=args.knot_rate,
        margin=cell.margin,
    )
    return _save_cartesian(args, cell, traj, "line")


def _cmd_arc(args: argparse.Namespace) -> int:
    from daq.traj.cartesian import ArcPath, IKSolver, cartesian_trajectory

    cell = _cell(args)
    _out_path(args)  # refused before the IK work
    seed = _seed_pose(args, cell.robot.n)
    start = IKSolver(cell.robot.model, cell.robot.tcp_frame).forward(seed).translation
    if args.via is not None and args.end is not None:
        path = ArcPath.through(start, _floats(args.via, "--via", 3), _floats(args.end, "--end", 3))
    elif args.centre is not None and args.angle is not None:
        path = ArcPath(
            _floats(args.centre, "--centre", 3), _floats(args.normal, "--normal", 3), start,
            float(np.radians(args.angle)),
        )
    else:
        raise ConfigError("give --via and --end, or --centre, --normal and --angle.")
    traj = cartesian_trajectory(
        cell.robot, path, seed, cell.limits,
        speed=args.speed, accel=args.accel, legs=args.legs, rate_hz=args.knot_rate,
        margin=cell.margin,
    )
    return _save_cartesian(args, cell, traj, "arc")


def _cmd_check(args: argparse.Namespace) -> int:
    from daq.bounds import check_check_rate
    from daq.traj.io import load_trajectory

    what = spelling(args, "check_rate", "--check-rate")
    check_check_rate(args.check_rate, what=what)
    cell = _cell(args)
    traj = load_trajectory(args.file, search_dir=cell.config_path.parent)
    check_check_rate(args.check_rate, traj.duration, what=what)
    rep = check_trajectory(traj, cell.limits, margin=cell.margin, rate_hz=args.check_rate)
    if args.json:
        from ident.kit.clikit import emit_json

        emit_json({"file": str(args.file), "kind": traj.kind, "n_joints": traj.n_joints,
                   "duration_s": float(traj.duration), "check_rate_hz": args.check_rate,
                   **rep.summary()})
    else:
        print(f"{args.file}: {traj.kind}, {traj.n_joints} joints, {traj.duration:.2f} s")
        print(rep.table())
    if not rep.ok:
        try:
            rep.raise_if_violated()
        except TrajectoryError as exc:
            raise type(exc)(f"{args.file}: {exc}") from None
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from daq.bounds import check_check_rate
    from daq.traj.io import load_trajectory, resolve_trajectory_path
    from daq.traj.plot import plot_trajectory

    what = spelling(args, "plot_rate", "--plot-rate")
    check_check_rate(args.plot_rate, what=what)
    robot = None
    search = None
    if not args.no_tool:
        cell = _cell(args)
        robot = cell.robot
        search = cell.config_path.parent
    traj = load_trajectory(args.file, search_dir=search)
    check_check_rate(args.plot_rate, traj.duration, what=what)
    out = _out_path(args, [("trajectory", resolve_trajectory_path(args.file, search))])
    plot_trajectory(traj, out, robot=robot, rate_hz=args.plot_rate, title=str(args.file))
    print(f"{out}: written")
    return 0


# ---------------------------------------------------------------------------- parser


def _common(
    p: argparse.ArgumentParser, margin_help: str, margin_default: float | None = None
) -> None:
    p.add_argument("--config", metavar="TOML",
                   help="cell TOML (default: $DYNID_CONFIG, else the RH06 fixture)")
    p.add_argument("--robot", metavar="URDF",
                   help="URDF file (default: the config's [robot] urdf)")
    p.add_argument("--ddq-max", metavar="DEG/S2,...",
                   help="acceleration limits, deg/s², comma-separated per joint")
    p.add_argument("--margin", type=float, default=margin_default, metavar="FRACTION",
                   help=margin_help)


def _cartesian_opts(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed-deg", required=True, metavar="DEG,...",
                   help="start joint pose, degrees, comma-separated")
    p.add_argument("--speed", type=float, default=0.1, metavar="M/S",
                   help="peak tool speed, m/s (0.1)")
    p.add_argument("--accel", type=float, default=0.5, metavar="M/S2",
                   help="peak tool acceleration, m/s² (0.5)")
    p.add_argument("--legs", type=int, default=1, metavar="N",
                   help="traversals: 2 = there and back (1)")
    p.add_argument("--knot-rate", type=float, default=100.0, metavar="HZ",
                   help="IK knots per second, Hz (100)")
    p.add_argument("--out", required=True, metavar="FILE", help="output .traj.json")


def register(subparsers: Any) -> None:
    """Add ``traj`` with its sub-commands to the ``daq`` argparse tree."""
    traj = subparsers.add_parser("traj", help="design, check, plot and make trajectories",
                                 description="Design, check, plot and make trajectories "
                                 "(.traj.json files).")
    sub = traj.add_subparsers(dest="traj_command", metavar="COMMAND", required=True,
                              parser_class=type(traj))

    d = sub.add_parser(
        "design", help="optimal Fourier excitation (min cond of base regressor)",
        description="Optimise a Fourier excitation trajectory: minimum condition number (or "
        "maximum log det) of the base regressor, within the position, velocity, "
        "acceleration and workspace limits.")
    _common(d, "safety margin on every limit, fraction (0.1)", 0.1)
    d.add_argument("--order", type=int, default=5, metavar="N", help="harmonics per joint (5)")
    d.add_argument("--freq", type=float, default=0.05, metavar="HZ",
                   help="base frequency, Hz (0.05: 20 s)")
    d.add_argument("--criterion", choices=("cond", "logdet"), default="cond",
                   help="minimise the condition number or maximise log det (cond)")
    d.add_argument("--floor", type=float, default=0.30, metavar="M",
                   help="lowest tool point z, m (0.30)")
    d.add_argument("--no-floor", action="store_true", help="no floor constraint")
    d.add_argument("--keep-out", type=float, default=0.30, metavar="M",
                   help="tool stays this far from the base z axis, m (0.30)")
    d.add_argument("--no-keep-out", action="store_true", help="no keep-out cylinder")
    d.add_argument("--starts", type=int, default=4, metavar="N", help="random starts (4)")
    d.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")
    d.add_argument("--screen", type=int, default=10, metavar="N",
                   help="draw SCREEN x STARTS random starts, optimise the best STARTS (10)")
    d.add_argument("--maxiter", type=int, default=100, metavar="N",
                   help="SLSQP iterations per start (100)")
    d.add_argument("--periods", type=int, default=1, metavar="N",
                   help="periods written to the file (1)")
    d.add_argument("--sample-rate", type=float, metavar="HZ",
                   help="recording sample rate written to the file, Hz (the config's rate_hz)")
    d.add_argument("--check-rate", type=float, default=1000.0, metavar="HZ",
                   help="rate of the dense limit and floor check, Hz (1000)")
    d.add_argument("--n-obj", type=int, default=80, metavar="N",
                   help="regressor samples per period (80)")
    d.add_argument("--n-con", type=int, default=120, metavar="N",
                   help="constraint samples per period (120)")
    d.add_argument("--n-ws", type=int, default=400, metavar="N",
                   help="workspace samples per period (400)")
    d.add_argument("--out", required=True, metavar="FILE", help="output .traj.json")
    d.set_defaults(func=_cmd_design)

    ln = sub.add_parser(
        "line", help="straight tool line from the seed pose (IK)",
        description="A straight tool line from the seed pose, timed smoothly and converted "
        "to joints by inverse kinematics, checked against the limits.")
    _common(ln, "safety margin, fraction (default: the config's)")
    _cartesian_opts(ln)
    ln.add_argument("--to", metavar="X,Y,Z", help="end point, m, base frame")
    ln.add_argument("--delta", metavar="DX,DY,DZ", help="end point relative to the start, m")
    ln.set_defaults(func=_cmd_line)

    ar = sub.add_parser(
        "arc", help="circular tool arc from the seed pose (IK)",
        description="A circular tool arc from the seed pose (through --via to --end, or "
        "about --centre and --normal by --angle), converted to joints by inverse kinematics.")
    _common(ar, "safety margin, fraction (default: the config's)")
    _cartesian_opts(ar)
    ar.add_argument("--via", metavar="X,Y,Z", help="a point on the arc, m")
    ar.add_argument("--end", metavar="X,Y,Z", help="end point, m")
    ar.add_argument("--centre", metavar="X,Y,Z", help="centre, m (with --normal, --angle)")
    ar.add_argument("--normal", default="0,0,1", metavar="X,Y,Z", help="arc axis (0,0,1)")
    ar.add_argument("--angle", type=float, metavar="DEG",
                    help="swept angle, degrees (right hand on --normal)")
    ar.set_defaults(func=_cmd_arc)

    c = sub.add_parser(
        "check", help="check a trajectory file against the cell's limits",
        description="Check a trajectory against the cell's joint position, velocity and "
        "acceleration limits: the worst margin per joint (exit status 2 on a violation).")
    _common(c, "required margin, fraction (default: the config's)")
    c.add_argument("file", help="trajectory name (in the config's folder) or file")
    c.add_argument("--check-rate", type=float, default=1000.0, metavar="HZ",
                   help="rate of the dense check, Hz (1000)")
    add_deprecated_alias(c, "--rate", "--check-rate", type=float)
    c.add_argument("--json", action="store_true",
                   help="the table as JSON on stdout (margins in percent, peaks in degrees)")
    c.set_defaults(func=_cmd_check)

    p = sub.add_parser("plot", help="plot q, dq, ddq and the tool path to a PNG",
                       description="Plot q, dq, ddq per joint and the tool path to a PNG.")
    _common(p, argparse.SUPPRESS)
    p.add_argument("file", help="trajectory name or file")
    p.add_argument("--out", required=True, metavar="FILE", help="output PNG")
    p.add_argument("--plot-rate", type=float, default=100.0, metavar="HZ",
                   help="plot sample rate, Hz (100)")
    add_deprecated_alias(p, "--rate", "--plot-rate", type=float)
    p.add_argument("--no-tool", action="store_true", help="skip the tool path (no robot needed)")
    p.set_defaults(func=_cmd_plot)

