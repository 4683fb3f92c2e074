"""Synthetic sessions for the ``ident`` tests.

Torque comes from pinocchio's ``rnea`` plus this module's own rotor-inertia and
friction terms (``Im·ddq + fc·sign(dq) + fv·dq``), on a finite Fourier trajectory,
never from ``ident.model.regressor``: the tests check ``ident`` against an independent oracle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[2]
URDF = ROOT / "fixtures" / "rh06" / "rh06.urdf"

IM = np.array([0.30, 0.30, 0.15, 0.05, 0.04, 0.02])
FC = np.array([6.0, 6.0, 3.0, 1.0, 0.8, 0.5])
FV = np.array([5.0, 5.0, 2.5, 0.8, 0.6, 0.4])


@dataclass(frozen=True)
class SimRobot:
    """A pinocchio model reduced to ``joints`` plus the sim's rotor and friction values (n,)."""

    model: Any
    joint_names: tuple[str, ...]
    im: np.ndarray
    fc: np.ndarray
    fv: np.ndarray

    @property
    def n(self) -> int:
        return len(self.joint_names)


def sim_robot(urdf: Path = URDF, joints: list[str] | None = None) -> SimRobot:
    full = pin.buildModelFromUrdf(str(urdf))
    names = [full.names[i] for i in range(1, full.njoints)]
    keep = names if joints is None else list(joints)
    lock = [full.getJointId(nm) for nm in names if nm not in keep]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    n = model.nq
    return SimRobot(model, tuple(keep), IM[:n].copy(), FC[:n].copy(), FV[:n].copy())


@dataclass(frozen=True)
class Fourier:
    """``dq = Σ a_k cos(k w t) + b_k sin(k w t)``; ``q = q0 + ∫dq``; a, b: (K, n)."""

    w: float
    q0: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = np.arange(1, self.a.shape[0] + 1)
        ph = np.outer(t, k * self.w)  # (N, K)
        c, s = np.cos(ph), np.sin(ph)
        kw = k * self.w
        q = self.q0 + s @ (self.a / kw[:, None]) - c @ (self.b / kw[:, None])
        dq = c @ self.a + s @ self.b
        ddq = -s @ (self.a * kw[:, None]) + c @ (self.b * kw[:, None])
        return q, dq, ddq


def fourier(
    robot: SimRobot, seed: int, *, base_hz: float = 0.1, order: int = 5, fill: float = 0.35
) -> Fourier:
    """Random Fourier trajectory filling ``fill`` of each joint's half range, inside ``dq_max``."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    vmax = robot.model.velocityLimit
    q0 = (lo + hi) / 2.0
    half = np.minimum((hi - lo) / 2.0, math.pi)
    w = 2 * math.pi * base_hz
    a = rng.normal(size=(order, robot.n)) / np.arange(1, order + 1)[:, None]
    b = rng.normal(size=(order, robot.n)) / np.arange(1, order + 1)[:, None]
    traj = Fourier(w, q0, a, b)
    tt = np.linspace(0, 1 / base_hz, 2000)
    q, dq, _ = traj.sample(tt)
    dev = np.max(np.abs(q - q0), axis=0)
    scale = np.minimum(fill * half / dev, 0.5 * vmax / np.max(np.abs(dq), axis=0))
    return Fourier(w, q0, a * scale, b * scale)


def with_rests(t: np.ndarray, traj: Fourier, rests: list[tuple[float, float]],
               ramp: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, dq, ddq)`` of ``traj`` at times ``t (N,)`` s on a clock that slows smoothly to
    a stop for each ``(start, length)`` rest (s) and picks up again (cosine ramps of
    ``ramp`` s): the joints come to rest and start again without a velocity step."""
    r = np.ones_like(t)
    dr = np.zeros_like(t)
    for start, length in rests:
        down = (t >= start - ramp) & (t < start)
        x = (t[down] - (start - ramp)) / ramp
        r[down] = np.minimum(r[down], 0.5 * (1 + np.cos(np.pi * x)))
        dr[down] = -0.5 * np.pi / ramp * np.sin(np.pi * x)
        r[(t >= start) & (t < start + length)] = 0.0
        up = (t >= start + length) & (t < start + length + ramp)
        x = (t[up] - (start + length)) / ramp
        r[up] = 0.5 * (1 - np.cos(np.pi * x))
        dr[up] = 0.5 * np.pi / ramp * np.sin(np.pi * x)
    # the warped clock tt(t) = integral of r, fine enough for the sample times
    fine = np.linspace(t[0], t[-1], 20 * t.size)
    rf = np.interp(fine, t, r)
    ttf = np.concatenate([[0.0], np.cumsum(0.5 * (rf[1:] + rf[:-1]) * np.diff(fine))])
    tt = np.interp(t, fine, ttf)
    q, dqs, ddqs = traj.sample(tt)
    dq = dqs * r[:, None]
    ddq = ddqs * (r**2)[:, None] + dqs * dr[:, None]
    return q, dq, ddq


def torque(robot: SimRobot, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """Joint torque (N, n): rnea + Im·ddq + fc·sign(dq) + fv·dq."""
    data = robot.model.createData()
    tau = np.empty_like(q)
    for i in range(q.shape[0]):
        tau[i] = pin.rnea(robot.model, data, q[i], dq[i], ddq[i])
    return tau + robot.im * ddq + robot.fc * np.sign(dq) + robot.fv * dq


def sample_indices(
    duration: float, rate_hz: float, *, jitter: float = 0.0, drop: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, k)``: sample times from 0 (nominal period, ± ``jitter`` of a period, ``drop``
    fraction lost) and the nominal index ``k`` of each kept sample."""
    rng = np.random.default_rng(seed + 1000)
    period = 1.0 / rate_hz
    n = round(duration * rate_hz)
    t = np.arange(n) * period
    if jitter:
        t = t + rng.uniform(-jitter, jitter, n) * period
        t[0] = 0.0
    keep = np.ones(n, dtype=bool)
    if drop:
        keep = rng.random(n) >= drop
        keep[0] = keep[-1] = True
    return t[keep] - t[0], np.flatnonzero(keep)


def sample_times(
    duration: float, rate_hz: float, *, jitter: float = 0.0, drop: float = 0.0, seed: int = 0
) -> np.ndarray:
    """Sample times only (see :func:`sample_indices`)."""
    return sample_indices(duration, rate_hz, jitter=jitter, drop=drop, seed=seed)[0]


def make_frame(
    robot: SimRobot,
    traj: Fourier,
    t: np.ndarray,
    *,
    noise: float = 0.0,
    seed: int = 0,
    with_dq: bool = False,
    index: np.ndarray | None = None,
) -> tuple[pd.DataFrame, np.ndarray]:
    """Session columns for the trajectory at times ``t``; also the exact torque (N, n).

    ``noise``: white torque noise, fraction of each joint's torque std; sample ``i`` gets
    the draw of nominal index ``index[i]`` (default ``i``), so sessions that differ only
    in jitter and lost samples share their noise.
    """
    q, dq, ddq = traj.sample(t)
    tau = torque(robot, q, dq, ddq)
    rng = np.random.default_rng(seed + 2000)
    k = np.arange(len(t)) if index is None else np.asarray(index)
    draws = rng.normal(size=(int(k.max()) + 1 if k.size else 0, robot.n))[k]
    tau_meas = tau + noise * draws * np.std(tau, axis=0)
    cols: dict[str, Any] = {"t": t}
    for i in range(robot.n):
        cols[f"q{i + 1}"] = q[:, i]
    for i in range(robot.n):
        cols[f"tau{i + 1}"] = tau_meas[:, i]
    if with_dq:
        for i in range(robot.n):
            cols[f"dq{i + 1}"] = dq[:, i]
    cols["valid"] = np.ones(len(t), dtype=bool)
    return pd.DataFrame(cols), tau


def meta_for(
    robot: SimRobot, traj: Fourier | None = None, rate_hz: float | None = None
) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "format": "dynid.session/1",
        "robot": {"name": "rh06"},
        "joints": [{"name": nm} for nm in robot.joint_names],
        "source": "tests.ident.simdata",
    }
    if rate_hz:
        meta["rate_hz"] = rate_hz
    if traj is not None:
        meta["trajectory"] = {
            "kind": "fourier",
            "order": traj.a.shape[0],
            "base_frequency_hz": traj.w / (2 * math.pi),
        }
    return meta


def write(
    path: Path,
    robot: SimRobot,
    seed: int,
    *,
    duration: float = 20.0,
    rate_hz: float = 200.0,
    jitter: float = 0.0,
    drop: float = 0.0,
    noise: float = 0.0,
    with_dq: bool = False,
    traj: Fourier | None = None,
    meta: dict[str, Any] | None = None,
    noise_seed: int | None = None,
) -> tuple[Path, Fourier]:
    """Write a contract-valid simulated session; return its path and trajectory.

    ``seed`` draws the trajectory (unless given), jitter and losses; ``noise_seed``
    (default ``seed``) the torque noise.
    """
    from ident.session.files import write_session

    traj = traj or fourier(robot, seed)
    t, k = sample_indices(duration, rate_hz, jitter=jitter, drop=drop, seed=seed)
    frame, _ = make_frame(robot, traj, t, noise=noise, with_dq=with_dq, index=k,
                          seed=seed if noise_seed is None else noise_seed)
    write_session(path, frame, meta or meta_for(robot, traj, rate_hz))
    return path, traj


def write_raw(path: Path, frame: pd.DataFrame, metadata: dict[bytes, bytes] | None) -> Path:
    """Write a Parquet file as given (possibly contract-breaking), bypassing validation."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata(metadata or {})
    pq.write_table(table, path)
    return path


def with_gripper(tmp: Path) -> Path:
    """The RH06 URDF with an extra actuated ``gripper`` joint on the flange."""
    text = URDF.read_text()
    extra = (
        '  <joint name="gripper" type="revolute">\n'
        '    <parent link="link6"/><child link="gripper_link"/>\n'
        '    <origin xyz="0 0 -0.12" rpy="0 0 0"/><axis xyz="1 0 0"/>\n'
        '    <limit lower="-0.5" upper="0.5" velocity="1.0" effort="10"/>\n'
        "  </joint>\n"
        '  <link name="gripper_link">\n'
        '    <inertial><origin xyz="0.03 0.01 -0.05"/><mass value="1.5"/>'
        '<inertia ixx="0.004" iyy="0.005" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>\n'
        "  </link>\n"
    )
    out = tmp / "rh06_gripper.urdf"
    out.write_text(text.replace("</robot>", extra + "</robot>"))
    return out
