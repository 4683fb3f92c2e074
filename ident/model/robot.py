"""The robot model used by the identification: a URDF reduced to the identified joints.

:func:`load_robot` parses a URDF with pinocchio and keeps only the joints being
identified; every other movable joint (a gripper, a joint you do not excite) is
locked with :func:`pinocchio.buildReducedModel` at a fixed position, so its link
is merged rigidly into its parent's inertia.

Joint rules (documented choice):

* identified joints must be 1-dof revolute or prismatic (``nq == nv == 1``,
  aligned or unaligned axis) with finite position limits and a positive
  velocity limit: the cell never moves a joint it has no limits for;
* ``continuous`` joints (``nq == 2`` in pinocchio) cannot be identified
  (give them ``type="revolute"`` with limits in the URDF), but they can be
  locked: ``locked_q`` then gives their angle;
* identified joints must be listed in the model's kinematic order, so that
  column ``j`` of every ``(N, n)`` array means the same joint everywhere.

The :class:`RobotModel` is immutable and holds no work space: callers create
their own ``pinocchio.Data`` (``robot.model.createData()``).
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio

from dynid_fixtures import cell_dir
from ident.errors import ModelError

log = logging.getLogger(__name__)

DEFAULT_URDF: Path = cell_dir() / "rh06.urdf"

#: Frame names preferred as the tool centre point, in order of preference.
TCP_NAMES: tuple[str, ...] = ("tcp", "tool0", "flange")


@dataclass(frozen=True)
class RobotModel:
    """An immutable robot model reduced to the identified joints.

    Attributes:
        name: robot name from the URDF ``<robot name=...>``.
        urdf_path: absolute path of the URDF file.
        urdf_sha256: hex SHA-256 of the URDF file's bytes.
        model: pinocchio model with only the identified joints (``nq == nv == n``).
        joint_names: identified joints, in model (kinematic) order.
        q_min, q_max: ``(n,)`` position limits (rad, or m for prismatic joints).
        dq_max: ``(n,)`` velocity limits (rad/s or m/s), from the URDF.
        tcp_frame: name of the tool frame (``tcp``/``tool0``/``flange`` if present,
            else the last body frame of the chain).
        locked: the locked joints and the position each is locked at.
    """

    name: str
    urdf_path: Path
    urdf_sha256: str
    model: pinocchio.Model
    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    tcp_frame: str
    locked: tuple[tuple[str, float], ...] = ()

    @property
    def n(self) -> int:
        """Number of identified joints."""
        return len(self.joint_names)


def _readonly(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _parse(path: Path) -> pinocchio.Model:
    if not path.is_file():
        raise ModelError(f"{path}: URDF file not found.")
    try:
        return pinocchio.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError, OSError) as exc:  # pinocchio raises ValueError/RuntimeError
        raise ModelError(f"{path}: cannot parse the URDF ({exc}).") from exc


def _joint_kind(jm: pinocchio.JointModel) -> str:
    """'1dof', 'continuous' or 'other' for a pinocchio joint model."""
    if jm.nq == 1 and jm.nv == 1:
        return "1dof"
    if jm.nq == 2 and jm.nv == 1:
        return "continuous"
    return "other"


def _reference_configuration(
    full: pinocchio.Model, path: Path, locked_ids: list[int], locked_q: Mapping[str, float]
) -> tuple[np.ndarray, list[tuple[str, float]]]:
    """Configuration of the full model used to lock ``locked_ids``; default 0 clipped to limits."""
    q_ref = np.array(pinocchio.neutral(full), dtype=float)
    used: list[tuple[str, float]] = []
    for jid in locked_ids:
        jname = full.names[jid]
        jm = full.joints[jid]
        kind = _joint_kind(jm)
        iq = jm.idx_q
        if kind == "1dof":
            lo, hi = full.lowerPositionLimit[iq], full.upperPositionLimit[iq]
            value = float(locked_q.get(jname, 0.0))
            if not np.isfinite(value):
                raise ModelError(f"{path}: locked position of joint {jname!r} is not finite.")
            if jname not in locked_q and np.isfinite(lo) and np.isfinite(hi) and lo <= hi:
                value = float(np.clip(value, lo, hi))
            q_ref[iq] = value
            used.append((jname, value))
        elif kind == "continuous":
            angle = float(locked_q.get(jname, 0.0))
            q_ref[iq : iq + 2] = (np.cos(angle), np.sin(angle))
            used.append((jname, angle))
        elif jname in locked_q:
            raise ModelError(
                f"{path}: joint {jname!r} has {jm.nq} position coordinates and cannot be "
                "locked at a single value."
            )
    return q_ref, used


def _tcp_frame(model: pinocchio.Model) -> str:
    names = [f.name for f in model.frames]
    for cand in TCP_NAMES:
        if cand in names:
            return cand
    bodies = [f.name for f in model.frames if f.type == pinocchio.FrameType.BODY]
    return bodies[-1] if bodies else names[-1]


def load_robot(
    urdf: str | Path | None = None,
    joints: Sequence[str] | None = None,
    locked_q: Mapping[str, float] | None = None,
) -> RobotModel:
    """Load a URDF and reduce it to the identified joints.

    Args:
        urdf: path of the URDF file (default :data:`DEFAULT_URDF`).
        joints: names of the joints to identify, in kinematic order (default:
            every movable joint of the URDF).
        locked_q: position (rad or m) of joints that are locked; joints not given
            are locked at 0 clipped into their limits.

    Raises:
        ModelError: missing or unparsable file, unknown joint name, a joint that is
            not 1-dof revolute/prismatic, joints out of kinematic order, missing
            limits, or a ``locked_q`` entry that names an identified/unknown joint.
    """
    path = Path(urdf if urdf is not None else DEFAULT_URDF).expanduser().resolve()
    full = _parse(path)
    try:
        sha = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the URDF ({exc.strerror}).") from exc
    movable = [full.names[i] for i in range(1, full.njoints)]
    if not movable:
        raise ModelError(f"{path}: the URDF has no movable joint.")
    wanted = list(movable if joints is None else joints)
    if not wanted:
        raise ModelError(f"{path}: the list of joints to identify is empty.")
    if len(set(wanted)) != len(wanted):
        raise ModelError(f"{path}: a joint is listed twice in {wanted}.")
    unknown = [j for j in wanted if j not in movable]
    if unknown:
        raise ModelError(
            f"{path}: unknown joint(s) {unknown}; the URDF's movable joints are {movable}."
        )
    ids = [full.getJointId(j) for j in wanted]
    if ids != sorted(ids):
        order = [j for j in movable if j in wanted]
        raise ModelError(f"{path}: list the joints in kinematic order {order}, not {wanted}.")
    for jname, jid in zip(wanted, ids, strict=True):
        kind = _joint_kind(full.joints[jid])
        if kind == "continuous":
            raise ModelError(
                f"{path}: joint {jname!r} is continuous (no position limits); declare it "
                "revolute with limits to identify it, or lock it."
            )
        if kind != "1dof":
            raise ModelError(
                f"{path}: joint {jname!r} ({full.joints[jid].shortname()}) is not a 1-dof "
                "revolute or prismatic joint."
            )
    locked_q = dict(locked_q or {})
    bad = [j for j in locked_q if j not in movable or j in wanted]
    if bad:
        raise ModelError(
            f"{path}: locked_q names {bad}, which are not locked joints of this URDF."
        )
    locked_ids = [i for i in range(1, full.njoints) if i not in ids]
    q_ref, used = _reference_configuration(full, path, locked_ids, locked_q)
    model = pinocchio.buildReducedModel(full, locked_ids, q_ref) if locked_ids else full
    model.name = full.name
    if model.nq != len(wanted) or model.nv != len(wanted):
        raise ModelError(f"{path}: reduced model has nq={model.nq}, expected {len(wanted)}.")
    q_min = np.asarray(model.lowerPositionLimit, dtype=float)
    q_max = np.asarray(model.upperPositionLimit, dtype=float)
    dq_max = np.asarray(model.velocityLimit, dtype=float)
    for j, jname in enumerate(wanted):
        if not (np.isfinite(q_min[j]) and np.isfinite(q_max[j]) and q_min[j] < q_max[j]):
            raise ModelError(
                f"{path}: joint {jname!r} has no valid position limits "
                f"(lower={q_min[j]}, upper={q_max[j]})."
            )
        if not (np.isfinite(dq_max[j]) and dq_max[j] > 0):
            raise ModelError(f"{path}: joint {jname!r} has no positive velocity limit.")
    log.debug("loaded %s: joints %s, locked %s", path, wanted, used)
    return RobotModel(
        name=str(full.name),
        urdf_path=path,
        urdf_sha256=sha,
        model=model,
        joint_names=tuple(wanted),
        q_min=_readonly(q_min),
        q_max=_readonly(q_max),
        dq_max=_readonly(dq_max),
        tcp_frame=_tcp_frame(model),
        locked=tuple(used),
    )

