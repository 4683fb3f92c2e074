"""The analogue of the paper's Figure 2: joint trajectories, measured against predicted
torque, RMS bars, one PNG per preset (rows: second Fourier, straight line, circular arc)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bench.study.analysis import SetResult, family
from bench.study.stats import method_order, pooled

__all__ = ["figure2"]

VAL_LABELS = ("fourier", "line", "arc")
TITLES = {"fourier": "Fourier series", "line": "straight line", "arc": "circular arc"}


def figure2(sets: Sequence[SetResult], out: Path, preset: str, ga_key: str) -> Path:
    """Write ``out`` (PNG) from the first set's plot data and every set's RMS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = sets[0]
    methods = method_order(sets)
    fig, axes = plt.subplots(3, 3, figsize=(16, 12), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, label in enumerate(VAL_LABELS):
        d = first.plot[label]
        ax = axes[row, 0]
        for j in range(d["q"].shape[1]):
            ax.plot(d["t_q"], np.degrees(d["q"][:, j]), color=colors[j], label=f"joint {j + 1}")
        ax.set(title=f"({'abc'[row]}) {TITLES[label]}: joint positions", xlabel="t / s",
               ylabel="q / °")
        ax.legend(fontsize=7, ncol=2)
        ax = axes[row, 1]
        pred = d["predicted"][ga_key]
        for j in range(d["measured"].shape[1]):
            ax.plot(d["t"], d["measured"][:, j], color=colors[j], lw=1.0)
            ax.plot(d["t"], pred[:, j], color=colors[j], lw=1.0, ls="--")
        ax.set(title=f"({'def'[row]}) {TITLES[label]}: measured (solid) vs WLS-GA (dashed)",
               xlabel="t / s", ylabel="τ / N·m")
        ax = axes[row, 2]
        width = 0.8 / len(methods)
        x = np.arange(first.truth.size and d["measured"].shape[1])
        for i, m in enumerate(methods):
            cells = pooled(sets, m, label)
            ax.bar(x + i * width, [c.mean for c in cells], width,
                   yerr=[c.std for c in cells], label=m, capsize=2)
        ax.set_yscale("log")
        ax.set_xticks(x + 0.4 - width / 2, [f"J{j + 1}" for j in x])
        ax.set(title=f"({'ghi'[row]}) {TITLES[label]}: RMS of the torque error "
               f"(mean ± std)", ylabel="RMS / N·m")
        ax.legend(fontsize=7)
    fig.suptitle(f"Figure 2 analogue, preset {preset!r} (trajectories and torques: first "
                 f"recording set, {family(ga_key)} with GA seed {ga_key.split('#')[-1]}; "
                 f"bars: every set and seed)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
