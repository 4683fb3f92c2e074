"""Errors raised by ``drivers``; all derive from :class:`ident.errors.DynidError`.

Every :class:`DriveError` carries the CANopen ``node_id`` it concerns (``None`` when it
concerns the bus or the whole cell). Errors coming from python-can or canopen are
re-raised as one of these with ``raise ... from exc`` so the original cause is kept.
"""

from __future__ import annotations

from ident.errors import DynidError, InputError

__all__ = [
    "BusError",
    "BusErrorPassive",
    "BusOff",
    "BusSilent",
    "ConfigurationError",
    "DriveError",
    "DriveFaulted",
    "EmergencyReceived",
    "FollowingError",
    "HeartbeatLost",
    "IdentityMismatch",
    "MasterStalled",
    "SdoError",
    "StateTransitionTimeout",
    "StopRequested",
    "UnsafeSetpoint",
]


class DriveError(DynidError):
    """Root of the drive and bus errors.

    :param message: one sentence describing the problem.
    :param node_id: CANopen node id of the drive concerned, ``None`` for the bus or cell.
    """

    def __init__(self, message: str, *, node_id: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.node_id = node_id


class BusError(DriveError):
    """The CAN bus cannot be opened, or a frame cannot be sent on it."""


class BusOff(BusError):
    """The CAN controller went bus-off (too many transmit errors): nothing is sent any more.

    ``source`` says how it was seen: ``"error frame"`` or ``"bus state"``.
    """

    def __init__(self, message: str, *, node_id: int | None = None, source: str = "") -> None:
        super().__init__(message, node_id=node_id)
        self.source = source


class BusErrorPassive(BusError):
    """The CAN controller is error-passive: its error counters passed 127 (wiring, bitrate,
    termination), so frames are being lost or repeated."""

    def __init__(self, message: str, *, node_id: int | None = None, source: str = "") -> None:
        super().__init__(message, node_id=node_id)
        self.source = source


class BusSilent(BusError):
    """A drive (or every drive) did not answer at start-up; ``heard`` names what the bus
    carried meanwhile (node ids heard, frame and error-frame counts)."""

    def __init__(self, message: str, *, node_id: int | None = None, heard: str = "") -> None:
        super().__init__(message, node_id=node_id)
        self.heard = heard


class MasterStalled(DriveError):
    """The master's own loop was silent longer than the drives tolerate (their consumer
    heartbeat time or RPDO deadline): they have stopped on their own, and the master must
    not resume (an enable-operation command would take a drive out of QUICK STOP ACTIVE
    toward a setpoint it no longer is near)."""

    def __init__(self, message: str, *, node_id: int | None = None,
                 silent_s: float = 0.0) -> None:
        super().__init__(message, node_id=node_id)
        self.silent_s = silent_s


class SdoError(DriveError):
    """An SDO transfer failed: aborted by the drive (``abort_code`` kept) or unanswered.

    ``abort_code`` is the CiA 301 abort code (``None`` when the drive did not answer);
    ``explanation`` is canopen's text for it.
    """

    def __init__(
        self,
        message: str,
        *,
        node_id: int | None = None,
        abort_code: int | None = None,
        explanation: str = "",
        index: int | None = None,
        subindex: int | None = None,
    ) -> None:
        super().__init__(message, node_id=node_id)
        self.abort_code = abort_code
        self.explanation = explanation
        self.index = index
        self.subindex = subindex


class HeartbeatLost(DriveError):
    """A drive's heartbeat has been silent for longer than ``timeout_s``."""

    def __init__(self, message: str, *, node_id: int | None = None, timeout_s: float = 0.0) -> None:
        super().__init__(message, node_id=node_id)
        self.timeout_s = timeout_s


class EmergencyReceived(DriveError):
    """A drive sent an EMCY frame (CiA 301 error code, error register, vendor bytes).

    ``explanation`` comes from :mod:`drivers.drive.emcy` (the CiA 301/402 code table).
    """

    def __init__(
        self,
        message: str,
        *,
        node_id: int | None = None,
        code: int = 0,
        register: int = 0,
        data: bytes = b"",
        explanation: str = "",
    ) -> None:
        super().__init__(message, node_id=node_id)
        self.code = code
        self.register = register
        self.data = data
        self.explanation = explanation


class DriveFaulted(DriveError):
    """A drive's statusword shows the CiA 402 FAULT (or FAULT REACTION ACTIVE) state."""

    def __init__(self, message: str, *, node_id: int | None = None, statusword: int = 0) -> None:
        super().__init__(message, node_id=node_id)
        self.statusword = statusword


class FollowingError(DriveError):
    """``|q_cmd - q|`` beyond the joint's limit, or statusword bit 13 set in CSP mode."""

    def __init__(
        self, message: str, *, node_id: int | None = None, error_rad: float = float("nan")
    ) -> None:
        super().__init__(message, node_id=node_id)
        self.error_rad = error_rad


class TorqueClipped(DriveError):
    """A drive's current or torque reading sat at its clipping limit (0x6072 / 0x6073 or
    the INTEGER16 range) for a stretch of cycles: the torques would be false."""

    def __init__(self, message: str, *, node_id: int | None = None, cycles: int = 0) -> None:
        super().__init__(message, node_id=node_id)
        self.cycles = cycles


class StateTransitionTimeout(DriveError):
    """A CiA 402 state (or operation mode) was not reached in time.

    ``wanted`` and ``seen`` are the names of the state wanted and of the last state seen
    (``"no answer"`` when the drive never reported one).
    """

    def __init__(
        self, message: str, *, node_id: int | None = None, wanted: str = "", seen: str = ""
    ) -> None:
        super().__init__(message, node_id=node_id)
        self.wanted = wanted
        self.seen = seen


class UnsafeSetpoint(DriveError):
    """The setpoint guard refused a setpoint; nothing was sent."""

    def __init__(
        self, message: str, *, node_id: int | None = None, joint: int | None = None
    ) -> None:
        super().__init__(message, node_id=node_id)
        self.joint = joint


class ConfigurationError(DriveError, InputError):
    """A drive lacks a needed object, an EDS is invalid, or rated values disagree with config."""


class IdentityMismatch(ConfigurationError):
    """A drive's identity (0x1000 / 0x1018) differs from what the configuration, its DCF
    or its EDS expects: a swapped node id or the wrong EDS. Refused before enabling."""


class StopRequested(DriveError):
    """The run was stopped on request (Ctrl-C or
    :meth:`drivers.cell.drive_cell.DriveCell.request_stop`)."""
