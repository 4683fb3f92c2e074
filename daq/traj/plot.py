"""Trajectory plots: q, dq, ddq per joint (degrees) and the tool path (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from daq.traj.base import Trajectory
from ident.report.plots import save_figure

__all__ = ["plot_trajectory"]


def plot_trajectory(
    traj: Trajectory,
    out: str | Path,
    *,
    robot: Any = None,
    rate_hz: float = 100.0,
    title: str = "",
) -> Path:
    """Write a PNG of ``traj``: three panels (q, dq, ddq, in °, °/s, °/s²) and, when
    ``robot`` (``.model``, ``.tcp_frame``) is given, the tool path in 3-D. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traj.times(rate_hz)
    q, dq, ddq = traj.sample(t)
    names = getattr(robot, "joint_names", None) or [f"q{i + 1}" for i in range(traj.n_joints)]
    fig = plt.figure(figsize=(13, 8))
    cols = 2 if robot is not None else 1
    labels = ("q [°]", "dq [°/s]", "ddq [°/s²]")
    for row, (arr, label) in enumerate(zip((q, dq, ddq), labels, strict=True)):
        ax = fig.add_subplot(3, cols, row * cols + 1)
        for j in range(traj.n_joints):
            ax.plot(t, np.degrees(arr[:, j]), lw=1.0, label=names[j])
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if row == 0:
            ax.legend(fontsize=7, ncol=3)
        if row == 2:
            ax.set_xlabel("t [s]")
    if robot is not None:
        import pinocchio as pin

        data = robot.model.createData()
        fid = robot.model.getFrameId(robot.tcp_frame)
        pts = np.empty((t.size, 3))
        for k, qk in enumerate(q):
            pin.framesForwardKinematics(robot.model, data, qk)
            pts[k] = data.oMf[fid].translation
        ax3 = fig.add_subplot(1, 2, 2, projection="3d")
        ax3.plot(pts[:, 0], pts[:, 1], pts[:, 2], lw=1.0)
        ax3.scatter(*pts[0], color="green", label="start")
        ax3.scatter(*pts[-1], color="red", label="end")
        ax3.set_xlabel("x [m]")
        ax3.set_ylabel("y [m]")
        ax3.set_zlabel("z [m]")
        ax3.set_title(f"tool path ({robot.tcp_frame})")
        ax3.legend(fontsize=7)
    fig.suptitle(title or f"{traj.kind} trajectory, {traj.duration:.1f} s")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=90)
    plt.close(fig)
    return out
