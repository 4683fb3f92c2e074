"""PNG figures of the fleet report (matplotlib, Agg backend, through ``ident.report.plots``).

- ``robots/<id>.png``: one robot, one row per joint: the trend of each of the joint's
  friction terms and of its rotor-inertia term over time, each estimate with its
  ±2σ band (σ: the detector's scale, the identified standard deviation times the
  robot's inflation), the reference it was judged against (dashed, grey band) and the
  onset of each alarm (red);
- ``robots/<id>_alarms.png``: the same for every other term that alarmed;
- ``summary.png``: robots × joints, the largest ``|z|`` of the terms the joint owns in
  the robot's latest session; ``!`` marks the joints that explain a robot's alarms.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ident.fleet.trends import RobotTrend, Term
from ident.report.plots import pyplot, save_figure

__all__ = ["grid_terms", "robot_figures", "slug", "summary_figure"]

DPI = 90


def slug(text: str) -> str:
    """A file-name-safe form of a robot id."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text) or "robot"


def grid_terms(trend: RobotTrend) -> list[list[Term]]:
    """Per joint: its own friction terms, then the term holding its rotor inertia."""
    rows = []
    for j in trend.joints:
        row = [t for t in trend.terms if t.kind == "friction" and t.joints == (j,)]
        row += [t for t in trend.terms if t.has(j, "Im")][:1]
        rows.append(row)
    return rows


def _panel(ax: Any, trend: RobotTrend, term: Term) -> None:
    i = term.index
    t = trend.times.dt.tz_convert(None) if hasattr(trend.times, "dt") else trend.times
    x = trend.x[:, i]
    ev = trend.evidence
    scale = ev["scale"][:, i] if "scale" in ev else trend.s[:, i]
    ax.fill_between(t, x - 2 * scale, x + 2 * scale, color="tab:blue", alpha=0.25, lw=0)
    ax.plot(t, x, ".-", color="tab:blue", ms=3, lw=0.8)
    if "ref" in ev:  # the reference each session was judged against, ±2σ of it
        ref = ev["ref"][:, i]
        b = min(trend.settings.baseline, len(x))
        ax.step(t[b:], ref[b:], where="mid", color="0.3", lw=0.8, ls="--")
        ax.fill_between(t[b:], ref[b:] - 2 * scale[b:], ref[b:] + 2 * scale[b:],
                        step="mid", color="0.5", alpha=0.12, lw=0)
    for f in trend.findings:
        if f.term.index == i:
            ax.axvline(t[f.alarm.onset], color="tab:red", lw=1.2)
    label = term.name if len(term.name) <= 38 else term.name[:35] + "..."
    ax.set_title(label, fontsize=7)
    ax.tick_params(labelsize=6)
    for lab in ax.get_xticklabels():
        lab.set_rotation(30)


def _grid(path: Path, trend: RobotTrend, rows: Sequence[Sequence[Term]], title: str) -> Path:
    plt = pyplot()
    ncol = max(1, max((len(r) for r in rows), default=1))
    fig, axes = plt.subplots(len(rows), ncol, figsize=(3.0 * ncol, 1.7 * len(rows) + 0.6),
                             squeeze=False, constrained_layout=True)
    for r, terms in enumerate(rows):
        for c in range(ncol):
            ax = axes[r][c]
            if c < len(terms):
                _panel(ax, trend, terms[c])
            else:
                ax.axis("off")
    fig.suptitle(title, fontsize=9)
    try:
        return save_figure(fig, path, DPI)
    finally:
        plt.close(fig)


def robot_figures(folder: Path, trend: RobotTrend) -> list[Path]:
    """The robot's trend figure and, if other terms alarmed, their figure."""
    out = [_grid(folder / f"{slug(trend.robot_id)}.png", trend, grid_terms(trend),
                 f"{trend.robot_id} ({trend.method}): friction and rotor-inertia terms, ±2σ")]
    shown = {t.index for row in grid_terms(trend) for t in row}
    extra = [f.term for f in trend.findings if f.term.index not in shown]
    if extra:
        rows = [extra[k:k + 3] for k in range(0, len(extra), 3)]
        out.append(_grid(folder / f"{slug(trend.robot_id)}_alarms.png", trend, rows,
                         f"{trend.robot_id}: further terms that alarmed"))
    return out


def summary_figure(path: Path, trends: Sequence[RobotTrend]) -> Path:
    """Robots × joints heat map of the latest session's largest ``|z|`` (joint-owned terms)."""
    plt = pyplot()
    joints = list(dict.fromkeys(j for t in trends for j in t.joints))
    z = np.full((len(trends), len(joints)), np.nan)
    for r, trend in enumerate(trends):
        if "z" not in trend.evidence:
            continue
        last = np.abs(trend.evidence["z"][-1])
        for c, j in enumerate(joints):
            cols = [t.index for t in trend.terms if t.owner == j]
            if cols:
                z[r, c] = float(np.max(last[cols]))
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(joints), 0.9 + 0.4 * len(trends)),
                           constrained_layout=True)
    im = ax.imshow(np.minimum(z, 20.0), cmap="RdYlGn_r", vmin=0, vmax=12, aspect="auto")
    ax.set_xticks(range(len(joints)), joints, fontsize=7)
    ax.set_yticks(range(len(trends)), [t.robot_id for t in trends], fontsize=7)
    for r, trend in enumerate(trends):
        alarmed = set(trend.suspects)
        for c, j in enumerate(joints):
            if np.isfinite(z[r, c]):
                ax.text(c, r, f"{z[r, c]:.1f}" + (" !" if j in alarmed else ""),
                        ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, label="largest |z|, latest session")
    ax.set_title("fleet: distance from each robot's own baseline", fontsize=9)
    try:
        return save_figure(fig, path, DPI)
    finally:
        plt.close(fig)
