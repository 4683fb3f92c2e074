"""The change detector: each robot's identified parameters against its own baseline.

Why this one. A parameter's sessions give estimates ``x_i`` with WLS standard
deviations ``s_i``. Those deviations have the right *shape* (which terms are well or
poorly identified, which sessions were short or noisy) but not the right *scale*: WLS
assumes independent residuals, and the residuals of low-pass-filtered torque are not
(on the simulated fleet the real scatter between sessions is a few times ``s_i``; on a
real robot model error adds more). A k·σ rule on the identified ``s_i`` alone would
therefore alarm on noise, and a CUSUM on residuals scaled by the baseline's own
scatter alone has only a handful of baseline sessions to learn each term's scale from.
So:

1. **Scale from the baseline, pooled.** Over the robot's first ``scale_window``
   sessions (fewer if it has fewer), each term's sample variance is compared with its
   mean ``s_i²``; the
   *median* ratio over all the robot's terms (corrected for the median of a χ² with
   sessions - 1 degrees of freedom, and never below 1) is one inflation factor ``λ²``
   for the robot. Pooled over ~50 terms it is well determined from a few sessions,
   where one term's own variance is not, and a median does not mind the few terms a
   change moves (a tool moves a dozen of fifty). As sessions come in, λ is refined up
   to ``scale_window`` sessions: a report of a young robot may still change its mind.
2. **Standardised residuals against a self-starting reference** (Hawkins' self-starting
   CUSUM): session ``i`` is compared with the inverse-variance mean ``μ`` of all the
   robot's sessions before it (the first ``baseline`` sessions alone start it),
   ``z_i = (x_i - μ) / sqrt(λ² s_i² + var μ)``. Against a reference fixed at a few
   sessions every later ``z`` shares that mean's error (``1/√5`` of a σ for five), and a
   CUSUM adds a shared offset up: on noise alone, a few of fifty terms alarmed within
   thirty sessions (a reference frozen at twenty sessions still gave five times the
   false alarms of independent ``z``). Made only of earlier sessions, the ``z`` are
   independent in control, as the CUSUM's run lengths assume; a drift joins the
   reference only in the few sessions before its alarm, which for a long history moves
   it little. A session with a poor estimate (large ``s_i``) weighs less.
3. **Two-sided CUSUM** on ``z`` (reference ``k``, decision interval ``h``: slow drifts,
   a wearing reducer's friction, add up until they cross ``h``) **plus a Shewhart
   limit** ``|z| > shewhart`` for jumps (a changed tool is one session, not a trend):
   the classic combined scheme. With the defaults (k 0.5, h 10, Shewhart 6), on
   independent in-control ``z`` a term alarms about once in 75 000 sessions (50 000
   simulated CUSUMs of 400 sessions): a robot's ~50 terms with a session a day give
   about one false alarm in four years, while a shift of 2 σ is found within about
   seven sessions and a jump beyond 6 σ at once.
4. **Onset and shape**: the change point of greatest likelihood between the end of the
   baseline and the alarm, for a step (a jump) and for a ramp (a drift) starting there,
   whichever fits better (:func:`change_point`). The CUSUM's own estimate (the session
   after it last stood at zero) is early by the chance excursions before a jump, and a
   step model puts a slow drift's start late.

Functions over stacked arrays: ``x, s`` are ``(m,)`` per term or ``(m, p)`` for p terms
of one robot, sessions in time order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Alarm", "DetectorSettings", "change_point", "cusum", "detect", "inflation",
           "standardise"]


@dataclass(frozen=True)
class DetectorSettings:
    """The change detector's settings (module docstring).

    Attributes:
        baseline: the robot's first sessions taken as its own baseline.
        scale_window: the first sessions (at most) the inflation ``λ²`` is taken from.
        k: CUSUM reference value (σ).
        h: CUSUM decision interval (σ).
        shewhart: single-session limit on ``|z|`` (σ).
        floor_rel: the scale is at least this fraction of ``|μ₀|`` (changes smaller than
            this are no maintenance signal, however well identified).
    """

    baseline: int = 5
    scale_window: int = 20
    k: float = 0.5
    h: float = 10.0
    shewhart: float = 6.0
    floor_rel: float = 1e-3


@dataclass(frozen=True)
class Alarm:
    """One term's first alarm: indices into the robot's sessions, and the evidence."""

    term: int
    onset: int
    index: int
    rule: str  # "cusum" or "shewhart"
    direction: int  # +1 rising, -1 falling
    z: float
    statistic: float
    baseline_mean: float
    scale: float
    shape: str = "step"  # the change's likelier form: "step" (a jump) or "ramp" (a drift)


def inflation(x: np.ndarray, s: np.ndarray, baseline: int) -> float:
    """``λ²`` (>= 1): how much more the baseline's estimates scatter than their standard
    deviations say, the median over the terms (columns) of ``x, s`` ``(m, p)``."""
    from scipy.stats import chi2

    b = min(baseline, x.shape[0])
    if b < 2:
        return 1.0
    xb, sb = x[:b], s[:b]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.var(xb, axis=0, ddof=1) / np.mean(sb**2, axis=0)
    ratio = ratio[np.isfinite(ratio)]
    if ratio.size == 0:
        return 1.0
    corr = chi2.median(b - 1) / (b - 1)  # median of the ratio when s is right
    return float(max(1.0, np.median(ratio) / corr))


def standardise(x: np.ndarray, s: np.ndarray, baseline: int, lam2: float,
                floor_rel: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z, ref, scale)``, each ``(m, p)``: session ``i``'s standardised residual against
    the reference ``ref[i]``, the inverse-variance mean of all sessions before it (at
    least the first ``baseline``), and its scale ``sqrt(λ² s_i² + var ref[i])``. Within
    the baseline, residuals against the baseline's own mean (for the plots; no alarm
    comes from them)."""
    m = x.shape[0]
    b = min(baseline, m)
    var = lam2 * s**2
    with np.errstate(divide="ignore"):
        w = np.where(var > 0, 1.0 / np.where(var > 0, var, 1.0), 0.0)
    # n[i]: sessions 0..n-1 make the reference of session i
    n = np.maximum(b, np.arange(m))
    cw = np.cumsum(w, axis=0)[n - 1]
    cwx = np.cumsum(w * x, axis=0)[n - 1]
    cx = np.cumsum(x, axis=0)[n - 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = np.where(cw > 0, cwx / cw, cx / n[:, None])
        var_ref = np.where(cw > 0, 1.0 / cw, 0.0)
    scale = np.sqrt(var + var_ref)
    scale = np.maximum(scale, floor_rel * np.abs(ref))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(scale > 0, (x - ref) / scale, 0.0)
    return z, ref, scale


def cusum(z: np.ndarray, k: float, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided CUSUM ``(up, down)`` ``(m, ...)`` of ``z``, zero before ``start``:
    ``up_i = max(0, up_{i-1} + z_i - k)``, ``down_i = max(0, down_{i-1} - z_i - k)``."""
    up, down = np.zeros_like(z), np.zeros_like(z)
    u = np.zeros(z.shape[1:])
    d = np.zeros(z.shape[1:])
    for i in range(start, z.shape[0]):
        u = np.maximum(0.0, u + z[i] - k)
        d = np.maximum(0.0, d - z[i] - k)
        up[i], down[i] = u, d
    return up, down


def change_point(z: np.ndarray, start: int, end: int) -> tuple[int, str]:
    """``(τ, shape)``: the session ``τ`` in ``start..end`` from which the mean of ``z``
    ``(m,)`` most likely changed, and how: ``step`` (a jump: ``z_i = δ`` for ``i >= τ``)
    or ``ramp`` (a drift: ``z_i = β (i - τ + 1)``), whichever model's likelihood-ratio
    statistic ``(Σ z_i r_i)² / Σ r_i²`` (``r``: the model's shape) is larger."""
    best = (-1.0, start, "step")
    seg = z[start:end + 1]
    for k in range(seg.size):  # τ = start + k
        tail = seg[k:]
        for shape, r in (("step", np.ones(tail.size)), ("ramp", np.arange(1.0, tail.size + 1))):
            stat = float(np.dot(tail, r) ** 2 / np.dot(r, r))
            if stat > best[0]:
                best = (stat, start + k, shape)
    return best[1], best[2]


def detect(x: np.ndarray, s: np.ndarray, settings: DetectorSettings
           ) -> tuple[list[Alarm], dict[str, np.ndarray | float]]:
    """Alarms of the terms (columns) of one robot's ``x, s`` ``(m, p)``, sessions in time
    order, and the evidence arrays (``z``, ``up``, ``down``, ``ref``, ``scale``: ``(m, p)``;
    ``lam2``).

    No alarm is possible within the baseline (nor with fewer sessions than it).
    """
    x = np.asarray(x, dtype=float)
    s = np.asarray(s, dtype=float)
    if x.ndim == 1:
        x, s = x[:, None], s[:, None]
    b = settings.baseline
    lam2 = inflation(x, s, max(b, min(x.shape[0], settings.scale_window)))
    z, ref, scale = standardise(x, s, b, lam2, settings.floor_rel)
    up, down = cusum(z, settings.k, start=b)
    alarms: list[Alarm] = []
    m = x.shape[0]
    for j in range(x.shape[1]):
        for i in range(b, m):
            if abs(z[i, j]) > settings.shewhart:
                rule, direction, stat = "shewhart", int(np.sign(z[i, j])), float(z[i, j])
            elif up[i, j] > settings.h or down[i, j] > settings.h:
                direction = 1 if up[i, j] > settings.h else -1
                rule = "cusum"
                stat = float((up if direction > 0 else down)[i, j])
            else:
                continue
            # the change point on residuals against a reference from before the CUSUM
            # last stood at zero: later references hold part of the change already
            side = (up if direction > 0 else down)[:, j]
            zero = np.flatnonzero(side[b:i + 1] == 0.0)
            clean = b + int(zero[-1]) if zero.size else b
            e = (x[:, j] - ref[clean, j]) / scale[:, j]
            onset, shape = change_point(e, b, i)
            alarms.append(Alarm(j, onset, i, rule, direction, float(z[i, j]), stat,
                                float(ref[i, j]), float(scale[i, j]), shape))
            break
    return alarms, {"z": z, "up": up, "down": down, "ref": ref, "scale": scale,
                    "lam2": lam2}
