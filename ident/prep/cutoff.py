"""The settings preprocessing derives from a session: period, cutoff and trim.

:func:`nominal_period` (the metadata's rate when the samples agree with it, else the
median interval), :func:`trajectory_bandwidth_hz` (the trajectory's highest harmonic,
from the metadata or the trajectory file it names), :func:`resolve_settings` (every
derived value of :class:`ident.config.PreprocessSettings` filled in: rate, low-pass
cutoff, trim) and :func:`cutoff_source` (the result's sentence saying where the cutoff
came from). :mod:`ident.prep.preprocess` uses them and re-exports the public ones.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

from ident.config import PreprocessSettings
from ident.errors import ConfigError, SessionError
from ident.session.stats import SessionData, valid_diffs, velocity_bandwidth_hz
from ident.session.stats import median as median_of

__all__ = ["cutoff_source", "nominal_period", "resolve_settings", "trajectory_bandwidth_hz"]


def nominal_period(session: SessionData) -> float:
    """Nominal sample interval (s): the metadata's ``rate_hz`` when it agrees within 5 %
    with the median interval between consecutive valid samples, else that median."""
    count = session.valid_samples - 1
    if count < 1:
        raise SessionError(f"{session.path}: fewer than two valid samples.")
    median = median_of(lambda: valid_diffs(session), count)
    rate = session.meta.get("rate_hz")
    if isinstance(rate, int | float) and rate > 0 and abs(1.0 / rate - median) < 0.05 * median:
        return 1.0 / float(rate)
    return median



_ORDER_KEYS = ("order", "harmonics", "n_harmonics")
_HZ_KEYS = ("base_frequency_hz", "base_hz", "f0_hz", "fundamental_hz", "freq_hz")
_RAD_KEYS = ("base_frequency_rad_s", "wf", "omega_f", "base_omega")


def _trajectory_file(traj: dict[str, Any], folder: Path | None) -> dict[str, Any]:
    """The trajectory file the metadata names, if it lies in ``folder`` and is JSON."""
    name = traj.get("file")
    if folder is None or not isinstance(name, str) or not name:
        return {}
    path = folder / Path(name).name
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def trajectory_bandwidth_hz(meta: dict[str, Any], folder: Path | None = None) -> float | None:
    """Highest harmonic of the session's trajectory (order × base frequency, Hz), if known.

    Read from the metadata's ``trajectory`` object, or from the trajectory file it
    names when that file lies in ``folder`` (the session's folder).
    """
    traj = meta.get("trajectory")
    if not isinstance(traj, dict):
        return None
    for source in (traj, {**_trajectory_file(traj, folder), **traj}):
        band = _bandwidth(source)
        if band is not None:
            return band
    return None


def _bandwidth(traj: dict[str, Any]) -> float | None:
    order = next((traj[k] for k in _ORDER_KEYS if isinstance(traj.get(k), int | float)), None)
    if order is None and isinstance(traj.get("kind"), str):
        m = re.fullmatch(r"fourier(\d+)", traj["kind"])
        order = int(m.group(1)) if m else None
    f0 = next((float(traj[k]) for k in _HZ_KEYS if isinstance(traj.get(k), int | float)), None)
    if f0 is None:
        w = next((float(traj[k]) for k in _RAD_KEYS if isinstance(traj.get(k), int | float)), None)
        f0 = w / (2 * math.pi) if w is not None else None
    if order is None or f0 is None or not (order > 0 and f0 > 0):
        return None
    return float(order) * f0


def resolve_settings(session: SessionData, settings: PreprocessSettings,
                     period: float | None = None) -> PreprocessSettings:
    """Settings with every derived value (rate, cutoff, trim) filled in for this session.

    ``period``: the session's :func:`nominal_period` when already known.
    """
    period = nominal_period(session) if period is None else period
    rate = settings.rate_hz or 1.0 / period
    nyq = rate / 2.0 / settings.decimate
    cutoff = settings.cutoff_hz
    if cutoff is None:
        band = trajectory_bandwidth_hz(session.meta, session.path.parent)
        if band is None:
            band = velocity_bandwidth_hz(session, rate, settings.energy_fraction)
        cutoff = min(settings.bandwidth_factor * band, settings.max_cutoff_fraction * nyq)
    elif cutoff >= nyq:
        raise ConfigError(
            f"cutoff {cutoff:g} Hz is not below the Nyquist rate {nyq:g} Hz of "
            f"{session.path.name} (sampled at {rate:g} Hz, decimated by {settings.decimate})."
        )
    trim = settings.trim_s
    if trim is None:
        trim = settings.settle_cycles / cutoff + 2.0 / rate
    return replace(settings, rate_hz=float(rate), cutoff_hz=float(cutoff), trim_s=float(trim))



def cutoff_source(
    session: SessionData, settings: PreprocessSettings, used: PreprocessSettings
) -> str:
    if settings.cutoff_hz is not None:
        return "given"
    assert used.rate_hz is not None and used.cutoff_hz is not None
    cap = settings.max_cutoff_fraction * used.rate_hz / 2.0 / settings.decimate
    if math.isclose(used.cutoff_hz, cap):
        return f"capped at {settings.max_cutoff_fraction:.0%} of the (decimated) Nyquist rate"
    if trajectory_bandwidth_hz(session.meta, session.path.parent) is not None:
        return f"{settings.bandwidth_factor:g} x trajectory order x base frequency (metadata)"
    return (
        f"{settings.bandwidth_factor:g} x frequency holding {settings.energy_fraction:.0%} "
        "of the velocity spectrum"
    )
