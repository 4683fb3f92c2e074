"""Errors raised by ``daq``; all derive from :class:`ident.errors.DynidError`."""

from __future__ import annotations

from ident.errors import ConfigError, DynidError, InputError

__all__ = [
    "ConfigError",
    "DaqError",
    "JournalError",
    "LimitViolation",
    "RecordingError",
    "TrajectoryError",
]


class DaqError(DynidError):
    """Root of the acquisition errors."""


class TrajectoryError(InputError):
    """A trajectory file or request is invalid (bad JSON, unknown kind, unreachable path)."""


class LimitViolation(TrajectoryError):
    """A motion would leave a joint position, velocity or acceleration limit.

    Raised before anything is sent to a drive.
    """


class RecordingError(DaqError):
    """A recording ended abnormally (the drive error that caused it is the ``__cause__``)."""


class JournalError(InputError):
    """A recording journal cannot be read or recovered."""
