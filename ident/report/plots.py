"""PNG figures of an identification run (matplotlib, Agg backend, imported lazily).

- ``validation_<label>.png``: measured vs predicted torque per joint for one
  validation set (the paper's Figure 2d-f);
- ``rms_<label>.png``: torque-error RMS per joint and method (Figure 2g-i);
- ``ga_fitness.png``: the GA's best fitness per generation.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ident.kit.atomic import write_atomic

if TYPE_CHECKING:
    from ident.validation import ValidationData

__all__ = ["ga_fitness", "pyplot", "rms_bars", "save_figure", "validation_torques", "write_all"]

log = logging.getLogger(__name__)

_COLORS = {"ols": "tab:orange", "wls": "tab:green", "wls-ga": "tab:red"}


def save_figure(fig: Any, path: str | Path, dpi: int) -> Path:
    """``fig.savefig`` through :func:`ident.kit.atomic.write_atomic` (never half a picture on
    disk), in the format the file name's suffix says (matplotlib's default without one)."""
    p = Path(path)
    fmt = p.suffix.lstrip(".").lower() or None
    return write_atomic(p, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt))


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


#: matplotlib's pyplot on the Agg backend (for other figure writers: ``ident.fleet.plots``)
pyplot = _pyplot


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label) or "set"


def validation_torques(
    path: Path, data: ValidationData, joints: Sequence[str], method: str | None = None
) -> Path:
    """Measured vs predicted torque, one panel per joint; every method unless ``method``."""
    plt = _pyplot()
    n = len(joints)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.3 * rows), sharex=True, squeeze=False)
    methods = [method] if method else list(data.predicted)
    for k, name in enumerate(joints):
        ax = axes[k // cols][k % cols]
        ax.plot(data.t, data.measured[:, k], color="black", lw=1.0, label="measured")
        for m in methods:
            ax.plot(data.t, data.predicted[m][:, k], lw=0.9, color=_COLORS.get(m), label=m,
                    ls="--")
        ax.set_ylabel(f"{name} [N·m]")
        ax.grid(alpha=0.3)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0][0].legend(loc="upper right", fontsize=7)
    fig.suptitle(f"Validation '{data.label}': measured vs predicted joint torque")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def rms_bars(path: Path, record: dict[str, Any], joints: Sequence[str]) -> Path:
    """Grouped bars: torque-error RMS per joint, one bar per method."""
    plt = _pyplot()
    rms = record["rms"]
    methods = list(rms)
    x = np.arange(len(joints))
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, m in enumerate(methods):
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, rms[m], width, label=m,
               color=_COLORS.get(m))
    ax.set_xticks(x, list(joints))
    ax.set_ylabel("RMS torque error [N·m]")
    ax.set_title(f"Validation '{record['label']}': RMS per joint and method")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def ga_fitness(path: Path, best_fitness: Sequence[float]) -> Path:
    """Best fitness per GA generation."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(np.arange(1, len(best_fitness) + 1), best_fitness, marker=".", lw=1)
    ax.set_xlabel("generation")
    ax.set_ylabel("best fitness")
    ax.set_title("WLS-GA: best fitness per generation")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def write_all(out_dir: Path, result: dict[str, Any], data: Sequence[ValidationData]) -> list[str]:
    """Write every figure of a run into ``out_dir``; return their file names."""
    joints = result["robot"]["joints"]
    names: list[str] = []
    for rec, d in zip(result["validation"], data, strict=True):
        slug = _slug(rec["label"])
        names.append(validation_torques(out_dir / f"validation_{slug}.png", d, joints).name)
        names.append(rms_bars(out_dir / f"rms_{slug}.png", rec, joints).name)
    ga = result["methods"].get("wls-ga", {}).get("ga")
    if ga and ga.get("best_fitness"):
        names.append(ga_fitness(out_dir / "ga_fitness.png", ga["best_fitness"]).name)
    return names
