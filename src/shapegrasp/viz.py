"""Pictures: grippers, clouds and grasps drawn from three orthographic views (matplotlib, Agg).

Nothing here needs a display or OpenGL.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["VIEWS", "draw_gripper", "draw_cloud", "scatter_views", "save"]

# (title, horizontal axis, vertical axis) for three orthographic views
VIEWS = (("front (x-z)", 0, 2), ("side (y-z)", 1, 2), ("top (x-y)", 0, 1))
AXIS = "xyz"


def scatter_views(axes, points: np.ndarray, s: float = 1.0, c="0.6", label: str | None = None, **kw) -> None:
    """Scatter ``points (N, 3)`` into the three view axes."""
    for ax, (_, i, j) in zip(axes, VIEWS):
        ax.scatter(points[:, i], points[:, j], s=s, c=c, label=label, linewidths=0, **kw)


def _finish(axes, title_prefix: str = "") -> None:
    for ax, (name, i, j) in zip(axes, VIEWS):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{AXIS[i]} [m]")
        ax.set_ylabel(f"{AXIS[j]} [m]")
        ax.set_title(f"{title_prefix}{name}", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)


def save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def draw_gripper(gripper, path: str | Path) -> Path:
    """Each preshape's full surface G (grey), inner surface S (red, normals as ticks) and TCP."""
    P = len(gripper.preshapes)
    fig, axes = plt.subplots(P, 3, figsize=(11, 3.2 * P), squeeze=False)
    for row, p in zip(axes, gripper.preshapes):
        scatter_views(row, p.points_G, s=1.5, c="0.7")
        scatter_views(row, p.points_S, s=4, c="tab:red", label="S (inner surface)")
        for ax, (_, i, j) in zip(row, VIEWS):
            tip = p.points_S + 0.008 * p.normals_S
            ax.plot(
                np.stack([p.points_S[:, i], tip[:, i]]),
                np.stack([p.points_S[:, j], tip[:, j]]),
                c="tab:red", lw=0.3, alpha=0.6,
            )  # fmt: skip
            ax.scatter([p.tcp[i]], [p.tcp[j]], marker="*", s=90, c="tab:blue", label="TCP", zorder=5)
            ax.scatter([0], [0], marker="+", s=60, c="k", label="flange", zorder=5)
        joints = ", ".join(f"{k}={v:.3f}" for k, v in p.joints.items())
        _finish(row, f"{p.name}: ")
        row[0].text(0.0, 1.12, joints, transform=row[0].transAxes, fontsize=7)
    axes[0][2].legend(loc="upper right", fontsize=7, markerscale=2)
    fig.suptitle(f"gripper {gripper.name!r}: G grey, S red, TCP blue (gripper frame, +z approach)", fontsize=11)
    return save(fig, path)


def draw_cloud(points: np.ndarray, path: str | Path, table: np.ndarray | None = None, title: str = "") -> Path:
    """A cloud from three views; table points (if split) in a lighter colour."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    if table is not None and len(table):
        scatter_views(axes, table, s=1, c="0.75", label="table")
    z = points[:, 2]
    scatter_views(axes, points, s=2, c=z, cmap="viridis", label="object")
    _finish(axes)
    fig.suptitle(title or f"{len(points)} points", fontsize=11)
    return save(fig, path)
