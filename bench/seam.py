"""Weld-seam payoff: tool tracking error and vibration without, with nominal and with identified
torque feed-forward, on the simulated cell.

Run (rebuilds ``docs/payoff/``; some minutes, every recording runs in real time)::

    .venv/bin/python bench/seam.py --preset realistic --out docs/payoff

Steps:

1. ``identify``: ``fourier5`` recorded on the preset WITHOUT feed-forward, then
   ``ident run --methods wls pc-wls`` on that session; the identified feed-forward is its
   ``pc-wls`` model (physically consistent, so nothing has to be allowed). The nominal one
   is :func:`ident.model.nominal.nominal_result`: the URDF's inertials, no rotor inertia, no
   friction -- what a controller without identification knows.
2. three tasks (:func:`tasks`), each recorded three ways (``none``, ``nominal``,
   ``identified``) through :class:`daq.recorder.Recording`, i.e. through the real master,
   the RPDOs on the bus and the simulated drives, on two cells (:data:`VARIANTS`): the
   fixture's (its drives take 0x60B2 only) and the same with a 0x60B1 velocity offset in
   the drives' EDS (nothing of the plant changed):

   - ``line``: a straight seam of :data:`LINE_M` m at a peak tool speed of
     :data:`LINE_SPEED` m/s (welding speed), constant tool orientation;
   - ``arc``: a circular seam (radius :data:`ARC_RADIUS` m, :data:`ARC_DEG`°) at
     :data:`ARC_SPEED` m/s peak;
   - ``reposition``: a fast joint move at :data:`FAST_FRACTION` of every joint's velocity
     and acceleration limits (the approach to the next seam).

3. metrics from the plant's TRUE state (the simulator's truth buffer, not the recorded
   positions): per SYNC the tool point of the true ``q`` against the tool point of the
   commanded ``q_cmd`` (forward kinematics, pinocchio), RMS and peak in mm over the task and
   its closing rest; vibration: the true tool-point acceleration (``J ddq + dJ dq``), high-
   passed at :data:`VIBRATION_HZ` Hz (zero-phase Butterworth), RMS of its magnitude, m/s².

Writes ``seam.json`` (every number and the settings), ``README.md`` (the table, the goal
checks, the command) and per task ``<task>.png`` (tool error over time, the three ways).
Prints the table; asserts nothing (no speed is measured either).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
BIN = Path(sys.executable).parent

LINE_M = 0.10  #: straight seam length, m
LINE_SPEED = 0.020  #: its peak tool speed, m/s
ARC_RADIUS = 0.10  #: arc seam radius, m
ARC_DEG = 60.0  #: its sweep, degrees
ARC_SPEED = 0.015  #: its peak tool speed, m/s
FAST_FRACTION = 0.9  #: the repositioning move's share of the velocity / acceleration limits
SEAM_SEED_DEG = (0.0, -80.0, -20.0, 0.0, 45.0, 0.0)  #: where the seams start (joint pose)
#: the repositioning move, from and to (joint poses, degrees): joint 1 sweeps 150°, which
#: at the RH06's 135°/s and 135°/s² is about as near the velocity limit as its range allows
FAST_FROM_DEG = (-75.0, -100.0, -40.0, -60.0, 45.0, -90.0)
FAST_TO_DEG = (75.0, -45.0, 40.0, 60.0, -45.0, 90.0)
VIBRATION_HZ = 5.0
REST_S = 0.5  #: rest after each task (part of what is measured: the settling)
#: a run the loaded machine cut short (late TPDOs, a late master) is recorded again, at most
#: this often: a metric over part of a task would compare unlike things
ATTEMPTS = 4
WAYS = ("none", "nominal", "identified")
#: on a cell whose drives take 0x60B1: also the velocity offset alone (a model of zero
#: torque), which tells what the torque feed-forward adds to it
VELOCITY_ONLY = "velocity only"

log = logging.getLogger("seam")


# ------------------------------------------------------------------------------- tasks


def tasks(cfg: Any, robot: Any, limits: Any) -> dict[str, Any]:
    """The three tasks as trajectories (``line``, ``arc``, ``reposition``)."""
    import pinocchio as pin

    from daq.traj.cartesian import ArcPath, LinePath, PathTiming, cartesian_trajectory
    from daq.traj.quintic import point_to_point

    seed = np.radians(SEAM_SEED_DEG)
    model = robot.model
    data = model.createData()
    fid = model.getFrameId(robot.tcp_frame)
    pin.framesForwardKinematics(model, data, seed)
    p0 = np.array(data.oMf[fid].translation)
    line = LinePath(p0, p0 + np.array([0.0, LINE_M, 0.0]))
    arc = ArcPath(centre=p0 - np.array([ARC_RADIUS, 0.0, 0.0]), normal=np.array([0, 0, 1.0]),
                  start=p0, angle=np.radians(ARC_DEG))
    out: dict[str, Any] = {}
    for name, path, speed in (("line", line, LINE_SPEED), ("arc", arc, ARC_SPEED)):
        timing = PathTiming.for_path(path.length, speed, accel=0.05)
        out[name] = cartesian_trajectory(robot, path, seed, limits, timing=timing,
                                         rate_hz=cfg.rate_hz, margin=cfg.margin)
    out["reposition"] = point_to_point(np.radians(FAST_FROM_DEG), np.radians(FAST_TO_DEG),
                                       limits.with_margin(cfg.margin), FAST_FRACTION)
    return out


# ------------------------------------------------------------------------------- recording


def record(cfg: Any, traj_file: Path, out: Path, ff: Any, preset: str | None,
           seed: int = 0, q0: np.ndarray | None = None) -> dict[str, Any]:
    """One recording through the real master; returns the session frame, the truth arrays,
    the stop reason and the feed-forward plan (or None). ``q0``: where the simulated robot
    starts (the task's start: the approach is then a 0.5 s hold there, in which the
    drives' enabling transient settles)."""
    import pandas as pd

    from daq.recorder import Recording, RecordRequest, prepare

    req = RecordRequest(config=cfg, traj=str(traj_file), out=out, sim=True, rest_s=REST_S,
                        force=True, feedforward=ff, sim_seed=seed,
                        sim_q0=None if q0 is None else tuple(float(v) for v in q0))
    rec = Recording(prepare(req))
    res = rec.run()
    truth = rec.sim.truth_arrays() if rec.sim is not None else None
    frame = pd.read_parquet(out) if out.exists() else None
    return {"frame": frame, "truth": truth, "stop_reason": res.stop_reason,
            "stop_detail": res.stop_detail, "ff": rec.ff_plan}


def identify(cfg: Any, preset: str | None, work: Path, feedforward: Any = None,
             name: str = "ident") -> Path:
    """``fourier5`` on the preset (without feed-forward, or with the ``feedforward``
    settings), then ``ident run --methods wls pc-wls``; returns the result.json.

    The recording is made again (at most :data:`ATTEMPTS` times) when the loaded machine
    ended it (heartbeats, late TPDOs); an end the plant causes during the trajectory (the
    drives' following error: ``fourier5`` is faster than a Kv = 50/s position loop
    follows within 0.05 rad on joint 4) is kept and identified as recorded."""
    session = work / f"{name}_fourier5.parquet"
    from daq.traj.io import load_trajectory

    f5 = cfg.folder / "fourier5.traj.json"
    q0 = load_trajectory(f5).start_pose
    for _attempt in range(1, ATTEMPTS + 1):
        run = record(cfg, f5, session, feedforward, preset, q0=q0)
        phase = run["frame"]["phase"].iloc[-1] if run["frame"] is not None else None
        print(f"identify ({name}): fourier5 ended {run['stop_reason']} in the {phase} "
              f"({run['stop_detail'] or 'all of it'})", flush=True)
        if run["stop_reason"] in ("completed", "following_error") and phase != "approach":
            break
    else:
        raise SystemExit(f"seam: no usable fourier5 recording in {ATTEMPTS} attempts.")
    res_dir = work / name
    cmd = [str(BIN / "ident"), "run", str(session), "--out", str(res_dir), "--methods",
           "wls", "pc-wls", "--no-plots"]
    print("identify: " + " ".join(cmd[1:]), flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"seam: ident run failed: {done.stderr.strip()}")
    return res_dir / "result.json"


def ident_check(off: Path, on: Path) -> dict[str, Any]:
    """Does a recording with feed-forward on identify as well as one with it off? Per
    method: each result's training RMS per joint (N·m) and the base parameters' distance in
    the off result's standard deviations (largest over the base)."""
    out: dict[str, Any] = {}
    a, b = json.loads(off.read_text()), json.loads(on.read_text())
    for method in ("wls", "pc-wls"):
        ma, mb = a["methods"].get(method), b["methods"].get(method)
        if ma is None or mb is None:
            continue
        names_a = a.get("base", {}).get("names")
        names_b = b.get("base", {}).get("names")
        if names_a != names_b or len(ma["base"]) != len(mb["base"]):
            # --friction auto chose other terms for the two sessions: no common base to
            # compare parameter by parameter; the training RMS still says how each fits
            out[method] = {"train_rms_off": ma["train_rms"], "train_rms_on": mb["train_rms"],
                           "base_max_sigma": float("nan"), "base_median_sigma": float("nan"),
                           "note": "different friction terms chosen (no common base)"}
            continue
        ba, bb = np.asarray(ma["base"]), np.asarray(mb["base"])
        sd = np.asarray(ma["base_std"])
        z = np.abs(ba - bb) / np.where(sd > 0, sd, np.inf)
        out[method] = {"train_rms_off": ma["train_rms"], "train_rms_on": mb["train_rms"],
                       "base_max_sigma": float(np.max(z)),
                       "base_median_sigma": float(np.median(z))}
    return out


# ------------------------------------------------------------------------------- metrics


def tool_states(robot: Any, q: np.ndarray, dq: np.ndarray | None = None,
                ddq: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Tool-point position (N, 3) m and, with ``dq, ddq``, its classical acceleration (N, 3)
    m/s² (world-aligned), for stacked (N, n) joint states."""
    import pinocchio as pin

    model = robot.model
    data = model.createData()
    fid = model.getFrameId(robot.tcp_frame)
    pos = np.empty((len(q), 3))
    acc = None if dq is None or ddq is None else np.empty((len(q), 3))
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for k in range(len(q)):
        if acc is None:
            pin.framesForwardKinematics(model, data, q[k])
        else:
            pin.forwardKinematics(model, data, q[k], dq[k], ddq[k])
            pin.updateFramePlacements(model, data)
            acc[k] = pin.getFrameClassicalAcceleration(model, data, fid, frame).linear
        pos[k] = data.oMf[fid].translation
    return pos, acc


def metrics(robot: Any, run: dict[str, Any], rate_hz: float, cfg: Any) -> dict[str, Any]:
    """Tool tracking error (mm) and vibration (m/s²) over the task and its rest, from the
    plant's truth, the commanded state being the row's ``q_cmd``.

    A row is matched to the truth after the SYNC that sampled it by the SYNC's ordinal,
    not by ``cycle``: ``cycle`` is the slot of the SYNC grid and steps over the slots a
    loaded master skipped, while the simulator counts the SYNCs it received. The simulated
    drives' latch clock (the session's ``t``) advances one period per SYNC received, so the
    ordinal of a row is the first row's (``cycle + 1``, no slot skipped before it) plus
    ``round((t - t0) · rate)``."""
    from scipy.signal import butter, sosfiltfilt

    frame, truth = run["frame"], run["truth"]
    n = robot.n
    rows = frame[frame["phase"].isin(["trajectory", "rest"])]
    sync = np.asarray(truth["sync_index"])
    at = {int(s): i for i, s in enumerate(sync)}
    all_t = frame["t"].to_numpy(dtype=float)
    first = int(frame["cycle"].iloc[0]) + 1
    ordinal = first + np.rint((rows["t"].to_numpy(dtype=float) - all_t[0]) * rate_hz)
    idx = np.array([at.get(int(o), -1) for o in ordinal], dtype=np.int64)
    ok = idx >= 0
    q_cmd = rows[[f"q_cmd{i}" for i in range(1, n + 1)]].to_numpy()[ok]
    ok_cmd = np.all(np.isfinite(q_cmd), axis=1)
    ti = idx[ok][ok_cmd]
    q_cmd = q_cmd[ok_cmd]
    q, dq, ddq = (np.asarray(truth[k])[ti] for k in ("q", "dq", "ddq"))
    p_true, a_true = tool_states(robot, q, dq, ddq)
    p_cmd, _ = tool_states(robot, q_cmd)
    err = np.linalg.norm(p_true - p_cmd, axis=1) * 1000.0
    if len(err) < 2:
        raise ValueError("no sample of the task matches the plant's truth")
    sos = butter(4, VIBRATION_HZ, "highpass", fs=rate_hz, output="sos")
    assert a_true is not None
    hp = sosfiltfilt(sos, a_true, axis=0) if len(a_true) > 30 else a_true * 0
    vib = float(np.sqrt(np.mean(np.sum(hp**2, axis=1))))
    t = np.asarray(truth["t"])[ti]
    out = {"rms_mm": float(np.sqrt(np.mean(err**2))), "peak_mm": float(err.max()),
           "vibration_m_s2": vib, "samples": len(err), "t": t - t[0], "err_mm": err}
    # what a position loop of gain Kp alone leaves at the commanded velocity: q_cmd - dq/Kp
    kp = np.array([j.servo.kp_per_s for j in cfg.joints])
    dq_cmd = np.gradient(q_cmd, 1.0 / rate_hz, axis=0) if len(q_cmd) > 1 else q_cmd * 0
    p_lag, _ = tool_states(robot, q_cmd - dq_cmd / kp)
    out["kv_lag_rms_mm"] = float(np.sqrt(np.mean(np.sum((p_lag - p_cmd) ** 2, axis=1)))) * 1e3
    j_err = np.abs(q - q_cmd)
    out["joint_rms_mrad"] = [float(v) for v in 1000 * np.sqrt(np.mean(j_err**2, axis=0))]
    ff = run.get("ff")
    if ff is not None:
        out["ff_clipped_cycles"] = [int(v) for v in ff.clipped.sum(axis=0)]
    return out


# ------------------------------------------------------------------------------- report


def _plot(task: str, runs: dict[str, dict[str, Any]], out: Path, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    for way, m in runs.items():
        ax.plot(m["t"], m["err_mm"], lw=1.0,
                label=f"{way}: RMS {m['rms_mm']:.3f} mm, peak {m['peak_mm']:.3f} mm")
    ax.set_xlabel("t (s) from the task's start")
    ax.set_ylabel("tool error (mm)")
    ax.set_title(f"{task} ({label}): |FK(q_true) - FK(q_cmd)|")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    from ident.kit.tables import format_table

    rows = []
    for task, runs in results.items():
        base = runs["none"]["rms_mm"]
        for way, m in runs.items():
            rows.append([task, way, f"{m['rms_mm']:.4f}", f"{m['peak_mm']:.4f}",
                         f"{m['vibration_m_s2']:.4f}",
                         f"{base / m['rms_mm']:.2f}" if m["rms_mm"] > 0 else "-",
                         f"{m['kv_lag_rms_mm']:.4f}", m["stop_reason"]])
    return format_table(["task", "feed-forward", "RMS error (mm)", "peak error (mm)",
                         "vibration >5 Hz (m/s²)", "none/this RMS",
                         "v/Kp lag alone, RMS (mm)", "run"], rows, markdown=True)


def goals(results: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    fast = results.get("reposition")
    out = []
    if fast:
        ratio = fast["none"]["rms_mm"] / max(fast["identified"]["rms_mm"], 1e-12)
        out.append(f"- reposition: identified ff {ratio:.2f}x lower RMS than none (goal >= 2): "
                   f"{'met' if ratio >= 2 else 'NOT met'}")
    for task, runs in results.items():
        if VELOCITY_ONLY in runs:
            v, i = runs[VELOCITY_ONLY]["rms_mm"], runs["identified"]["rms_mm"]
            out.append(f"- {task}: the torque feed-forward's own share: identified "
                       f"{i:.4f} mm vs velocity offset alone {v:.4f} mm "
                       f"({v / max(i, 1e-12):.2f}x)")
    for task, runs in results.items():
        better = runs["identified"]["rms_mm"] < runs["nominal"]["rms_mm"]
        out.append(f"- {task}: identified ff RMS {runs['identified']['rms_mm']:.4f} mm vs "
                   f"nominal {runs['nominal']['rms_mm']:.4f} mm: "
                   f"{'lower (met)' if better else 'NOT lower'}")
    return out


#: the variants of the cell: the fixture's drives, and the same drives with a velocity offset
VARIANTS = {
    "fixture": "the RH06 cell as configured: the GSK EDS has 0x60B2, no 0x60B1 (torque "
               "feed-forward only)",
    "60b1": "the same cell whose drives also have a PDO-mappable 0x60B1 velocity offset (the "
            "EDS given that one object; the plant, its gains and effects unchanged): "
            "feed-forward then sends the commanded velocity too",
}


def variant_config(variant: str, base_cfg: Any, overrides: dict[str, Any], work: Path) -> Any:
    """The cell config of a variant (``60b1``: a copy of the config folder whose EDS files
    get a PDO-mappable INTEGER32 0x60B1)."""
    import shutil

    from daq.config import load_config

    if variant == "fixture":
        return base_cfg
    folder = work / f"cell_{variant}"
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(base_cfg.folder, folder)
    entry = ("[60B1]\nParameterName=Velocity offset\nObjectType=0x7\nDataType=0x0004\n"
             "AccessType=rww\nDefaultValue=0\nPDOMapping=1\n\n")
    for eds in folder.glob("*.eds"):
        text = eds.read_text()
        if "[60B1]" not in text and "[60B2]\n" in text:
            eds.write_text(text.replace("[60B2]\n", entry + "[60B2]\n", 1))
    return load_config(folder / base_cfg.path.name, overrides=overrides)


def run_variant(cfg: Any, robot: Any, trajs: dict[str, Any], names: list[str],
                settings: dict[str, Any], preset: str, work: Path, out: Path, label: str
                ) -> dict[str, dict[str, dict[str, Any]]]:
    """Every task, every way, on one cell variant; plots ``<label>_<task>.png``."""
    from daq.traj.io import save_trajectory

    results: dict[str, dict[str, dict[str, Any]]] = {}
    for task in names:
        f = work / f"{task}.traj.json"
        save_trajectory(trajs[task], f)
        results[task] = {}
        ways = [w for w in settings if w != VELOCITY_ONLY or label != "fixture"]
        for way in ways:
            for attempt in range(1, ATTEMPTS + 1):
                run = record(cfg, f, work / f"{label}_{task}_{way}.parquet", settings[way],
                             preset, q0=trajs[task].start_pose)
                if run["stop_reason"] == "completed":
                    break
                print(f"{label}/{task}/{way}: attempt {attempt} ended {run['stop_reason']} "
                      f"({run['stop_detail']})", flush=True)
            if run["frame"] is None or run["truth"] is None or not len(run["frame"]):
                raise SystemExit(f"seam: {task}/{way} recorded nothing: {run['stop_detail']}")
            try:
                m = metrics(robot, run, cfg.rate_hz, cfg)
            except ValueError as exc:
                raise SystemExit(f"seam: {task}/{way}: {exc} ({run['stop_detail']})") from exc
            m["stop_reason"] = run["stop_reason"]
            results[task][way] = m
            print(f"{label:8s} {task:10s} {way:10s} RMS {m['rms_mm']:.4f} mm  peak "
                  f"{m['peak_mm']:.4f} mm  vib {m['vibration_m_s2']:.4f} m/s²  "
                  f"({run['stop_reason']})", flush=True)
        _plot(task, results[task], out / f"{label}_{task}.png", label)
    return results


def zero_result(nominal: dict[str, Any]) -> dict[str, Any]:
    """``nominal`` with every parameter 0: a model of zero torque (feed-forward then sends
    the velocity offset alone, where the drives take one)."""
    import copy

    res = copy.deepcopy(nominal)
    for m in res["methods"].values():
        for e in m["parameters"]:
            e["value"] = 0.0
        m["base"] = [0.0] * len(m["base"])
        m["physically_consistent"] = True
        m.pop("inconsistent", None)
    res["note"] = "zero model: no torque (bench/seam.py, velocity offset alone)"
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="realistic", help="simulated plant preset (realistic)")
    p.add_argument("--out", default=str(ROOT / "docs" / "payoff"), help="report folder")
    p.add_argument("--config", default=None, help="cell TOML (default: the RH06 fixture)")
    p.add_argument("--rate", type=float, default=None, help="SYNC rate, Hz (the config's)")
    p.add_argument("--result", default=None,
                   help="identified result.json to use instead of identifying anew (it must "
                   "come from the preset's own recording without feed-forward)")
    p.add_argument("--method", default="pc-wls", help="its method (pc-wls)")
    p.add_argument("--ff-limit", type=float, default=2.5,
                   help="feed-forward limit, fraction of rated torque (2.5)")
    p.add_argument("--tasks", default="line,arc,reposition", help="comma-separated")
    p.add_argument("--variants", default="fixture,60b1", help="comma-separated: "
                   + ", ".join(VARIANTS))
    p.add_argument("--work", default=None, help="keep the sessions here (default: a temp dir)")
    p.add_argument("--no-ident-check", action="store_true",
                   help="skip identifying a recording made WITH feed-forward")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)

    from daq.config import load_config
    from daq.feedforward import FeedforwardSettings
    from daq.record_plan import cell_limits
    from drivers.cycle.loop import SyncLoop
    from ident.model.nominal import nominal_result
    from ident.result import write_result

    # the simulated plant at 2 kHz shares two loaded cores with the master: a TPDO late by
    # a few periods ends no run here (the master's patience; the motion is the plant's)
    SyncLoop.MAX_MISSING_CYCLES = 60
    # and a drive's heartbeat late by a loaded core is no lost drive (the master's patience)
    overrides: dict[str, Any] = {"cell.heartbeat_timeout_ms": 1000}
    if args.rate:
        overrides["cell.rate_hz"] = args.rate
    if args.preset:  # the simulated plant (drivers.sim.plant), as --sim-preset gives it
        overrides["sim.preset"] = args.preset
    cfg = load_config(args.config, overrides=overrides)
    robot, limits = cell_limits(cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.TemporaryDirectory(prefix="dynid-seam-")
    work = Path(args.work) if args.work else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    result = Path(args.result) if args.result else identify(cfg, args.preset, work)
    nominal_res = nominal_result(robot)
    nominal = write_result(work / "nominal.json", nominal_res)
    zero = write_result(work / "zero.json", zero_result(nominal_res))
    settings = {
        "none": None,
        VELOCITY_ONLY: FeedforwardSettings(result=zero, method="nominal",
                                           limit=(args.ff_limit,)),
        "nominal": FeedforwardSettings(result=nominal, method="nominal", limit=(args.ff_limit,)),
        "identified": FeedforwardSettings(result=result, method=args.method,
                                          limit=(args.ff_limit,)),
    }
    trajs = tasks(cfg, robot, limits)
    names = args.tasks.split(",")
    results = {}
    for variant in args.variants.split(","):
        vcfg = variant_config(variant, cfg, overrides, work)
        results[variant] = run_variant(vcfg, robot, trajs, names, settings, args.preset, work,
                                       out, variant)
    check = None
    if not args.no_ident_check:
        on = identify(cfg, args.preset, work, feedforward=settings["identified"],
                      name="ident_ff_on")
        check = ident_check(result, on)
        print("identification with ff on vs off: " + json.dumps(check), flush=True)
    command = (f".venv/bin/python bench/seam.py --preset {args.preset} --out docs/payoff"
               + (f" --rate {args.rate:g}" if args.rate else ""))
    numbers = {v: {task: {way: {k: val for k, val in m.items() if k not in ("t", "err_mm")}
                          for way, m in runs.items()} for task, runs in res.items()}
               for v, res in results.items()}
    models = {w: (None if s is None else dataclasses.asdict(s)) for w, s in settings.items()}
    (out / "seam.json").write_text(json.dumps({
        "command": command, "preset": args.preset, "rate_hz": cfg.rate_hz,
        "servo": [dataclasses.asdict(j.servo) for j in cfg.joints],
        "tasks": {"line": {"length_m": LINE_M, "peak_speed_m_s": LINE_SPEED},
                  "arc": {"radius_m": ARC_RADIUS, "sweep_deg": ARC_DEG,
                          "peak_speed_m_s": ARC_SPEED},
                  "reposition": {"fraction_of_limits": FAST_FRACTION,
                                 "from_deg": list(FAST_FROM_DEG),
                                 "to_deg": list(FAST_TO_DEG)}},
        "variants": {v: VARIANTS[v] for v in results},
        "feedforward": models, "results": numbers, "ident_check": check,
        "patience": {"max_missing_cycles": 60, "heartbeat_timeout_ms": 1000},
        "vibration_highpass_hz": VIBRATION_HZ}, indent=1, default=str) + "\n")
    sections = []
    for variant, res in results.items():
        text, checks = table(res), goals(res)
        print(f"\n{variant}: {VARIANTS[variant]}\n{text}\n" + "\n".join(checks))
        plots = "\n".join(f"![{variant} {t}]({variant}_{t}.png)" for t in res)
        sections.append(f"## Cell `{variant}`: {VARIANTS[variant]}\n\n{text}\n\n"
                        + "\n".join(checks) + "\n\n" + plots)
    print(f"({time.monotonic() - t0:.0f} s)")
    write_readme(out, sections, command, args.preset, check)
    tmp.cleanup()
    return 0


def _check_table(check: dict[str, Any] | None) -> str:
    if not check:
        return ""
    from ident.kit.tables import format_table

    rows = []
    for method, c in check.items():
        for label in ("off", "on"):
            rows.append([method, f"ff {label}",
                         " ".join(f"{v:.3f}" for v in c[f"train_rms_{label}"]),
                         f"{c['base_max_sigma']:.2f}" if label == "on" else "",
                         f"{c['base_median_sigma']:.2f}" if label == "on" else ""])
    return ("\n\n## A recording with feed-forward on identifies as one with it off\n\n"
            "`fourier5` on the same preset (cell `fixture`), once without feed-forward and "
            "once with the identified model's; `ident run --methods wls pc-wls` on each. The "
            "session's `tau{i}` is the measured total motor torque either way (`tau_ff{i}` is "
            "the offset alone, recorded beside it).\n\n"
            + format_table(["method", "recording", "train RMS per joint (N·m)",
                            "max |Δbase| (σ of off)", "median |Δbase| (σ)"], rows,
                           markdown=True))


def write_readme(out: Path, sections: list[str], command: str, preset: str,
                 check: dict[str, Any] | None = None) -> None:
    """``README.md`` of the report (the analysis below the marker is kept when present)."""
    readme = out / "README.md"
    keep = ""
    marker = "<!-- analysis -->"
    if readme.exists():
        old = readme.read_text()
        if marker in old:
            keep = old[old.index(marker):]
    readme.write_text(
        "# The payoff: torque feed-forward on a weld seam (simulated cell)\n\n"
        f"Rebuilt by `{command}` (bench/seam.py; its docstring says what is measured).\n"
        f"Plant preset: `{preset}`. Tool error from the plant's TRUE state through forward "
        "kinematics against the commanded state; vibration: RMS of the true tool "
        f"acceleration above {VIBRATION_HZ:g} Hz; `v/Kp lag alone`: the tool error a "
        "position loop of gain Kp (the drives' `servo_kp_per_s`) leaves at the commanded "
        "velocity, whatever the torque (computed from the commanded state only).\n\n"
        + "\n\n".join(sections) + _check_table(check) + "\n\n" + keep)


if __name__ == "__main__":
    sys.exit(main())
