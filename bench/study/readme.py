"""``docs/study/README.md``: what the study ran, what holds of the paper and what does not,
and why. The figures in the text are this run's; the reasoning is fixed text."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.study import paper, recordings, report
from bench.study.analysis import PAPER_GA, SetResult
from bench.study.stats import improvement, pooled

__all__ = ["readme"]

VAL = ("fourier", "line", "arc")


def _pm(c: Any, d: int = 1) -> str:
    return f"{c.mean:+.{d}f} ± {c.std:.{d}f}"


def _claims(sets: Sequence[SetResult]) -> list[list[str]]:
    """The paper's headline numbers against ours, same cells."""
    rows = []
    ga = improvement(sets, "wls-ga", "fourier")
    rows.append(["WLS-GA vs WLS, Fourier, joint 1 (Table 3)", "+66.85 %", _pm(ga[0]) + " %"])
    for lab in VAL:
        g = improvement(sets, "wls-ga", lab)
        rows.append([f"WLS-GA vs WLS, {lab}, joints 1–3", ", ".join(
            f"{x:+.1f}" for x in paper.TABLE3[lab]["wls-ga"][:3]) + " %",
            ", ".join(_pm(c) for c in g[:3]) + " %"])
        rows.append([f"WLS-GA vs WLS, {lab}, joints 4–6", ", ".join(
            f"{x:+.1f}" for x in paper.TABLE3[lab]["wls-ga"][3:]) + " %",
            ", ".join(_pm(c) for c in g[3:]) + " %"])
    o = improvement(sets, "ols", "fourier")
    rows.append(["OLS vs WLS, Fourier, joints 1–6 (Table 3)", ", ".join(
        f"{x:+.1f}" for x in paper.TABLE3["fourier"]["ols"]) + " %",
        ", ".join(_pm(c) for c in o) + " %"])
    w = pooled(sets, "wls-ga", "fourier")[0]
    ol = pooled(sets, "ols", "fourier")[0]
    rows.append(["WLS-GA vs OLS, Fourier, joint 1 (abstract: 'up to 78.0 %')",
                 f"{100 * (61.40 - 13.30) / 61.40:+.1f} %",
                 f"{100 * (ol.mean - w.mean) / ol.mean:+.2f} % (of the means)"])
    return rows


def _md(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    return report._md(header, rows)


def _name(traj: str) -> str:
    return traj.rsplit("/", 1)[-1].removesuffix(".traj.json")


def _verdict(f: dict[str, Any], m: str) -> str:
    x = f.get(m)
    if not isinstance(x, dict):
        return "not run"
    return (f"mean improvement over WLS {x['mean']:+.2f} % over the {x['cells']} "
            f"joint × trajectory cells (best cell {x['best']:+.2f} %, worst {x['worst']:+.2f} %); "
            f"better than WLS by more than one spread in {x['better_cells']} cells, worse by "
            f"more than one spread in {x['worse_cells']}")


def readme(cfg: Any, by_preset: dict[str, Sequence[SetResult]], exc_rows: list[dict[str, Any]],
           summary: dict[str, Any], files: list[str]) -> str:
    presets = list(by_preset)
    n_sets = len(next(iter(by_preset.values())))
    tr = cfg.trajs()
    L = []
    L.append("# The paper's experiment, rerun on the simulated RH06 cell\n")
    L.append("Liu et al., *Actuators* 2024, 13, 175, Section 4, rerun end to end: "
             "recorded with `daq record --sim`, identified with the paper's three methods "
             "and the project's own, validated on the paper's three kinds of trajectory, "
             "beside the paper's Tables 2 and 3. This folder is the output of one command:\n")
    L.append("```sh\n.venv/bin/python bench/paper_study.py"
             + ("" if cfg.seed == 0 else f" --seed {cfg.seed}") + "\n```\n")
    L.append(f"(`--help` for the options; `--short` is the shortened study the test runs). "
             f"Recording {summary['record_s']:.0f} s, analysis {summary['analyse_s']:.0f} s "
             f"on this run (2 cores, shared; see `timing.md`).\n")
    rec_note = (f"Recordings: {summary['attempts']} `daq record --sim` runs, "
                f"{summary['retried']} of them stopped early by the simulated cell (lost "
                "heartbeat or TPDOs, following error after skipped SYNC slots: the shared "
                "machine) and recorded again with the same seed"
                + (f"; left out after every attempt failed: {'; '.join(summary['failed'])}"
                   if summary["failed"] else "")
                + (f"; sets dropped for it: {', '.join(summary['dropped_sets'])}"
                   if summary["dropped_sets"] else "")
                + ". SYNC cycles lost in the kept sessions, per preset: "
                + ", ".join(f"`{p}` {n}" for p, n in summary["lost_cycles"].items()) + ".\n")
    L.append(rec_note)
    L.append("## What was run\n")
    L.append(
        f"- **Presets**: {', '.join(f'`{p}`' for p in presets)}. "
        + ("`today` is the simulator as it is before the forward-dynamics plant (issue 20) "
           "lands: the recorded torque is inverse dynamics of the true parameters plus "
           "white Gaussian current noise, so the data are the identification model itself. "
           if "today" in presets else "")
        + "\n"
        f"- **Recordings**: per preset {n_sets} sets, each the training session "
        f"(`{_name(tr.train)}`, fifth-order Fourier) and the validation sessions "
        f"`{_name(tr.fourier)}` (second Fourier), `{_name(tr.line)}` (straight tool line), "
        f"`{_name(tr.arc)}` (circular tool arc), every one "
        "a `daq record --sim --traj T --sim-seed S --sim-start trajectory` run with its own "
        "noise seed: the measurement noise is drawn anew in each of the "
        f"{4 * n_sets} sessions per preset. `--sim-start trajectory` starts the simulated "
        "robot at the trajectory's start (no slow approach from the rest pose; same "
        "trajectory rows). The cell is a copy of `fixtures/rh06/` whose following-error "
        f"window is {recordings.FOLLOWING_ERROR_RAD} rad on every joint instead of 0.05 rad: "
        "with the plant's default CSP position gain (Kv 50/s) `fourier5` trips the "
        "shipped window on joint 4 at its 2.43 rad/s peak (0.049 rad lag at constant "
        "speed, more while accelerating) — the paper's excitation cannot be recorded on the "
        "plant as shipped. Its heartbeat timeout and consumer time are "
        f"{recordings.HEARTBEAT_TIMEOUT_MS} ms and {recordings.CONSUMER_TIME_MS} ms instead "
        "of 200 and 250 ms: the in-process simulated drives share the recorder's process, "
        "which the shared machine starved past the shipped times.\n"
        "- **Identification**: what `ident run --phase trajectory --friction threshold` does "
        "(Coulomb + viscous friction, the paper's Eq. 2, with a standstill-aware sign), with "
        "the default preprocessing (zero-phase Butterworth), the regressor built once per "
        "set. Methods: OLS, WLS (per-joint weights 1/σ_j from an "
        "OLS pass), WLS-GA with the paper's settings "
        f"(population {PAPER_GA['population']}, {PAPER_GA['gene_bits']}-bit genes, crossover "
        f"{PAPER_GA['crossover']}, mutation {PAPER_GA['mutation']}, "
        f"{cfg.generations} generations; fitness Eq. 7 on the unweighted torque residual; "
        "search box ±3 WLS σ), and the project's pc-wls (physically consistent WLS, LMI) and "
        f"pc-wls-GA, and where this checkout has them `irls` (Huber IRLS from WLS) and "
        "`wls-auto` (WLS with `--friction auto`, the friction model chosen per joint by "
        "cross-validation: the one method here whose model differs). Each GA method ran "
        f"with {cfg.ga_seeds} GA seeds on every set.\n"
        "- **Spreads**: a cell is mean ± sample std over the sets (and, for GA methods, all "
        "(set, seed) pairs); improvements over WLS are formed per set (paired), then "
        "pooled. `study.json` holds every per-set value.\n")
    L.append("## Paper's headline numbers beside ours\n")
    for p in presets:
        L.append(f"Preset `{p}`:\n")
        L.append(_md(["claim (paper)", "paper", f"ours (`{p}`)"], _claims(by_preset[p])))
    L.append("The full tables: " + ", ".join(f"[`tables_{p}.md`](tables_{p}.md)" for p in presets)
             + ". Every one of the paper's 54 + 54 cells is legible in the seed text and is "
             "quoted there; Figures 1a and 2 are images the seed text does not hold "
             "(captions only).\n")
    for p in presets:
        L.append(report.table2_md(by_preset[p], p))
        L.append(report.table3_md(by_preset[p], p))
    L.append("## What holds and what does not\n")
    for p in presets:
        f = summary[p]
        L.append(f"**Preset `{p}`.**\n")
        L.append(f"- WLS-GA: {_verdict(f, 'wls-ga')}. Largest spread of a cell "
                 f"{f['wls-ga']['max_std']:.2f} points."
                 if isinstance(f.get("wls-ga"), dict) else "- WLS-GA: not run.")
        L.append(f"- OLS: {_verdict(f, 'ols')}.")
        L.append(f"- pc-wls: {_verdict(f, 'pc-wls')}.")
        if "ga_norm_gain_pct" in f:
            L.append(f"- The GA's own objective: the training residual norm ‖ε‖ fell by "
                     f"{f['ga_norm_gain_pct']:.3f} % on average from the WLS seed to the "
                     f"GA's best; never above the seed: {f['ga_never_worse']}.")
        L.append(f"- Base parameters: {f['well_excited']} of "
                 f"{by_preset[p][0].truth.size} are well excited (WLS σ below "
                 f"{report.WELL_EXCITED_PCT} % of the value in every set); the mean WLS "
                 f"estimate of those is within "
                 f"{f['well_excited_max_err_pct']:.1f} % of the truth (worst one). Condition "
                 f"number of the training regressor {f['cond']:.1f}. "
                 f"See [`parameters_{p}.md`](parameters_{p}.md).")
        if "floor_max_err_pct" in f:
            L.append(f"- Without any noise: WLS on the simulator's own noise-free truth of the "
                     f"first training session puts the well-excited base parameters up to "
                     f"{f['floor_max_err_pct']:.1f} % (median {f['floor_median_err_pct']:.1f} "
                     f"%) from the truth, residual RMS "
                     f"{', '.join(f'{x:.2f}' for x in f['floor_rms'])} N·m (joints 1–6): the "
                     f"part of the error no estimator on these data can remove.")
        if "servo_acceleration_gain" in f:
            L.append(f"- Why, on `today`: its \"measured\" torque is inverse dynamics at the "
                     f"servo filter's acceleration at the end of each SYNC period, which is "
                     f"{f['servo_acceleration_gain']:.3f} times the acceleration of the "
                     f"positions it reports (least-squares gain along `fourier5`, "
                     f"`bench.study.analysis.servo_acceleration_gain`): every inertia term "
                     f"is identified about {100 * (1 - f['servo_acceleration_gain']):.0f} % "
                     f"low by every method, and pc-wls, held to physically consistent "
                     f"inertias, pays for it where such a consistent set fits worse.")
        L.append("")
    L.append(_WHY)
    L.append(_contradiction(by_preset))
    L.append("## The excitation question\n")
    L.append(excitation_text(exc_rows, presets[0]))
    L.append("## Files\n")
    L.append("\n".join(f"- [`{x}`]({x})" for x in files)
             + "\n- [`timing.md`](timing.md): run time of each method (not deterministic)"
             "\n- [`study.json`](study.json): every number above, per set\n")
    return "\n".join(L) + "\n"


def _contradiction(by_preset: dict[str, Sequence[SetResult]]) -> str:
    """Where our numbers and the paper's part, in this run's figures."""
    parts = []
    for p, sets in by_preset.items():
        rms13 = [c.mean for lab in VAL for c in pooled(sets, "wls", lab)[:3]]
        ga = [c.mean for lab in VAL for c in improvement(sets, "wls-ga", lab)]
        ols13 = [c.mean for lab in VAL for c in improvement(sets, "ols", lab)[:3]]
        parts.append(f"on `{p}`, WLS's RMS on joints 1–3 is {min(rms13):.2f}–{max(rms13):.2f} "
                     f"N·m, WLS-GA's change against WLS {min(ga):+.1f} to {max(ga):+.1f} % "
                     f"over all 18 cells, OLS's against WLS on joints 1–3 {min(ols13):+.1f} "
                     f"to {max(ols13):+.1f} %")
    return ("**Where our numbers contradict the paper.** The paper's RMS on joints 1–3 is "
            "13–61 N·m (tens of per cent of the joint torque), its WLS-GA gains over WLS "
            "15–67 % on joints 1–3 of every trajectory, its OLS losses against WLS 11–60 % "
            "on the same joints; " + "; ".join(parts) + ". The paper's gains are not "
            "reproduced on either preset, and its OLS losses are far larger than the "
            "statistics of OLS against WLS on the same data allow here. We did not tune the "
            "experiment toward the paper's numbers (the settings are the paper's and the "
            "project's defaults). The one pattern that agrees: WLS-GA is no better than WLS "
            "on the wrist joints 4–6 (the paper: worse in most line and arc cells).\n")


def excitation_text(rows: list[dict[str, Any]], preset: str) -> str:
    if not rows:
        return "Not run (`--no-excitation`).\n"
    tab = []
    for r in rows:
        s = r["set"]
        rel = 100 * s.wls_std / np.maximum(np.abs(s.truth), 1e-12)
        val = np.mean([np.mean(s.val_rms[lab]["wls"]) for lab in VAL])
        tab.append([f"`{r['reading'].key}`", r["reading"].text,
                    f"{r['grid']['cond']:.1f}", f"{s.cond:.1f}",
                    f"{int(np.sum(rel < report.WELL_EXCITED_PCT))} / {s.truth.size}",
                    f"{np.median(rel):.2f}", f"{val:.3f}"])
    out = ("The project ships reading `shipped`: the paper's 0.05 is the base *frequency* in "
           "Hz, ω_f = 2π·0.05 = 0.314 rad/s, which is also the \"0.3 rad/s\" (the spacing of "
           "the harmonics, l·ω_f). The alternatives, designed with the same tool and settings "
           f"(`bench/study_traj/`), each recorded once on preset `{preset}` and identified by "
           "WLS, validated on the study's first validation sets:\n\n")
    out += _md(["reading", "what", "cond (design grid)", "cond (recorded)",
                f"well excited (σ < {report.WELL_EXCITED_PCT} %)", "median rel. σ %",
                "validation RMS, WLS (mean of joints and sets), N·m"], tab)
    out += ("\nNot designed: harmonics at 0.05 + 0.3·(l − 1) rad/s (0.05, 0.35, …, 1.25 "
            "rad/s, a 125.7 s period), which the design tool (harmonics l·ω_f only) cannot "
            "express.\n\n"
            "Which matches Figure 1a cannot be read from the seed text: it holds the figure's "
            "caption only, not the image. What would tell them apart in the figure is its time "
            "axis: one period is 20 s (`shipped`), 20.9 s (`wf=0.3`) or 125.7 s (`wf=0.05` "
            "and the non-harmonic reading); with the paper's acceleration limits (Table 1), "
            "ω_f = 0.05 rad/s also leaves the accelerations far below the limits for any "
            "amplitude that fits the joint ranges. `shipped` and `wf=0.3` are the same "
            "excitation to within the design's spread; `wf=0.05` is the only reading that "
            "changes the identification.\n")
    return out


_WHY = """## Why

**Which estimator is optimal for which noise, on a linear model.** The model is linear in
the base parameters, τ = Φβ + e. With e zero-mean, uncorrelated with Φ, independent across
samples, and of variance σ_j² on joint j, the weighted least-squares estimate with weights
1/σ_j is the best linear unbiased estimate (Gauss–Markov, Aitken) and, for Gaussian e, the
maximum-likelihood one: nothing, a GA included, has a lower parameter variance on such
data. OLS is unbiased too but not minimum-variance when the σ_j differ (the simulated
current noise is 0.8 N·m on joints 1–2 and 0.34–0.57 N·m on the wrist, joint side), which
shows as OLS's losses against WLS above, largest on the wrist joints, whose torques OLS
lets the big joints' residuals outvote. Coloured noise (the low-pass filter colours any
white noise, and a real current loop adds its own) keeps WLS unbiased but no longer
optimal: the remedy is a noise model (GLS, prewhitening), not a search. Noise correlated
with the regressor (closed loop: the position controller reacts to the torque
disturbance, so q, dq, ddq carry it) biases every least-squares estimate; instrumental
variables (IDIM-IV) remove that bias. Outliers or saturation call for robust reweighting
(IRLS). Each has a closed-form or convex answer with a statistical argument behind it.

**What the GA's fitness actually rewards.** Eq. 7, F = 1/(1 + ‖ε‖), rewards a smaller
*training* residual. On the unweighted residual (the quantity the paper's RMS tables
judge) the exact minimiser over all β is OLS, in closed form: a GA started at WLS can
only walk from WLS toward OLS inside its box, and what it gains on ‖ε‖ is the small figure
quoted above. The direction it walks is the big-torque joints' (joints 1–3 carry almost
all of ‖ε‖), at the wrist joints' expense. On the weighted residual WLS is already the
exact minimiser and the GA can at best tie it. Either way the GA's gain is fitted to the
training recording's own noise and to its own trajectory, and has no reason to carry to a
validation recording with other noise and other states: compare the GA rows of the tables
above with their spreads. On a
linear model no reading of Eq. 7 makes WLS-GA 3–4× better than OLS on held-out torque, as
the paper reports (Fourier, joint 1: 61.40 → 13.30 N·m), since OLS is the least-squares
optimum of the same data; that needs a different model, objective or data per method.

**Where a global search can earn its cost.** Where the problem is not linear least
squares in a model class that holds: parameters that enter nonlinearly (a Stribeck
velocity — the project's `--friction stribeck` finds it with a GA stage —, backlash, a
delay between current and position, friction growing with the transmitted load), an
output-error or simulation objective in closed loop (the model's simulated motion against
the measured one), non-convex constraints, or an a-priori model that fixes some
parameters wrongly. There the least-squares seed is itself off and a search over the
right objective can move it; a GA confined to ±3 WLS σ around WLS, on the same
least-squares residual, cannot correct a bias larger than its box, and has no reason to
move toward the truth rather than toward the training noise. The `realistic` preset's
effects (Stribeck, direction-dependent and load-dependent friction, ripple, current
offset, coloured noise, a CAD model 10–30 % off) are of that kind; the table rows above
say whether the paper's GA, on the paper's residual, earns anything from them.
"""
