"""Plain-text tables and the Markdown report of an identification result.

:func:`tables` renders the RMS, improvement-vs-WLS and base-parameter tables as
aligned plain text (``ident show`` prints them); :func:`write_report` writes
``report.md`` with the same tables and the PNG figures embedded.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ident.kit.atomic import write_text_atomic
from ident.kit.tables import format_table

__all__ = ["BAD_REL_STD_PCT", "format_table", "tables", "write_report"]

#: Methods whose standard deviations are WLS's (no σ% column of their own).
GA_METHODS = ("wls-ga", "pc-wls-ga")
#: A base parameter whose relative standard deviation exceeds this (%) is badly identified
#: (flagged here and in each method's ``base_poorly_identified``).
BAD_REL_STD_PCT = 10.0


def _summary_rows(result: dict[str, Any]) -> list[list[Any]]:
    sess, prep, base = result["session"], result["preprocessing"], result["base"]
    rows: list[list[Any]] = [
        ["robot", f"{result['robot']['name']} ({', '.join(result['robot']['joints'])})"],
        ["session", f"{sess['path']} ({sess['samples']} samples, {sess['duration_s']:.1f} s)"],
        ["filter", f"{prep['filter']} order {prep['order']}, cutoff {prep['cutoff_hz']:.4g} Hz"
                   f"{', zero phase' if prep.get('zero_phase') else ''}"],
        ["trim / decimate", f"{prep['trim_s']:.4g} s / {prep['decimate']}"],
        ["derivative", prep["derivative"]],
        ["base", f"rank {base['rank']}, condition number {base['condition_number']:.4g}"],
    ]
    if "samples_used" in prep:
        rows.insert(2, ["samples used", f"{prep['samples_used']} in {prep.get('segments', 1)} "
                                        "segment(s)"])
    for m, rec in result["methods"].items():
        model = rec.get("model")
        if isinstance(model, dict):
            sign = model.get("coulomb_sign", {})
            text = f"{model.get('friction')}, Coulomb sign {sign.get('kind')}"
            if sign.get("kind") != "sign":
                text += f" (v0 {sign.get('v0')} rad/s)"
            if model.get("vs"):
                text += ", vs " + " ".join(f"{v:.4g}" for v in model["vs"]) + " rad/s"
            rows.append([f"friction ({m})", text])
    ga = result["methods"].get("wls-ga", {}).get("ga")
    if ga:
        rows.append(["GA", f"population {ga['population']}, gene bits {ga['gene_bits']}, "
                           f"crossover {ga['crossover']}, mutation {ga['mutation']}, "
                           f"generations {ga['generations']}, seed {ga['seed']}"])
    return rows


def _jitter(fig: dict[str, Any]) -> str:
    return (f"p50 {fig['p50_s'] * 1e6:.4g} µs ({fig['p50_pct']:.3g} %), "
            f"p99 {fig['p99_s'] * 1e6:.4g} µs ({fig['p99_pct']:.3g} %), "
            f"max {fig['max_s'] * 1e6:.4g} µs ({fig['max_pct']:.3g} %) of the period")


def _time_base_rows(tb: dict[str, Any]) -> list[list[Any]]:
    """What was done to ``t`` (``preprocessing.time_base``), for the report."""
    rows: list[list[Any]] = [
        ["what was done", tb["statement"]],
        ["method", f"{tb['method']} (slots from the {tb['slots_from']})"],
        ["period", f"nominal {tb['period_s'] * 1e3:.6g} ms"
                   + (f", fitted {tb['fitted_period_s'] * 1e3:.9g} ms"
                      if tb.get("fitted_period_s") else "")],
        ["segments", f"{tb['segments']} ("
                     + ", ".join(f"{v} {k}" for k, v in tb["segment_decisions"].items())
                     + f"), {tb['gaps']} gap(s) "
                     f"split them (longest {tb['gap_periods_max']:g} periods), "
                     f"{tb['lost_samples']} samples lost inside"],
        ["repaired samples", tb["repaired_samples"]],
        ["late stamps (> half a period)", tb["late_stamps"]],
        ["jitter before", _jitter(tb["jitter_before"])],
        ["jitter after", _jitter(tb["jitter_after"])],
        ["motion check (stamps / grid)", tb["motion_check"]["stamps_over_grid"]],
    ]
    timing = tb.get("timing")
    if isinstance(timing, dict):
        for key, value in timing.items():
            rows.append([f"timing block: {key}", str(value)])
    else:
        rows.append(["timing block", "none: t was taken as given"])
    return rows


def _dash(x: Any) -> Any:
    return "-" if x is None else x


def _quality_rows(result: dict[str, Any]) -> list[list[Any]]:
    q = result["data_quality"]
    th = q.get("thresholds", {})
    joints = result["robot"]["joints"]
    tb = result["preprocessing"].get("time_base", {})
    rows: list[list[Any]] = [
        ["invalid rows", f"{q['invalid_rows']} of {q['rows']}",
         f"{100 * th.get('invalid_fraction', 0):g} % of rows"],
        ["skipped SYNC slots (timing block)", q.get("skipped_sync_slots"),
         f"{100 * th.get('lost_fraction', 0):g} % of rows"],
        ["lost samples inside segments", q.get("lost_samples"),
         f"{100 * th.get('lost_fraction', 0):g} % of rows"],
        ["stale rows (column / timing block)",
         f"{q.get('stale_rows')} ({q.get('stale_rows_valid')} valid) / "
         f"{_dash(q.get('stale_rows_meta'))}", f"{100 * th.get('stale_fraction', 0):g} % of rows, "
                                        "none valid"],
        ["ambiguous answers (timing block)", q.get("ambiguous_answers_meta"),
         f"{100 * th.get('stale_fraction', 0):g} % of rows with stale"],
    ]
    if tb:
        rows.append(["stamp jitter p99 (before repair)",
                     f"{tb['jitter_before']['p99_pct']:.3g} % of the period",
                     f"{100 * th.get('jitter_p99_fraction_of_period', 0):g} %"])
    rows.append(["clipped rows (column)", f"{q.get('clipped_rows')} "
                 f"({q.get('clipped_rows_valid')} valid)",
                 f"{100 * th.get('clipped_fraction', 0):g} % of valid rows"])
    runs = q.get("torque_at_max_longest_run", [])
    rows.append(["torque at its largest magnitude (longest run)",
                 ", ".join(f"{j} {r}" for j, r in zip(joints, runs, strict=False)),
                 f"{th.get('clip_run_samples', '-')} samples"])
    rows.append(["standstill", f"{100 * q.get('standstill_fraction', 0):.3g} % of samples",
                 f"{100 * th.get('standstill_fraction', 0):g} %"])
    return rows


def _sections(result: dict[str, Any]) -> list[tuple[str, Sequence[str], list[list[Any]]]]:
    joints = result["robot"]["joints"]
    methods = list(result["methods"])
    out: list[tuple[str, Sequence[str], list[list[Any]]]] = []
    out.append(("Run", ["item", "value"], _summary_rows(result)))
    out.append((
        "Training torque RMS (N·m)",
        ["joint", *methods],
        [[j, *(result["methods"][m]["train_rms"][k] for m in methods)]
         for k, j in enumerate(joints)],
    ))
    for v in result["validation"]:
        ms = list(v["rms"])
        out.append((
            f"Validation '{v['label']}' torque RMS (N·m) ({v['session']})",
            ["joint", *ms],
            [[j, *(v["rms"][m][k] for m in ms)] for k, j in enumerate(joints)],
        ))
        imp = v.get("improvement_vs_wls_pct", {})
        if imp:
            mi = list(imp)
            out.append((
                f"Validation '{v['label']}' improvement vs WLS (%)",
                ["joint", *mi],
                [[j, *(imp[m][k] for m in mi)] for k, j in enumerate(joints)],
            ))
    cv = result.get("cross_validation")
    if isinstance(cv, dict) and cv.get("rms"):
        ms = list(cv["rms"])
        out.append((
            f"Cross-validation torque RMS (N·m), {cv['folds']} folds ({cv['split']})",
            ["joint", *ms],
            [[j, *(cv["rms"][m][k] for m in ms)] for k, j in enumerate(joints)],
        ))
    out.append((
        "Physical consistency",
        ["method", "physically consistent", "inconsistent"],
        [[m, _yes_no(rec.get("physically_consistent")),
          "; ".join(f"{e.get('joint')}: {e.get('what')}" for e in rec.get("inconsistent", []))
          or "-"]
         for m, rec in result["methods"].items()],
    ))
    base = result["base"]
    header = ["#", "base parameter"]
    for m in methods:
        header += [m, f"{m} σ%"] if m not in GA_METHODS else [m]
    rows = []
    for i, name in enumerate(base["names"]):
        row: list[Any] = [i + 1, name if len(name) <= 60 else name[:57] + "..."]
        for m in methods:
            rec = result["methods"][m]
            row.append(rec["base"][i])
            if m not in GA_METHODS:
                rel = rec.get("base_rel_std_pct")
                row.append(_flagged(rel[i]) if rel else None)
        rows.append(row)
    out.append((
        f"Base parameters (rank {base['rank']}, condition number {base['condition_number']:.4g})",
        header,
        rows,
    ))
    tb = result["preprocessing"].get("time_base")
    if isinstance(tb, dict) and "statement" in tb:
        out.append(("Time base", ["item", "value"], _time_base_rows(tb)))
    if isinstance(result.get("data_quality"), dict):
        out.append(("Data quality", ["item", "value", "warns above"], _quality_rows(result)))
    return out




def _flagged(rel: float | None) -> Any:
    """``σ%`` cell: the number, or ``"<σ%> (poor)"`` above :data:`BAD_REL_STD_PCT`."""
    if rel is None:
        return None
    return rel if rel <= BAD_REL_STD_PCT else f"{rel:.3g} (poor)"


def _yes_no(v: Any) -> str:
    return "-" if v is None else ("yes" if v else "no")


def table_data(result: dict[str, Any]) -> dict[str, Any]:
    """The tables of :func:`tables` as data (``ident show --json``): ``{"tables":
    [{"title", "header", "rows"}], "warnings": [...]}``, the cells as the tables hold them
    before formatting (numbers as numbers, ``None`` for an empty cell)."""
    return {
        "tables": [{"title": title, "header": list(header), "rows": [list(r) for r in rows]}
                   for title, header, rows in _sections(result)],
        "warnings": list(result.get("warnings") or []),
    }


def tables(result: dict[str, Any]) -> str:
    """Every table of a result as aligned plain text."""
    parts = []
    for title, header, rows in _sections(result):
        parts.append(f"{title}\n{format_table(header, rows)}")
    warnings = result.get("warnings") or []
    if warnings:
        parts.append("Warnings\n" + "\n".join(f"- {w}" for w in warnings))
    return "\n\n".join(parts) + "\n"


def write_report(path: Path, result: dict[str, Any], figures: Sequence[str] = ()) -> Path:
    """Write ``report.md`` (tables and embedded PNGs) atomically."""
    prep = result["preprocessing"]
    sess = result["session"]
    lines = [
        f"# Identification report: {result['robot']['name']}",
        "",
        f"- session: `{sess['path']}` ({sess['samples']} samples, {sess['duration_s']:.1f} s, "
        f"sha256 `{sess['sha256'][:12]}…`)",
        f"- joints: {', '.join(result['robot']['joints'])}",
        f"- preprocessing: {prep['filter']} order {prep['order']}, cutoff "
        f"{prep['cutoff_hz']:.3g} Hz, zero phase {prep['zero_phase']}, trim {prep['trim_s']:.3g} s,"
        f" decimate {prep['decimate']}; derivative: {prep['derivative']}",
        "- methods: " + ", ".join(
            f"{m} ({r['seconds']:.2f} s)" for m, r in result["methods"].items()
        ),
        "",
    ]
    for note in sess.get("notes", []):
        lines.append(f"> {note}")
    warnings = result.get("warnings") or []
    if warnings:
        lines += ["", "## Warnings", ""]
        lines += [f"- **warning**: {w}" for w in warnings]
        lines.append("")
    for title, header, rows in _sections(result):
        lines += [f"## {title}", "", format_table(header, rows, markdown=True), ""]
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{name}]({name})" for name in figures]
        lines.append("")
    return write_text_atomic(path, "\n".join(lines))
