"""``ident fleet report``: the fleet's summary page and one page per robot, Markdown + PNG.

:func:`write_fleet_report` reads the fleet folder's table (rebuilt from the stored
results when it is missing or older than them), analyses each robot against its own
baseline (:mod:`ident.fleet.trends`, :mod:`ident.fleet.detect`) and writes into
``FLEET/report/`` (or ``--out``):

- ``report.md``: the detector and its settings, the alarms of every robot with their
  evidence, each robot's status, the sessions that failed, and ``summary.png``;
- ``robots/<id>.md``: per joint the latest friction and rotor-inertia estimates
  against the baseline, the robot's alarms, and its trend figures.

:func:`fleet_report` returns the same content as data (``ident fleet report --json``).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ident.fleet.detect import DetectorSettings
from ident.fleet.errors import FleetInputError
from ident.fleet.store import FleetStore
from ident.fleet.trends import Finding, RobotTrend, analyse
from ident.kit.atomic import write_text_atomic
from ident.kit.tables import format_table

__all__ = ["fleet_report", "load_table", "write_fleet_report"]

ALARM_HEADER = ("robot", "joint", "term", "kind", "rule", "shape", "change", "onset", "alarm",
                "reference ± σ", "at alarm ± std", "z")


def load_table(root: Path) -> Any:
    """The fleet table of ``root``; rebuilt (and rewritten) from the results when it is
    missing or older than the newest result."""
    import pandas as pd

    from ident.fleet.table import table_of, write_table

    store = FleetStore(root)
    if not store.results.is_dir():
        raise FleetInputError(f"{root}: not a fleet folder (no results/; run 'ident fleet "
                              "run' first).")
    newest = max((f.stat().st_mtime for f in store.results.glob("*.json")), default=0.0)
    if store.table.is_file() and store.table.stat().st_mtime >= newest:
        return pd.read_parquet(store.table)
    frame = table_of(store.iter_results())
    if frame.empty:
        raise FleetInputError(f"{root}: the fleet folder holds no result yet.")
    with contextlib.suppress(OSError):  # a read-only folder: report from it anyway
        write_table(store.table, frame)
    return frame


def _when(t: Any) -> str:
    return t.strftime("%Y-%m-%d") if hasattr(t, "strftime") else str(t)


def _finding_row(f: Finding) -> list[Any]:
    a = f.alarm
    return [f.robot_id, f.term.owner, f.term.name, f.term.kind, a.rule, a.shape,
            f"{'+' if f.change_pct >= 0 else ''}{f.change_pct:.3g} %",
            _when(f.onset_time), _when(f.alarm_time),
            f"{a.baseline_mean:.5g} ± {a.scale:.2g}", f"{f.value:.5g} ± {f.std:.2g}",
            round(a.z, 1)]


def _status(trend: RobotTrend) -> str:
    if trend.findings:
        top = trend.strongest
        return (f"ALARM: {len(trend.findings)} term(s), the parameters of "
                f"{', '.join(trend.suspects)}, from {_when(top.onset_time) if top else '?'}")
    return "not judged" if not trend.enough else "steady"


def fleet_report(root: Path, settings: DetectorSettings, method: str | None = None
                 ) -> tuple[str, list[RobotTrend], list[dict[str, Any]]]:
    """``(method, trends, failures)`` of the fleet folder ``root``."""
    frame = load_table(root)
    method, trends = analyse(frame, settings, method)
    if not trends:
        raise FleetInputError(f"{root}: no result of method {method!r} in the fleet table.")
    return method, trends, list(FleetStore(root).iter_failures())


def report_data(method: str, trends: Sequence[RobotTrend],
                failures: Sequence[dict[str, Any]], settings: DetectorSettings
                ) -> dict[str, Any]:
    """The report as one JSON object (``--json``)."""
    def finding(f: Finding) -> dict[str, Any]:
        a = f.alarm
        return {"robot_id": f.robot_id, "joint": f.term.owner, "joints": list(f.term.joints),
                "term": f.term.name, "kind": f.term.kind, "rule": a.rule,
                "shape": a.shape,
                "direction": a.direction, "onset": _when(f.onset_time),
                "onset_session": f.onset_session, "alarm": _when(f.alarm_time),
                "baseline_mean": a.baseline_mean, "scale": a.scale, "value": f.value,
                "std": f.std, "z": a.z, "statistic": a.statistic,
                "change_pct": None if math.isnan(f.change_pct) else f.change_pct}

    return {
        "method": method,
        "detector": settings.__dict__,
        "robots": [{"robot_id": t.robot_id, "sessions": int(t.x.shape[0]),
                    "status": _status(t), "note": t.note,
                    "suspects": list(t.suspects),
                    "onset": (_when(t.strongest.onset_time) if t.strongest else None),
                    "inflation": (math.sqrt(float(t.evidence["lam2"]))
                                  if "lam2" in t.evidence else None),
                    "alarms": [finding(f) for f in t.findings]} for t in trends],
        "failures": list(failures),
    }


def _robot_page(trend: RobotTrend, figures: Sequence[str]) -> str:
    from ident.fleet.plots import grid_terms

    lines = [f"# {trend.robot_id}", "",
             f"{trend.x.shape[0]} session(s) from {_when(trend.times.iloc[0])} to "
             f"{_when(trend.times.iloc[-1])}, method {trend.method}; status: "
             f"**{_status(trend)}**.", ""]
    if trend.note:
        lines += [f"Note: {trend.note}.", ""]
    ev = trend.evidence
    if "lam2" in ev:
        lines += [f"Scale inflation over the identified standard deviations (from the "
                  f"baseline of {trend.settings.baseline} sessions): λ = "
                  f"{math.sqrt(float(ev['lam2'])):.3g}.", ""]
    rows = []
    for row in grid_terms(trend):
        for term in row:
            i = term.index
            base = (f"{ev['ref'][-1, i]:.5g} ± {ev['scale'][-1, i]:.2g}"
                    if "ref" in ev else "-")
            z = f"{ev['z'][-1, i]:.2g}" if "z" in ev else "-"
            rows.append([term.owner, term.name, base,
                         f"{trend.x[-1, i]:.5g} ± {trend.s[-1, i]:.2g}", z])
    lines += ["## Friction and rotor inertia, latest session against its reference", "",
              format_table(["joint", "term", "reference ± σ", "latest ± std", "z"], rows,
                           markdown=True), ""]
    lines += ["## Alarms", ""]
    if trend.findings:
        lines += [format_table(ALARM_HEADER, [_finding_row(f) for f in trend.findings],
                               markdown=True), ""]
    else:
        lines += ["None.", ""]
    lines += ["## Trends", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    return "\n".join(lines) + "\n"


def write_fleet_report(root: Path, out: Path | None = None, *,
                       settings: DetectorSettings | None = None, method: str | None = None,
                       plots: bool = True) -> tuple[Path, dict[str, Any]]:
    """Write the report (module docstring); returns ``report.md``'s path and the data."""
    from ident.fleet import plots as fplots

    settings = settings or DetectorSettings()
    method, trends, failures = fleet_report(root, settings, method)
    out = out or root / "report"
    robots_dir = out / "robots"
    robots_dir.mkdir(parents=True, exist_ok=True)
    pages = []
    for trend in trends:
        figs = [str(p) for p in fplots.robot_figures(robots_dir, trend)] if plots else []
        page = robots_dir / f"{fplots.slug(trend.robot_id)}.md"
        write_text_atomic(page, _robot_page(trend, figs))
        pages.append(page)
    summary = fplots.summary_figure(out / "summary.png", trends) if plots else None
    findings = [f for t in trends for f in t.findings]
    s = settings
    lines = [
        "# Fleet report", "",
        f"Fleet folder `{root}`; {sum(t.x.shape[0] for t in trends)} result(s) of method "
        f"{method} on {len(trends)} robot(s); {len(failures)} session(s) failed.", "",
        "Change detector: each base parameter of each robot against the robot's own "
        f"history (its first {s.baseline} sessions, then every session before the one "
        "judged); standardised residuals (identified standard deviation × the "
        f"robot's baseline inflation λ), two-sided CUSUM (k {s.k:g}, h {s.h:g}) plus a "
        f"single-session limit |z| > {s.shewhart:g}; onset and shape (step or ramp) by "
        "the likeliest change point (ident/fleet/detect.py says why).", "",
    ]
    if summary is not None:
        lines += [f"![summary]({summary.name})", ""]
    lines += ["## Alarms", ""]
    lines += ([format_table(ALARM_HEADER, [_finding_row(f) for f in findings], markdown=True)]
              if findings else ["None."])
    lines += ["", "## Robots", "",
              format_table(["robot", "sessions", "from", "to", "status", "page"],
                           [[t.robot_id, int(t.x.shape[0]), _when(t.times.iloc[0]),
                             _when(t.times.iloc[-1]), _status(t),
                             f"[{p.name}](robots/{p.name})"] for t, p in zip(trends, pages,
                                                                              strict=True)],
                           markdown=True), ""]
    if failures:
        lines += ["## Sessions that failed", "",
                  format_table(["session", "kind", "why"],
                               [[f.get("session"), f.get("kind"), f.get("sentence")]
                                for f in failures], markdown=True), ""]
    path = write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    return path, report_data(method, trends, failures, settings)
