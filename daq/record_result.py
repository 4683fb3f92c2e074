"""How a recording ended: the session's ``stop_reason`` names (:data:`STOP_REASONS`), the
one for an exception (:func:`stop_reason_for`), :class:`RecordResult` with its one
sentence for stderr, and :func:`raise_for` for callers that want an exception.
``daq.recorder`` re-exports all of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.errors import RecordingError

__all__ = ["STOP_REASONS", "RecordResult", "raise_for", "stop_reason_for"]

STOP_REASONS = (
    "completed",
    "heartbeat_lost",
    "emergency",
    "drive_fault",
    "following_error",
    "master_stalled",
    "foreign_master",
    "torque_clipped",
    "bus_off",
    "bus_error_passive",
    "bus_error",
    "stop_requested",
    "unsafe_setpoint",
    "drive_error",
    "error",
    "interrupted",
    "journal_failed",
)


def stop_reason_for(exc: BaseException) -> str:
    """The session's ``stop_reason`` for an exception that ended a recording."""
    from drivers import errors as de

    table: list[tuple[type[BaseException], str]] = [
        (de.HeartbeatLost, "heartbeat_lost"),
        (de.EmergencyReceived, "emergency"),
        (de.DriveFaulted, "drive_fault"),
        (de.FollowingError, "following_error"),
        (de.MasterStalled, "master_stalled"),
        (de.ForeignMaster, "foreign_master"),
        (de.TorqueClipped, "torque_clipped"),
        (de.BusOff, "bus_off"),
        (de.BusErrorPassive, "bus_error_passive"),
        (de.BusError, "bus_error"),
        (de.StopRequested, "stop_requested"),
        (de.UnsafeSetpoint, "unsafe_setpoint"),
        (de.DriveError, "drive_error"),
        (KeyboardInterrupt, "interrupted"),
        (RecordingError, "journal_failed"),
    ]
    for cls, name in table:
        if isinstance(exc, cls):
            return name
    return "error"


@dataclass
class RecordResult:
    """How a recording ended. ``rows``: samples in the session (0: none written)."""

    out: Path
    rows: int
    stop_reason: str
    stop_detail: str
    error: BaseException | None = None
    truth: Path | None = None
    journal_kept: Path | None = None
    n_cycles_planned: int = 0
    lost_cycles: int = 0
    invalid_rows: int = 0
    #: phase of the last recorded cycle (``approach``, ``trajectory``, ``rest``); ``None``:
    #: the recording stopped before its first cycle (the robot had not moved)
    phase_at_stop: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.stop_reason == "completed" and self.rows > 0

    def sentence(self) -> str:
        """One sentence for stderr."""
        if self.ok:
            return f"{self.out}: {self.rows} samples recorded."
        where = f"{self.out} ({self.rows} samples kept)" if self.rows else "no session written"
        kept = ""
        if self.journal_kept:
            kept = (f"; every sample is kept in the journal {self.journal_kept} "
                    f"(run 'daq recover {self.journal_kept}')")
        moving = ("before the robot moved" if self.phase_at_stop is None
                  else f"during the {self.phase_at_stop}, all drives stopped")
        cause = self.stop_detail.rstrip(". ")  # its own sentence's period: ours follows
        detail = f": {cause}" if cause else ""
        return (f"recording stopped ({self.stop_reason}) {moving}{detail}; "
                f"{where}{kept}.")


def raise_for(result: RecordResult) -> None:
    """Raise :class:`RecordingError` (cause kept) unless the recording completed."""
    if result.ok:
        return
    err = RecordingError(result.sentence())
    if result.error is not None:
        raise err from result.error
    raise err

