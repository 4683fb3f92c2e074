"""The paper's Tables 2 and 3 (Liu et al., *Actuators* 2024, 13, 175), as printed.

Every cell of both tables is legible in the seed text (``../shared/seed/``): 6 joints x
3 trajectories x 3 methods each. Table 3's columns are each method's improvement over
WLS in percent, ``(RMS_WLS - RMS_m) / RMS_WLS · 100``; :func:`table3_consistency`
recomputes them from Table 2 and lists the cells that do not follow from it. The
abstract's "up to 78.0 % better than OLS" is in neither table; it follows from Table 2
(Fourier, joint 1: 61.40 -> 13.30 N·m is 78.3 %).

Figures 1a and 2 are images; the seed text holds only their captions.
"""

from __future__ import annotations

import numpy as np

__all__ = ["METHODS", "TABLE2", "TABLE3", "TRAJECTORIES", "table3_consistency"]

TRAJECTORIES = ("fourier", "line", "arc")
METHODS = ("wls", "ols", "wls-ga")

#: Table 2, RMS of the joint torque error, N·m: [trajectory][method] -> 6 joints.
TABLE2: dict[str, dict[str, tuple[float, ...]]] = {
    "fourier": {
        "wls": (40.12, 43.60, 22.11, 0.86, 1.83, 0.57),
        "ols": (61.40, 50.76, 32.65, 1.95, 2.18, 0.57),
        "wls-ga": (13.30, 30.80, 13.00, 0.80, 1.67, 0.53),
    },
    "line": {
        "wls": (28.79, 38.44, 21.49, 1.20, 1.10, 0.40),
        "ols": (46.03, 47.23, 31.99, 1.91, 1.32, 0.58),
        "wls-ga": (24.33, 31.63, 17.80, 1.50, 1.28, 0.55),
    },
    "arc": {
        "wls": (41.29, 44.01, 26.71, 1.65, 2.09, 1.02),
        "ols": (54.90, 49.02, 30.13, 1.82, 2.36, 1.02),
        "wls-ga": (26.00, 31.71, 19.68, 2.05, 1.87, 0.98),
    },
}

#: Table 3, improvement over WLS, %: [trajectory][method] -> 6 joints.
TABLE3: dict[str, dict[str, tuple[float, ...]]] = {
    "fourier": {
        "wls": (0, 0, 0, 0, 0, 0),
        "ols": (-53.04, -16.42, -47.67, -55.90, -19.13, 0),
        "wls-ga": (66.85, 29.36, 41.20, 6.98, 8.74, 7.02),
    },
    "line": {
        "wls": (0, 0, 0, 0, 0, 0),
        "ols": (-59.88, -22.87, -48.86, -59.17, -20.00, -45.00),
        "wls-ga": (15.49, 17.72, 17.17, -25.00, -16.36, -37.50),
    },
    "arc": {
        "wls": (0, 0, 0, 0, 0, 0),
        "ols": (-32.96, -11.38, -12.80, -10.30, -12.92, 0),
        "wls-ga": (37.03, 27.95, 26.32, -30.30, 10.53, 3.92),
    },
}


def table3_consistency(tol_pct: float = 0.6) -> list[str]:
    """Table 3 cells more than ``tol_pct`` points from what Table 2 gives (rounding of
    two-decimal RMS values allows a few tenths on the small wrist torques)."""
    out = []
    for traj in TRAJECTORIES:
        ref = np.asarray(TABLE2[traj]["wls"])
        for m in ("ols", "wls-ga"):
            got = 100.0 * (ref - np.asarray(TABLE2[traj][m])) / ref
            printed = np.asarray(TABLE3[traj][m])
            for j in np.flatnonzero(np.abs(got - printed) > tol_pct):
                out.append(f"{traj}, {m}, joint {j + 1}: printed {printed[j]:+.2f} %, "
                           f"Table 2 gives {got[j]:+.2f} %")
    return out
