"""Settings of an identification run as frozen dataclasses, loadable from TOML.

Precedence (applied by :mod:`ident.cli`): command-line flags, then environment
variables (``DYNID_CUTOFF_HZ``, ``DYNID_FILTER_ORDER``, ``DYNID_TRIM_S``,
``DYNID_DECIMATE``, ``DYNID_SEED``), then the ``--config`` TOML file, then the
defaults below. A TOML file has an optional ``[preprocess]`` table with the
fields of :class:`PreprocessSettings` and an optional ``[ga]`` table with the
fields of ``ident.estimators.GASettings``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ident.errors import ConfigError
from ident.kit.settings import nested, overrides, read_toml

__all__ = [
    "ENV_TYPES",
    "ENV_VARS",
    "PreprocessSettings",
    "env_overrides",
    "load_config",
]


@dataclass(frozen=True)
class PreprocessSettings:
    """How a session is filtered, differentiated and trimmed before identification.

    ``None`` means "derive from the data" (:func:`ident.prep.preprocess.resolve_settings`
    fills every ``None`` in, and the resolved values are what the result records).

    - ``filter_order``: Butterworth order (zero-phase, so the effective order is twice that).
    - ``cutoff_hz``: low-pass cutoff on q, tau (and drive dq); default
      ``bandwidth_factor`` × the trajectory bandwidth (metadata order × base frequency,
      else the frequency below which ``energy_fraction`` of the velocity spectrum lies),
      capped at ``max_cutoff_fraction`` of the (decimated) Nyquist rate.
    - ``trim_s``: seconds cut from both ends of every segment; default
      ``settle_cycles / cutoff_hz`` (the filter's settling) plus two samples.
    - ``decimate``: keep every K-th sample after filtering.
    - ``use_drive_velocity``: take dq from the drive's ``dq{i}`` columns (filtered) instead
      of differentiating q.
    - ``filter_coulomb``: low-pass the Coulomb regressor ``sign(dq)`` with the same filter
      as tau, so that the filtered torque's smoothed friction steps are modelled.
    - ``coulomb_sign``, ``coulomb_v0``: the Coulomb sign function of the friction model
      (:class:`ident.model.friction.FrictionModel`: ``sign``, ``threshold`` or ``tanh`` with
      velocity scale ``coulomb_v0`` rad/s) that the Coulomb regressor is built with.
    - ``stribeck_vs``: per-joint Stribeck velocities (rad/s) when the friction model has a
      Stribeck term of known ``vs``: its column ``s(dq)·exp(-(dq/vs)²)`` is then built by
      the preprocessing and filtered like tau (as the Coulomb one).
    - ``rate_hz``: rate of the uniform grid the data are resampled onto; default the
      median sample interval.
    - ``max_gap_periods``: a gap longer than this many nominal periods splits the data into
      segments that are never interpolated across.
    - ``uniform_tolerance``: sample intervals within this fraction of the period count as
      uniform (no resampling).
    - ``repair_time_base``: check the stamps against a regular grid and replace them by it
      where they scatter around it (:mod:`ident.session.scan`); ``False`` uses ``t`` as
      recorded.
    """

    filter_order: int = 4
    cutoff_hz: float | None = None
    bandwidth_factor: float = 10.0
    energy_fraction: float = 0.99
    max_cutoff_fraction: float = 0.8
    trim_s: float | None = None
    settle_cycles: float = 3.0
    decimate: int = 1
    use_drive_velocity: bool = False
    filter_coulomb: bool = True
    coulomb_sign: str = "sign"
    coulomb_v0: float = 0.0
    stribeck_vs: tuple[float, ...] | None = None
    rate_hz: float | None = None
    max_gap_periods: float = 3.5
    uniform_tolerance: float = 0.01
    repair_time_base: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.filter_order, int) or not 1 <= self.filter_order <= 12:
            raise ConfigError(f"filter order must be an integer 1..12, got {self.filter_order!r}.")
        if self.cutoff_hz is not None and not self.cutoff_hz > 0:
            raise ConfigError(f"cutoff must be a positive frequency in Hz, got {self.cutoff_hz!r}.")
        if self.trim_s is not None and not self.trim_s >= 0:
            raise ConfigError(f"trim must be zero or more seconds, got {self.trim_s!r}.")
        if not isinstance(self.decimate, int) or self.decimate < 1:
            raise ConfigError(f"decimate must be an integer 1 or more, got {self.decimate!r}.")
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise ConfigError(f"rate must be a positive frequency in Hz, got {self.rate_hz!r}.")
        if not 0 < self.energy_fraction < 1:
            raise ConfigError(f"energy fraction must lie in (0, 1), got {self.energy_fraction!r}.")
        if not 0 < self.max_cutoff_fraction < 1:
            raise ConfigError(
                f"max cutoff fraction must lie in (0, 1), got {self.max_cutoff_fraction!r}."
            )
        if not self.bandwidth_factor > 0 or not self.settle_cycles >= 0:
            raise ConfigError("bandwidth factor must be positive and settle cycles not negative.")
        if self.coulomb_sign not in ("sign", "threshold", "tanh"):
            raise ConfigError(f"coulomb sign must be sign, threshold or tanh, got "
                              f"{self.coulomb_sign!r}.")
        if self.coulomb_sign != "sign" and not self.coulomb_v0 > 0:
            raise ConfigError(f"the {self.coulomb_sign} Coulomb sign needs a positive v0, got "
                              f"{self.coulomb_v0!r}.")
        if self.stribeck_vs is not None:
            try:
                vs = tuple(float(v) for v in self.stribeck_vs)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"stribeck_vs must be a list of velocities, got "
                                  f"{self.stribeck_vs!r}.") from exc
            if not vs or not all(v > 0 and v < float("inf") for v in vs):
                raise ConfigError(f"stribeck_vs must be positive velocities, got {vs!r}.")
            object.__setattr__(self, "stribeck_vs", vs)
        if not self.max_gap_periods > 1:
            raise ConfigError(f"max gap must exceed one period, got {self.max_gap_periods!r}.")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: environment variable -> dotted settings key (:mod:`ident.kit.settings`)
ENV_VARS: dict[str, str] = {
    "DYNID_CUTOFF_HZ": "preprocess.cutoff_hz",
    "DYNID_FILTER_ORDER": "preprocess.filter_order",
    "DYNID_TRIM_S": "preprocess.trim_s",
    "DYNID_DECIMATE": "preprocess.decimate",
    "DYNID_SEED": "ga.seed",
}
#: how each environment value is read
ENV_TYPES: dict[str, type] = {
    "preprocess.cutoff_hz": float,
    "preprocess.filter_order": int,
    "preprocess.trim_s": float,
    "preprocess.decimate": int,
    "ga.seed": int,
}


def env_overrides(environ: Mapping[str, str] | None = None) -> dict[str, dict[str, Any]]:
    """Settings given by environment variables, as ``{section: {field: value}}``."""
    return nested(overrides(ENV_VARS, environ, parse=ENV_TYPES))


def _fields_of(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def load_config(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Read a TOML settings file into ``{"preprocess": {...}, "ga": {...}}`` (checked keys)."""
    from ident.estimators import GASettings

    p = Path(path)
    data = read_toml(p, "settings file")
    allowed = {"preprocess": _fields_of(PreprocessSettings), "ga": _fields_of(GASettings)}
    out: dict[str, dict[str, Any]] = {}
    for section, table in data.items():
        if section not in allowed:
            raise ConfigError(f"{p}: unknown table [{section}] (expected [preprocess] or [ga]).")
        if not isinstance(table, dict):
            raise ConfigError(f"{p}: [{section}] must be a table.")
        for key in table:
            if key not in allowed[section]:
                raise ConfigError(f"{p}: unknown key {key!r} in [{section}].")
        out[section] = dict(table)
    return out
