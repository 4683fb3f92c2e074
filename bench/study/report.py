"""The Markdown of ``docs/study/``: Tables 2 and 3 beside the paper's, base parameters
against the truth, run times, and the findings the README states."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.study import paper
from bench.study.analysis import SetResult, family
from bench.study.stats import Cell, improvement, method_order, pooled, seed_spread

__all__ = ["WELL_EXCITED_PCT", "findings", "params_md", "table2_md", "table3_md",
           "timing_md", "well_excited"]

VAL_LABELS = ("fourier", "line", "arc")
TITLES = {"fourier": "Fourier series validation trajectory",
          "line": "straight-line validation trajectory",
          "arc": "circular-arc validation trajectory"}
#: A base parameter is well excited when WLS's own relative std is below this (%).
WELL_EXCITED_PCT = 2.0


def _md(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _paper_cols(table: dict, label: str) -> list[str]:
    return [f"paper {m.upper()}" for m in paper.METHODS if m in table[label]]


def table2_md(sets: Sequence[SetResult], preset: str, digits: int = 3) -> str:
    """Table 2 analogue: RMS (N·m) per joint, method and validation trajectory."""
    methods = method_order(sets)
    out = [f"### Table 2 analogue, preset `{preset}`: RMS of the joint torque error, N·m\n",
           f"Ours: mean ± std over {len(sets)} recording sets (noise drawn anew in each) "
           "and, for the GA methods, over every GA seed too. Paper: Table 2 as printed "
           "(every cell legible in the seed text).\n"]
    for label in VAL_LABELS:
        cells = {m: pooled(sets, m, label) for m in methods}
        rows = []
        for j in range(len(cells[methods[0]])):
            row = [str(j + 1)] + [f"{paper.TABLE2[label][m][j]:.2f}" for m in paper.METHODS]
            row += [cells[m][j].text(digits) for m in methods]
            rows.append(row)
        out.append(f"**{TITLES[label]}**\n")
        out.append(_md(["joint", *_paper_cols(paper.TABLE2, label),
                        *[f"ours {m}" for m in methods]], rows))
    return "\n".join(out)


def table3_md(sets: Sequence[SetResult], preset: str) -> str:
    """Table 3 analogue: improvement over WLS, %, paired per recording set."""
    methods = [m for m in method_order(sets) if m != "wls"]
    out = [f"### Table 3 analogue, preset `{preset}`: improvement over WLS, %\n",
           "`(RMS_WLS - RMS_method) / RMS_WLS · 100` per recording set (the same recordings "
           "for both methods), then mean ± std. Paper: Table 3 as printed.\n"]
    for label in VAL_LABELS:
        cells = {m: improvement(sets, m, label) for m in methods}
        rows = []
        for j in range(len(cells[methods[0]])):
            row = [str(j + 1)] + [f"{paper.TABLE3[label][m][j]:.2f}"
                                  for m in ("ols", "wls-ga")]
            row += [cells[m][j].text(2) for m in methods]
            rows.append(row)
        out.append(f"**{TITLES[label]}**\n")
        out.append(_md(["joint", "paper OLS", "paper WLS-GA",
                        *[f"ours {m}" for m in methods]], rows))
    bad = paper.table3_consistency()
    if bad:
        out.append("Paper cells of Table 3 that do not follow from its Table 2: "
                   + "; ".join(bad) + ".\n")
    return "\n".join(out)


def well_excited(sets: Sequence[SetResult]) -> np.ndarray:
    """(r,) bool: WLS's relative std below :data:`WELL_EXCITED_PCT` in every set."""
    rel = np.array([100.0 * s.wls_std / np.maximum(np.abs(s.truth), 1e-12) for s in sets])
    return np.all(rel < WELL_EXCITED_PCT, axis=0)


def _floor_err(floor: dict | None, i: int) -> str:
    if floor is None or floor["truth"][i] == 0:
        return ""
    return f"{100.0 * (floor['base'][i] - floor['truth'][i]) / abs(floor['truth'][i]):+.2f}"


def params_md(sets: Sequence[SetResult], preset: str, floor: dict | None = None) -> str:
    """Identified base parameters against the simulator's truth."""
    truth = sets[0].truth
    methods = [m for m in method_order(sets)
               if all(s.base[k].size == truth.size for s in sets for k in s.base
                      if family(k) == m)]
    est = {m: np.array([s.base[k] for s in sets for k in s.base if family(k) == m])
           for m in methods}
    wls_sigma = np.mean([s.wls_std for s in sets], axis=0)
    good = well_excited(sets)
    rows = []
    for i, name in enumerate(sets[0].base_names):
        e = est["wls"][:, i]
        err = 100.0 * (e.mean() - truth[i]) / abs(truth[i]) if truth[i] != 0 else np.nan
        row = [str(i), f"`{name}`" if len(name) < 60 else f"`{name[:57]}…`",
               "yes" if good[i] else "", f"{truth[i]:.5g}", f"{wls_sigma[i]:.2g}"]
        for m in methods:
            v = est[m][:, i]
            row.append(f"{v.mean():.5g} ± {v.std(ddof=1) if v.size > 1 else 0.0:.2g}")
        row.append("" if not np.isfinite(err) else f"{err:+.2f}")
        row.append(_floor_err(floor, i))
        rows.append(row)
    head = (f"### Base parameters, preset `{preset}`: identified vs the simulator's truth\n\n"
            f"Truth: the simulator's true parameters (`<session>.truth.json`) mapped to the "
            f"base. Columns per method: mean ± std over the {len(sets)} recording sets (GA: "
            f"and seeds). `WLS σ`: WLS's own standard deviation (mean over sets). "
            f"`well excited`: WLS's relative σ below {WELL_EXCITED_PCT} % in every set. "
            f"`WLS err %`: mean WLS estimate against the truth. `noise-free err %`: WLS on "
            f"the simulator's own noise-free truth (`q`, `tau_true` at every SYNC) of the "
            f"first training session, against the truth: what no estimator can remove.\n\n")
    return head + _md(["#", "base parameter", "well excited", "truth", "WLS σ",
                       *methods, "WLS err %", "noise-free err %"], rows)


def timing_md(by_preset: dict[str, Sequence[SetResult]]) -> str:
    """Wall time of each estimator (s): mean ± std over sets and seeds."""
    rows = []
    for preset, sets in by_preset.items():
        for m in method_order(sets):
            v = [s.seconds[k] for s in sets for k in s.seconds if family(k) == m]
            c = Cell(float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v))
            rows.append([preset, m, f"{c.mean:.4f} ± {c.std:.4f}", str(c.count)])
    return _md(["preset", "method", "seconds per run", "runs"], rows)


def findings(sets: Sequence[SetResult], floor: dict | None = None) -> dict[str, Any]:
    """The figures the README's text quotes, per preset."""
    out: dict[str, Any] = {}
    for m in ("ols", "wls-ga", "pc-wls", "pc-wls-ga"):
        if m not in method_order(sets):
            continue
        imp = {lab: improvement(sets, m, lab) for lab in VAL_LABELS}
        means = np.array([[c.mean for c in imp[lab]] for lab in VAL_LABELS])
        stds = np.array([[c.std for c in imp[lab]] for lab in VAL_LABELS])
        out[m] = {"best": float(means.max()), "worst": float(means.min()),
                  "mean": float(means.mean()),
                  "better_cells": int(np.sum(means - stds > 0)),
                  "worse_cells": int(np.sum(means + stds < 0)), "cells": int(means.size),
                  "max_std": float(stds.max())}
    ga = [(v[0], v[1]) for s in sets for k, v in s.ga_fitness.items()
          if family(k) == "wls-ga"]
    if ga:
        seed_norm = np.array([1.0 / a - 1.0 for a, _ in ga])
        best_norm = np.array([1.0 / b - 1.0 for _, b in ga])
        out["ga_norm_gain_pct"] = float(np.mean(100.0 * (seed_norm - best_norm) / seed_norm))
        out["ga_never_worse"] = bool(np.all(best_norm <= seed_norm * (1 + 1e-12)))
        out["ga_seed_spread"] = {lab: seed_spread(sets, "wls-ga", lab).tolist()
                                 for lab in VAL_LABELS}
    truth = sets[0].truth
    good = well_excited(sets)
    e = np.array([s.base["wls"] for s in sets])
    rel = np.abs(e.mean(axis=0) - truth) / np.maximum(np.abs(truth), 1e-12)
    out["well_excited"] = int(good.sum())
    out["well_excited_max_err_pct"] = float(100 * rel[good].max()) if good.any() else None
    out["cond"] = float(np.mean([s.cond for s in sets]))
    if floor is not None and good.any():
        fe = np.abs(floor["base"] - floor["truth"]) / np.maximum(np.abs(floor["truth"]), 1e-12)
        out["floor_max_err_pct"] = float(100 * fe[good].max())
        out["floor_median_err_pct"] = float(100 * np.median(fe[good]))
        out["floor_rms"] = [float(x) for x in floor["train_rms"]]
    return out
