"""What ends a run, checked on every sample the SYNC loop hands out.

:func:`check_sample`: a drive in FAULT (named with the EMCY that came before, if any), a
fault or stop reported meanwhile by the notifier side, a drive that left OPERATION ENABLED,
one silent for too many cycles, a following error (:func:`following_error`).
:func:`check_clipping`: a current / torque reading at its clipping limit for too many
cycles in a row. Each raises the
matching :class:`~drivers.errors.DriveError`; the loop (:mod:`drivers.cycle.loop`) then
stops every drive (:mod:`drivers.cell.stopping`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from drivers.cycle.sample import CycleSample
from drivers.drive.cia402 import Cia402Drive
from drivers.drive.states import SW_FOLLOWING_ERROR, State, state_from_statusword
from drivers.errors import (
    DriveError,
    DriveFaulted,
    EmergencyReceived,
    FollowingError,
    TorqueClipped,
)
from drivers.spec import JointSpec

__all__ = ["check_clipping", "check_sample", "drive_faulted", "following_error"]


def check_sample(
    drives: Sequence[Cia402Drive],
    s: CycleSample,
    prev_cmd: np.ndarray | None,
    missing: np.ndarray,
    *,
    max_missing: int,
    emcy_of: Callable[[int], EmergencyReceived | None],
    raise_pending: Callable[[], None],
) -> None:
    """After sample ``s`` was handed out: FAULT, pending faults, following error.

    ``prev_cmd``: the setpoint of the cycle before ((n,) rad, None at the first);
    ``missing``: per drive, consecutive cycles without its TPDO; ``emcy_of(node_id)``:
    the EMCY error that drive sent, if any; ``raise_pending`` raises what the notifier
    side reported (a fault, a stop request).
    """
    for i, d in enumerate(drives):
        if np.isnan(s.q[i]):
            continue
        fault = drive_faulted(d, int(s.status[i]), emcy_of(d.node_id))
        if fault is not None:
            raise fault from fault.__cause__
    raise_pending()
    for i, d in enumerate(drives):
        state = state_from_statusword(int(s.status[i]))
        if not np.isnan(s.q[i]) and state != State.OPERATION_ENABLED:
            raise DriveError(f"drive {d.node_id} ({d.joint.name}) left OPERATION_ENABLED "
                             f"(statusword 0x{int(s.status[i]):04X}: {state.name})",
                             node_id=d.node_id)
    for i, d in enumerate(drives):
        if np.isnan(s.q[i]):
            if missing[i] >= max_missing:
                raise DriveError(f"drive {d.node_id} ({d.joint.name}) sent no TPDO for "
                                 f"{missing[i]} cycles", node_id=d.node_id)
            continue
        prev = None if prev_cmd is None else float(prev_cmd[i])
        err = following_error(d.joint, float(s.q[i]), float(s.q_cmd[i]), prev,
                              int(s.status[i]))
        if err is not None:
            raise err


def drive_faulted(d: Cia402Drive, statusword: int,
                  emcy: EmergencyReceived | None) -> DriveFaulted | None:
    """The :class:`DriveFaulted` for drive ``d`` if ``statusword`` shows FAULT (or FAULT
    REACTION ACTIVE), naming the EMCY ``emcy`` it sent before (then its ``__cause__``)."""
    state = state_from_statusword(statusword)
    if state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        return None
    why = f" after EMCY 0x{emcy.code:04X} ({emcy.explanation})" if emcy else ""
    err = DriveFaulted(f"drive {d.node_id} ({d.joint.name}) is in {state.name}{why}",
                       node_id=d.node_id, statusword=statusword)
    err.__cause__ = emcy
    return err


def following_error(
    joint: JointSpec, q: float, q_cmd: float, q_cmd_prev: float | None, statusword: int
) -> FollowingError | None:
    """The following error of one cycle of ``joint``'s drive, if any (rad, joint side).

    ``|q - q_cmd|`` is taken against the nearer of this and the previous cycle's command
    (drives differ in whether they sample before or after applying the new target);
    statusword bit 13 (CSP following error) counts too.
    """
    err = abs(q - q_cmd)
    if q_cmd_prev is not None:
        err = min(err, abs(q - q_cmd_prev))
    name, nid = joint.name, joint.node_id
    if err > joint.following_error_rad:
        return FollowingError(
            f"joint {name} (drive {nid}) is {err:.4g} rad from its setpoint, beyond "
            f"{joint.following_error_rad:g} rad",
            node_id=nid, error_rad=err,
        )
    if statusword & SW_FOLLOWING_ERROR:
        return FollowingError(
            f"drive {nid} ({name}) reports a following error (statusword bit 13)",
            node_id=nid, error_rad=err,
        )
    return None


def check_clipping(drives: Sequence[Cia402Drive], clipping: np.ndarray,
                   max_clipped: int) -> None:
    """:raises TorqueClipped: a drive's reading sat at its clipping limit for more than
    ``max_clipped`` consecutive cycles (``clipping``: per drive, the count so far)."""
    for i, d in enumerate(drives):
        if clipping[i] > max_clipped:
            what = "torque" if d.layout and d.layout.torque_source == "torque" else "current"
            raise TorqueClipped(
                f"drive {d.node_id} ({d.joint.name}): its {what} reading sat at the "
                f"clipping limit ({d.clip_raw / 10:g} % of rated) for {clipping[i]} "
                "cycles; the torques would be false",
                node_id=d.node_id, cycles=int(clipping[i]))
