"""Errors of the simulated cell; all derive from :class:`ident.errors.DynidError`."""

from __future__ import annotations

from drivers.errors import ConfigurationError, DriveError
from ident.errors import ConfigError, InputError

__all__ = ["ConfigurationError", "FaultSpecError", "SimError", "TrueParametersError"]


class SimError(DriveError):
    """The simulated cell cannot run (bus cannot be opened, used after shutdown, ...)."""


class FaultSpecError(InputError):
    """A fault-injection string or :class:`drivers.sim.faults.Fault` is malformed."""


class TrueParametersError(ConfigError):
    """A true-parameter file (``true_params.toml``) is malformed or does not fit the robot."""
