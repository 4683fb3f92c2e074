"""Model error against the noise-free truth on a six-axis arm that is not the RH06 (UR5).

Usage::

    .venv/bin/pip install --no-deps example-robot-data   # the UR5 URDF (data only)
    .venv/bin/python bench/ident_real_bench.py [--rate 250] [--minutes 1.5] [--quick]

The robot is the UR5 of ``example-robot-data`` (``ur5_joint_limited_robot.urdf``, the
URDF's own inertials). Its simulated plant has effects of this bench's own making, none
of which ``ident`` is told about: rotor inertia, viscous friction, direction-dependent
Coulomb levels, a Stribeck bump (``fs``, ``vs`` per joint), a constant torque offset
(current-sensor bias), standstills inside the excitation (the joints rest twice for
3 s), AR(1)-coloured torque noise (3 % of each joint's torque RMS, correlation time
20 ms), encoder quantisation (2^18 counts per turn) and a jittery logger (stamps
scattered by +-30 % of a period, 0.5 % of the samples lost).

Training: a fifth-order Fourier excitation with rests. Validation kinds, each scored by
``ident.load_model(result).tau`` at the *true* states against the *true* torque (the
model, not a filtered prediction): another Fourier run, and point-to-point moves
(quintic moves between random poses, with rests) that go beyond the excitation's
states. Printed per friction option of ``ident run`` (the default ``auto`` first) and
method: the mean over joints of RMS error / torque RMS, in %, averaged over ``--seeds``
noise realisations (one realisation's OLS figure scatters by several tenths of a
percent); then for each validation kind the default's ratio to the best option.
Goals: default within 1.05x of the best on every case, point-to-point error <= 8 %.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: friction options of ``ident run`` compared (None: the default)
OPTIONS: tuple[str | None, ...] = (None, "sign", "threshold", "tanh", "tanh,offset",
                                   "threshold,offset,stribeck", "tanh,offset,stribeck",
                                   "threshold,offset,asymmetric,stribeck",
                                   "tanh,offset,asymmetric,stribeck")
METHODS = ("ols", "wls")


def _urdf() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("cmeel")
    roots = [Path(sys.prefix) / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}"
             / "site-packages" / "cmeel.prefix"]
    if spec and spec.submodule_search_locations:
        roots += [Path(p).parent / "cmeel.prefix" for p in spec.submodule_search_locations]
    for r in roots:
        p = r / "share/example-robot-data/robots/ur_description/urdf/ur5_joint_limited_robot.urdf"
        if p.is_file():
            return p
    raise SystemExit("bench: no UR5 URDF; run .venv/bin/pip install --no-deps example-robot-data")


class Plant:
    """The UR5 with this bench's effects (see the module docstring)."""

    def __init__(self, urdf: Path) -> None:
        from tests.ident import simdata

        self.sim = simdata.sim_robot(urdf)
        n = self.sim.n
        self.n = n
        self.im = np.array([0.30, 0.30, 0.15, 0.04, 0.04, 0.03])[:n]
        self.fv = np.array([4.0, 4.0, 2.0, 0.6, 0.6, 0.4])[:n]
        self.fc_pos = np.array([5.0, 6.0, 3.0, 1.0, 0.8, 0.6])[:n]
        self.fc_neg = np.array([4.0, 4.5, 2.4, 0.8, 0.7, 0.45])[:n]
        self.fs = np.array([3.0, 3.5, 1.5, 0.5, 0.4, 0.3])[:n]
        self.vs = np.array([0.05, 0.04, 0.08, 0.1, 0.1, 0.12])[:n]
        self.fo = np.array([0.8, -1.2, 0.5, 0.15, -0.1, 0.05])[:n]

    def torque(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        m, data = self.sim.model, self.sim.model.createData()
        tau = np.array([pin.rnea(m, data, q[i], dq[i], ddq[i]) for i in range(q.shape[0])])
        s = np.sign(dq)
        coul = np.where(s > 0, self.fc_pos, 0.0) - np.where(s < 0, self.fc_neg, 0.0)
        strib = self.fs * s * np.exp(-((dq / self.vs) ** 2))
        moving = s != 0
        return tau + self.im * ddq + self.fv * dq + coul + strib + self.fo * moving + \
            self.fo * ~moving  # the offset is there at rest too


def _fourier(plant: Plant, seed: int, fill: float = 0.45) -> Any:
    from tests.ident import simdata

    return simdata.fourier(plant.sim, seed, base_hz=0.1, order=5, fill=fill)


def _point_to_point(plant: Plant, seed: int, duration: float, t: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic moves between random poses (1.5-3 s each) with 0.5 s rests."""
    rng = np.random.default_rng(seed)
    lo, hi = plant.sim.model.lowerPositionLimit, plant.sim.model.upperPositionLimit
    mid, half = (lo + hi) / 2, np.minimum((hi - lo) / 2, math.pi)
    q = np.empty((t.size, plant.n))
    dq, ddq = np.zeros_like(q), np.zeros_like(q)
    pose = mid + rng.uniform(-0.5, 0.5, plant.n) * half
    t0 = 0.0
    while t0 < duration:
        move = rng.uniform(1.5, 3.0)
        target = mid + rng.uniform(-0.6, 0.6, plant.n) * half
        sel = (t >= t0) & (t < t0 + move)
        s = (t[sel] - t0) / move
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        db = (30 * s**2 - 60 * s**3 + 30 * s**4) / move
        ddb = (60 * s - 180 * s**2 + 120 * s**3) / move**2
        d = target - pose
        q[sel] = pose + np.outer(b, d)
        dq[sel], ddq[sel] = np.outer(db, d), np.outer(ddb, d)
        rest = (t >= t0 + move) & (t < t0 + move + 0.5)
        q[rest] = target
        pose, t0 = target, t0 + move + 0.5
    return q, dq, ddq


def logger_times(n: int, rate: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(t, keep)``: the jittery logger's read times (s) and which reads survive."""
    rng = np.random.default_rng(seed + 100)
    period = 1.0 / rate
    t = np.arange(n) * period + rng.uniform(-0.3, 0.3, n) * period
    t[0] = 0.0
    keep = rng.random(n) >= 0.005
    keep[0] = keep[-1] = True
    return t, keep


def _session(path: Path, plant: Plant, q: np.ndarray, tau: np.ndarray, t: np.ndarray,
             keep: np.ndarray, rate: float, seed: int, traj: Any = None) -> None:
    """Write what the logger records at its read times ``t``: quantised q, coloured noise,
    the reads it lost left out."""
    import pandas as pd

    from ident.session.files import write_session

    rng = np.random.default_rng(seed + 200)
    period = 1.0 / rate
    noise = np.empty_like(tau)
    a = math.exp(-period / 0.02)
    e = rng.normal(size=tau.shape) * math.sqrt(1 - a * a)
    acc = np.zeros(plant.n)
    for k in range(tau.shape[0]):
        acc = a * acc + e[k]
        noise[k] = acc
    tau_m = tau + 0.03 * noise * np.sqrt(np.mean(tau**2, axis=0))
    count = 2 * math.pi / 2**18
    q_m = np.round(q / count) * count
    cols: dict[str, Any] = {"t": t[keep]}
    cols.update({f"q{i + 1}": q_m[keep, i] for i in range(plant.n)})
    cols.update({f"tau{i + 1}": tau_m[keep, i] for i in range(plant.n)})
    cols["cycle"] = np.flatnonzero(keep).astype(np.int64)
    cols["valid"] = np.ones(int(keep.sum()), dtype=bool)
    meta: dict[str, Any] = {"format": "dynid.session/1", "robot": {"name": "ur5"},
                            "joints": [{"name": nm} for nm in plant.sim.joint_names],
                            "source": "bench/ident_real_bench.py", "rate_hz": rate}
    if traj is not None:
        meta["trajectory"] = {"kind": "fourier", "order": 5,
                              "base_frequency_hz": traj.w / (2 * math.pi)}
    write_session(path, pd.DataFrame(cols), meta)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--minutes", type=float, default=1.5, help="training length")
    ap.add_argument("--seeds", type=int, default=3,
                    help="noise realisations (logger jitter, losses, torque noise) averaged")
    ap.add_argument("--quick", action="store_true", help="the default and two options only")
    args = ap.parse_args()
    import ident
    from ident.estimators.friction_auto import parse_friction_spec
    from ident.pipeline import run
    from tests.ident import simdata

    urdf = _urdf()
    plant = Plant(urdf)
    rate = args.rate
    dur = 60.0 * args.minutes
    excite = _fourier(plant, 21)
    rests = [(0.3 * dur, 3.0), (0.7 * dur, 3.0)]
    tv = np.arange(round(40.0 * rate)) / rate
    checks: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
    qf, dqf, ddqf = _fourier(plant, 33).sample(tv)
    checks["fourier"] = (qf, dqf, ddqf, plant.torque(qf, dqf, ddqf))
    qp, dqp, ddqp = _point_to_point(plant, 44, 40.0, tv)
    checks["point-to-point"] = (qp, dqp, ddqp, plant.torque(qp, dqp, ddqp))
    options = (*OPTIONS[:1], "threshold", "tanh,offset,stribeck") if args.quick else OPTIONS
    seeds = list(range(1, max(1, args.seeds) + 1))
    print(f"ident real bench: UR5 ({urdf.name}), {rate:g} Hz, {dur:g} s Fourier excitation "
          f"with two 3 s rests; {len(seeds)} noise realisations")
    print("model error at the true states, mean over joints of RMS error / torque RMS (%), "
          "mean over the realisations")
    # (option, method, kind) -> per seed (n,) relative errors
    rel: dict[tuple[str, str, str], list[np.ndarray]] = {}
    secs: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="ident_real_") as tmp:
        d = Path(tmp)
        for seed in seeds:
            t, keep = logger_times(round(dur * rate), rate, seed)
            q, dq, ddq = simdata.with_rests(t, excite, rests)
            train = d / f"train{seed}.parquet"
            _session(train, plant, q, plant.torque(q, dq, ddq), t, keep, rate, seed, excite)
            for i, opt in enumerate(options):
                name = opt or "auto (default)"
                t0 = time.perf_counter()
                out = d / f"o_{seed}_{i}"
                run(train, robot_urdf=urdf, out_dir=out, methods=METHODS, progress=False,
                    plots=False, friction=parse_friction_spec(opt or "auto"))
                secs[name] = secs.get(name, 0.0) + (time.perf_counter() - t0) / len(seeds)
                for m in METHODS:
                    model = ident.load_model(out / "result.json", m, urdf=urdf)
                    for kind, (qq, dd, aa, tt) in checks.items():
                        err = np.sqrt(np.mean((model.tau(qq, dd, aa) - tt) ** 2, axis=0))
                        rel.setdefault((name, m, kind), []).append(
                            err / np.sqrt(np.mean(tt**2, axis=0)))
    table = {key: float(100 * np.mean(v)) for key, v in rel.items()}
    spread = {key: float(100 * np.std([np.mean(x) for x in v])) for key, v in rel.items()}
    print(f"{'friction':<38} {'method':<6} {'fourier %':>9} {'p2p %':>7} {'run s':>6}")
    for opt in options:
        name = opt or "auto (default)"
        for m in METHODS:
            print(f"{name:<38} {m:<6} {table[(name, m, 'fourier')]:9.2f} "
                  f"{table[(name, m, 'point-to-point')]:7.2f} {secs[name]:6.1f}")
    print()
    names = [opt or "auto (default)" for opt in options]
    for m in METHODS:
        for kind in ("fourier", "point-to-point"):
            best = min(names, key=lambda nm: table[(nm, m, kind)])
            dflt = table[("auto (default)", m, kind)]
            print(f"{m} {kind}: default {dflt:.2f} % (+-{spread[('auto (default)', m, kind)]:.2f}"
                  f" over the realisations), best {table[(best, m, kind)]:.2f} % ({best}), "
                  f"ratio {dflt / table[(best, m, kind)]:.3f} (goal <= 1.05)")
    per_joint = np.mean(rel[("auto (default)", "wls", "point-to-point")], axis=0)
    print("default wls point-to-point per joint (%): "
          + " ".join(f"{100 * x:.2f}" for x in per_joint) + " (goal: mean <= 8 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
