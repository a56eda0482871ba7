"""Pictures: grippers, clouds and grasps drawn from three orthographic views (matplotlib, Agg).

Nothing here needs a display or OpenGL.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf

__all__ = [
    "pyplot",
    "VIEWS",
    "draw_gripper",
    "draw_cloud",
    "draw_grasps",
    "draw_frames",
    "grasp_points",
    "pose_points",
    "scatter_views",
    "save",
]


def pyplot():
    """matplotlib's pyplot on the Agg backend, chosen here, where figures are drawn (no display is
    needed; importing this module does not touch matplotlib)."""
    import matplotlib

    if matplotlib.get_backend().lower() != "agg":
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# (title, horizontal axis, vertical axis) for three orthographic views
VIEWS = (("front (x-z)", 0, 2), ("side (y-z)", 1, 2), ("top (x-y)", 0, 1))
AXIS = "xyz"


def scatter_views(axes, points: np.ndarray, s: float = 1.0, c="0.6", label: str | None = None, **kw) -> None:
    """Scatter ``points (N, 3)`` into the three view axes."""
    for ax, (_, i, j) in zip(axes, VIEWS):
        ax.scatter(points[:, i], points[:, j], s=s, c=c, label=label, linewidths=0, **kw)


def hand_views(axes, grasp, gripper, color, alpha: float = 0.5, zorder: float = 3) -> None:
    """The hand of ``grasp`` (its preshape's mesh at the grasp's flange pose) in the three view
    axes: triangles drawn far to near, lit by how squarely they face the viewer, with the outline
    of the silhouette darker, so the fingers read as solid and the cloud shows through."""
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgb

    mesh = gripper.preshape_mesh(_preshape_of(grasp, gripper).index)
    T = tf.pose_to_matrix(np.asarray(grasp.pose, dtype=np.float64))
    v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
    tri = v[np.asarray(mesh.faces)]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    base = np.asarray(to_rgb(color))
    for ax, (_, i, j) in zip(axes, VIEWS):
        k = 3 - i - j  # the axis the view looks along: front from -y, side from +x, top from +z
        sign = -1.0 if k == 1 else 1.0
        facing = n[:, k] * sign  # > 0: the face looks at the viewer
        depth = tri[:, :, k].mean(1) * sign
        order = np.argsort(depth)  # far first
        shade = 0.55 + 0.45 * np.abs(facing[order])[:, None]
        cols = np.clip(base[None] * shade + (1.0 - shade) * 0.15, 0.0, 1.0)
        poly = PolyCollection(tri[order][:, :, [i, j]], facecolors=np.c_[cols, np.full(len(order), alpha)],
                              edgecolors=np.c_[cols * 0.6, np.full(len(order), min(1.0, alpha + 0.1))], linewidths=0.2, zorder=zorder)  # fmt: skip
        ax.add_collection(poly)
        ax.update_datalim(tri[:, :, [i, j]].reshape(-1, 2))
        ax.autoscale_view()


def _finish(axes, title_prefix: str = "") -> None:
    for ax, (name, i, j) in zip(axes, VIEWS):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{AXIS[i]} [m]")
        ax.set_ylabel(f"{AXIS[j]} [m]")
        ax.set_title(f"{title_prefix}{name}", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)


def save(fig, path: str | Path, dpi: int = 110, tight_box: bool = True) -> Path:
    """Write ``fig`` to ``path`` (its folder created) and close it. ``tight_box`` crops the canvas to
    what is drawn; the report figures lay themselves out with ``tight_layout`` instead."""
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight" if tight_box else None)
    plt.close(fig)
    return path


def draw_gripper(gripper, path: str | Path) -> Path:
    """Each preshape's full surface G (grey), inner surface S (red, normals as ticks) and TCP."""
    plt = pyplot()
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
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    if table is not None and len(table):
        scatter_views(axes, table, s=1, c="0.75", label="table")
    z = points[:, 2]
    scatter_views(axes, points, s=2, c=z, cmap="viridis", label="object")
    _finish(axes)
    fig.suptitle(title or f"{len(points)} points", fontsize=11)
    return save(fig, path)


# ---------------------------------------------------------------------------------------------
# grasps in the cloud frame

# best grasp first in a strong colour, the others in lighter hues that stay apart from viridis
BEST_COLOR = "#d62728"
OTHER_COLORS = ("#ff7f0e", "#9467bd", "#e377c2", "#8c564b", "#7f7f7f", "#bcbd22", "#17becf")
AXIS_COLORS = ("#e41a1c", "#2ca02c", "#1f4fd6")  # x red, y green, z blue


def _preshape_of(grasp, gripper):
    """The gripper preshape a grasp was planned with (by index, checked against the name)."""
    return gripper.preshape_of(grasp.preshape, int(getattr(grasp, "preshape_index", -1)))


def pose_points(pose: np.ndarray, points_grip: np.ndarray) -> np.ndarray:
    """Map ``points_grip (N, 3)`` through the pose ``T_cloud_grip (7,)``: ``R(q) p + t``.

    Uses :func:`shapegrasp.geometry.transforms.transform_points` in float64, the transform every
    planner uses, so a drawn gripper is where the planner put it.
    """
    import torch

    from shapegrasp.geometry.transforms import transform_points

    T = torch.as_tensor(np.asarray(pose, dtype=np.float64)[:7]).clone()
    T[3:] = T[3:] / T[3:].norm()  # a pose read back from rounded JSON is unit only to ~1e-6
    P = torch.as_tensor(np.asarray(points_grip, dtype=np.float64).reshape(-1, 3))
    return transform_points(T, P).numpy()


def grasp_points(grasp, gripper, surface: str = "G", max_points: int | None = None) -> np.ndarray:
    """The preshape's surface cloud posed by the grasp's flange pose, in the cloud frame.

    Args:
        grasp: a :class:`~shapegrasp.planners.result.Grasp`.
        gripper: the :class:`~shapegrasp.grippers.Gripper` it was planned with.
        surface: ``"G"`` (full surface) or ``"S"`` (inner surface).
        max_points: keep at most this many points (an even stride through the cloud, deterministic).

    Returns:
        ``(N, 3)`` points in the frame of ``grasp.pose``.
    """
    p = _preshape_of(grasp, gripper)
    pts = {"G": p.points_G, "S": p.points_S}[surface]
    if max_points is not None and len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).round().astype(np.int64)]
    return pose_points(grasp.pose, pts)


def _subsample(points: np.ndarray, k: int) -> np.ndarray:
    if len(points) <= k:
        return points
    return points[np.linspace(0, len(points) - 1, k).round().astype(np.int64)]


def _arrow(ax, start, vec, i: int, j: int, color, lw: float = 1.4, zorder: int = 7) -> None:
    """A 2-D arrow for the view (i, j); skipped when the vector points into the page."""
    d = np.array([vec[i], vec[j]])
    if np.hypot(*d) < 1e-4:
        return
    ax.annotate(
        "",
        xy=(start[i] + d[0], start[j] + d[1]),
        xytext=(start[i], start[j]),
        arrowprops=dict(arrowstyle="-|>", color=color, lw=lw, shrinkA=0, shrinkB=0, mutation_scale=10),
        zorder=zorder,
    )


def _fmt(v) -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return "n/a"
    return "n/a" if not np.isfinite(v) else f"{v:.3g}"


def draw_grasps(
    points: np.ndarray,
    grasps,
    gripper,
    path: str | Path,
    table: np.ndarray | None = None,
    top: int = 5,
    title: str = "",
    max_gripper_points: int = 500,
    max_cloud_points: int = 8000,
) -> Path:
    """The cloud and its best grasps from three orthographic views.

    Each grasp is drawn as the hand itself, a shaded, half-transparent mesh of its preshape
    (:meth:`~shapegrasp.grippers.Gripper.preshape_mesh`) posed by the grasp's flange pose, so
    the object stays visible under it; the best grasp in red, the others lighter. Per grasp: the TCP (star), the pre-grasp
    waypoint (circle) and the approach axis (+z, an arrow from the waypoint towards the flange,
    dotted the rest of the way).

    Args:
        points: object cloud ``(N, 3)``, same frame as the grasp poses (coloured by height).
        grasps: list of :class:`~shapegrasp.planners.result.Grasp`, best first, or a ``PlanResult``.
        gripper: the :class:`~shapegrasp.grippers.Gripper` the grasps were planned with.
        path: PNG file to write.
        table: optional table points ``(M, 3)``, drawn light grey.
        top: how many grasps to draw.
        title: figure title (default: method, gripper and grasp count).
        max_gripper_points: unused (the hands are meshes); kept for callers.
        max_cloud_points: the object and table clouds are subsampled to this many points each.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    plt = pyplot()
    if hasattr(grasps, "grasps"):  # a PlanResult
        if not title:
            n = len(grasps.grasps)
            shown = f"top {min(top, n)} of {n} grasps" if n else "no collision-free grasp"
            title = f"{grasps.method} · {grasps.gripper} · {shown}"
        grasps = grasps.grasps
    grasps = list(grasps)[: max(int(top), 0)]
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    if table is not None and len(table):
        scatter_views(axes, _subsample(np.asarray(table).reshape(-1, 3), max_cloud_points), s=1, c="0.82",
                      label="table", zorder=1)  # fmt: skip
    obj = _subsample(points, max_cloud_points)
    if len(obj):
        # over the hands: the object stays visible where a hand covers it
        scatter_views(axes, obj, s=2, c=obj[:, 2], cmap="viridis", label="object (colour = z)", zorder=5)

    from matplotlib.lines import Line2D

    handles = []
    colors = [BEST_COLOR if r == 0 else OTHER_COLORS[(r - 1) % len(OTHER_COLORS)] for r in range(len(grasps))]
    # draw the others first so that the best grasp lies on top
    for rank in reversed(range(len(grasps))):
        g, color, best = grasps[rank], colors[rank], rank == 0
        hand_views(axes, g, gripper, color, alpha=0.4 if best else 0.12, zorder=4 if best else 3)
        approach = quat.to_rotmat(quat.normalize(np.asarray(g.pose, dtype=np.float64)[3:7]))[:, 2]
        pre = np.asarray(g.pregrasp[:3], dtype=np.float64)
        flange = np.asarray(g.pose[:3], dtype=np.float64)
        for ax, (_, i, j) in zip(axes, VIEWS):
            ax.plot([pre[i], flange[i]], [pre[j], flange[j]], ls=":", lw=1.0, c=color, zorder=5)
            _arrow(ax, pre, 0.05 * approach, i, j, color, lw=1.6 if best else 1.0)
        handles.append(
            Line2D(
                [],
                [],
                marker="s",
                ls="",
                ms=7,
                color=color,
                alpha=1.0 if best else 0.6,
                label=f"#{rank + 1} {g.preshape}  score {_fmt(g.score)}",
            )  # fmt: skip
        )
    if grasps:  # markers of all grasps in one call per view (best last, on top)
        order = list(reversed(range(len(grasps))))
        pres = np.array([np.asarray(grasps[r].pregrasp[:3], dtype=np.float64) for r in order])
        tcps = np.array([np.asarray(grasps[r].tcp, dtype=np.float64) for r in order])
        cols = [colors[r] for r in order]
        big = np.array([r == 0 for r in order])
        scatter_views(axes, pres, s=np.where(big, 45, 25), c="none", edgecolors=cols, zorder=6)
        for ax in axes:  # scatter_views sets linewidths=0 for clouds; markers need an edge
            ax.collections[-1].set_linewidths(1.2)
        scatter_views(axes, tcps, s=np.where(big, 150, 70), c=cols, marker="*", zorder=8)
        for ax in axes:
            ax.collections[-1].set_edgecolors("k")
            ax.collections[-1].set_linewidths(0.5)
    handles.reverse()

    _finish(axes)
    if not grasps:
        for ax in axes:
            ax.text(0.5, 0.94, "no collision-free grasp", transform=ax.transAxes, ha="center", va="top",
                    fontsize=11, color="0.25", bbox=dict(fc="white", ec="0.6", alpha=0.85))  # fmt: skip
    else:
        handles += [
            Line2D([], [], marker="*", ls="", ms=10, color="0.3", markeredgecolor="k", label="TCP"),
            Line2D(
                [],
                [],
                marker="o",
                ls="",
                ms=6,
                markerfacecolor="none",
                color="0.3",
                label=f"pre-grasp ({_pregrasp_distance() * 100:.0f} cm back)",
            ),  # fmt: skip
            Line2D([], [], ls=":", marker=">", ms=5, color="0.3", label="approach (+z)"),
        ]
    if len(obj):
        handles.append(Line2D([], [], marker="o", ls="", ms=4, color=plt.get_cmap("viridis")(0.6),
                              label="object (colour = z)"))  # fmt: skip
    if table is not None and len(table):
        handles.append(Line2D([], [], marker="o", ls="", ms=4, color="0.82", label="table"))
    axes[2].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=True,
                   title=f"top {len(grasps)} of gripper {gripper.name!r}" if grasps else None,
                   title_fontsize=8)  # fmt: skip
    if not title:
        title = f"{len(grasps)} grasps" if grasps else "no collision-free grasp"
    fig.suptitle(title, fontsize=11)
    return save(fig, path)


def _pregrasp_distance() -> float:
    from shapegrasp.planners.result import PREGRASP_DISTANCE

    return float(PREGRASP_DISTANCE)


# ---------------------------------------------------------------------------------------------
# the grasp frame of a gripper


def _out_of_page(i: int, j: int) -> np.ndarray:
    """Unit vector pointing out of the page in the view with horizontal axis i and vertical j."""
    return np.cross(np.eye(3)[i], np.eye(3)[j])


def _triad_2d(ax, origin, R, length: float, i: int, j: int, lw: float = 2.0, normal_marker: bool = True) -> None:
    """Axes x, y, z (columns of R) at ``origin``: arrows in the page; ⊙ (out of) / ⊗ (into the page)
    for an axis along the line of sight."""
    n = _out_of_page(i, j)
    for k, (name, color) in enumerate(zip(AXIS, AXIS_COLORS)):
        a = R[:, k] * length
        d = np.array([a[i], a[j]])
        if np.hypot(*d) > 0.2 * length:
            _arrow(ax, origin, a, i, j, color, lw=lw, zorder=9)
            ax.text(origin[i] + 1.18 * d[0], origin[j] + 1.18 * d[1], name, color=color, fontsize=8,
                    fontweight="bold", ha="center", va="center", zorder=10)  # fmt: skip
        elif normal_marker:  # the axis points along the line of sight
            out = float(a @ n) > 0
            ax.scatter([origin[i]], [origin[j]], s=150, facecolors="white", edgecolors=color, linewidths=1.6,
                       zorder=9)  # fmt: skip
            ax.scatter([origin[i]], [origin[j]], s=25 if out else 50, marker="o" if out else "x", c=color,
                       linewidths=1.6, zorder=10)  # fmt: skip


def _label_groups(ax, named: list[tuple[str, np.ndarray]], i: int, j: int, tol: float = 0.006) -> None:
    """One label per group of points that coincide in the view (e.g. flange, TCP and pre-grasp seen
    from above), placed to the left of the group."""
    done = [False] * len(named)
    for a, (name, p) in enumerate(named):
        if done[a]:
            continue
        group = [name]
        for b in range(a + 1, len(named)):
            if not done[b] and np.hypot(named[b][1][i] - p[i], named[b][1][j] - p[j]) < tol:
                group.append(named[b][0])
                done[b] = True
        ax.text(p[i] - 0.012, p[j] - 0.004, "\n= ".join(group), fontsize=7.5, ha="right", va="top", zorder=10,
                bbox=dict(fc="white", ec="none", alpha=0.7, pad=0.5))  # fmt: skip


def draw_frames(gripper, path: str | Path, preshape: int | str = 0, axis_length: float = 0.05) -> Path:
    """The grasp frame of a gripper: flange frame, TCP frame and pre-grasp waypoint.

    Three orthographic views and a perspective view of one preshape: the full surface G (grey),
    the inner surface S (salmon), the axes at the flange (origin) and at the TCP (x red, y green,
    z blue; the TCP frame has the flange's orientation), and the pre-grasp waypoint
    ``PREGRASP_DISTANCE`` back along -z with the approach path. Everything in the gripper frame.

    Args:
        gripper: a :class:`~shapegrasp.grippers.Gripper`.
        path: PNG file to write.
        preshape: preshape index or name (default: the first).
        axis_length: length of the flange axes in metres (the TCP's are 0.6 of it).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    plt = pyplot()
    if isinstance(preshape, str):
        matches = [p for p in gripper.preshapes if p.name == preshape]
        if not matches:
            raise KeyError(f"gripper {gripper.name!r} has no preshape {preshape!r}")
        p = matches[0]
    else:
        p = gripper.preshapes[int(preshape)]
    d = _pregrasp_distance()
    origin = np.zeros(3)
    tcp = np.asarray(p.tcp, dtype=np.float64)
    pre = np.array([0.0, 0.0, -d])
    R = np.eye(3)
    G = _subsample(p.points_G, 2500)
    S = p.points_S

    fig = plt.figure(figsize=(12.5, 10.5))
    axes = [fig.add_subplot(2, 2, k + 1) for k in range(3)]
    scatter_views(axes, G, s=1.5, c="0.65", alpha=0.6, zorder=1)
    scatter_views(axes, S, s=3, c="#f4a582", zorder=2)
    for ax, (_, i, j) in zip(axes, VIEWS):
        # approach path: pre-grasp -> flange -> TCP along +z
        ax.plot([pre[i], tcp[i]], [pre[j], tcp[j]], ls="--", lw=0.8, c="0.35", zorder=3)
        _arrow(ax, pre, 0.4 * (origin - pre), i, j, "0.35", lw=1.0, zorder=3)
        ax.scatter([pre[i]], [pre[j]], s=70, facecolors="none", edgecolors="k", linewidths=1.3, zorder=8)
        _triad_2d(ax, origin, R, axis_length, i, j)
        _triad_2d(ax, tcp, R, 0.5 * axis_length, i, j, lw=1.2, normal_marker=False)
        ax.scatter([tcp[i]], [tcp[j]], marker="*", s=110, c="k", zorder=11)
        _label_groups(ax, [("flange (origin)", origin), ("TCP", tcp), (f"pre-grasp (0, 0, {-d:.2f})", pre)], i, j)
    # include the arrow tips in the limits
    for ax in axes:
        ax.scatter([axis_length * 1.3, -axis_length * 0.6], [axis_length * 1.3, -axis_length * 0.6], s=0)
    _finish(axes)
    for ax, (name, i, j) in zip(axes, VIEWS):
        n = _out_of_page(i, j)
        k = int(np.argmax(np.abs(n)))
        into = f"{AXIS[k]} {'out of' if n[k] > 0 else 'into'} the page ({'⊙' if n[k] > 0 else '⊗'})"
        ax.set_title(f"{name}: looking along {'-' if n[k] > 0 else '+'}{AXIS[k]}, {into}", fontsize=9)

    # perspective view
    ax3 = fig.add_subplot(2, 2, 4, projection="3d")
    Gs = _subsample(G, 1200)
    ax3.scatter(Gs[:, 0], Gs[:, 1], Gs[:, 2], s=1, c="0.6", alpha=0.25, depthshade=False)
    ax3.scatter(S[:, 0], S[:, 1], S[:, 2], s=2, c="#f4a582", depthshade=False)
    for o, L in ((origin, axis_length), (tcp, 0.6 * axis_length)):
        for k, color in enumerate(AXIS_COLORS):
            v = R[:, k] * L
            ax3.quiver(*o, *v, color=color, lw=2, arrow_length_ratio=0.25)
            ax3.text(*(o + 1.2 * v), AXIS[k], color=color, fontsize=8, fontweight="bold")
    ax3.plot([pre[0], tcp[0]], [pre[1], tcp[1]], [pre[2], tcp[2]], ls="--", lw=0.8, c="0.35")
    ax3.scatter(*pre, s=40, facecolors="none", edgecolors="k")
    ax3.scatter(*tcp, marker="*", s=90, c="k")
    ax3.text(*pre, "  pre-grasp", fontsize=7)
    ax3.text(*tcp, "  TCP", fontsize=7)
    lo = np.minimum(np.minimum(G.min(0), pre), -0.6 * axis_length)
    hi = np.maximum(G.max(0), 1.3 * axis_length)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax3.set_xlim(c[0] - r, c[0] + r)
    ax3.set_ylim(c[1] - r, c[1] + r)
    ax3.set_zlim(c[2] - r, c[2] + r)
    ax3.set_box_aspect((1, 1, 1))
    ax3.view_init(elev=22, azim=-55)
    ax3.set_xlabel("x [m]", fontsize=8)
    ax3.set_ylabel("y [m]", fontsize=8)
    ax3.set_zlabel("z [m]", fontsize=8)
    ax3.tick_params(labelsize=6)
    ax3.set_title("perspective", fontsize=9)

    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=AXIS_COLORS[0], lw=2, label="x = y × z"),
        Line2D([], [], color=AXIS_COLORS[1], lw=2, label="y: closing direction"),
        Line2D([], [], color=AXIS_COLORS[2], lw=2, label="z: approach direction"),
        Line2D([], [], marker="*", ls="", ms=10, color="k",
               label=f"TCP = centroid of S: ({tcp[0] * 1e3:.1f}, {tcp[1] * 1e3:.1f}, {tcp[2] * 1e3:.1f}) mm"),
        Line2D([], [], marker="o", ls="", ms=7, markerfacecolor="none", color="k",
               label=f"pre-grasp: (0, 0, {-d * 1e3:.0f}) mm"),
        Line2D([], [], marker="o", ls="", ms=4, color="0.65", label="G (full surface)"),
        Line2D([], [], marker="o", ls="", ms=4, color="#f4a582", label="S (inner surface)"),
    ]  # fmt: skip
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, -0.01))
    joints = ", ".join(f"{k}={v:.3g}" for k, v in p.joints.items())
    fig.suptitle(
        f"gripper {gripper.name!r}, preshape {p.name!r} — grasp frame: origin at the flange, +z approach, +y closing\n{joints}",
        fontsize=10,
    )
    fig.subplots_adjust(bottom=0.09, hspace=0.28)
    return save(fig, path)


def _shaded(ax, mesh, color=(0.35, 0.55, 0.85)) -> None:
    """A triangle mesh on a 3-D axis with Lambert shading from a fixed light (no GL)."""
    import trimesh
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    # matplotlib sorts whole polygons by depth: long thin triangles (a box's faces) sort wrongly,
    # so big faces are split into pieces no longer than a twentieth of the object first
    span = float(np.ptp(np.asarray(mesh.vertices), axis=0).max())
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=span / 20, max_iter=6)
    tri = np.asarray(v)[np.asarray(f)]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    light = np.array([-0.4, -0.6, 0.7])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(n @ light, 0.0, 1.0)  # (F,)
    rgb = np.clip(np.asarray(color)[None] * shade[:, None] + 0.1, 0.0, 1.0)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=rgb, edgecolors="none", linewidths=0))


def draw_contact_sheet(rows: list[tuple[str, list[tuple[str, object]]]], path: str | Path, ruler: float = 0.05) -> Path:
    """A grid of shaded meshes: one row per category ``(title, [(label, mesh), ...])``.

    The panels of a row share one scale (the row's largest object fills its panel), and each
    carries a ``ruler`` (m) bar, so sizes compare within a category and across the sheet.
    """
    plt = pyplot()
    cols = max(len(items) for _, items in rows)
    fig = plt.figure(figsize=(2.3 * cols, 2.2 * len(rows)))
    for r, (title, items) in enumerate(rows):
        span = max(float(np.ptp(np.asarray(m.vertices), axis=0).max()) for _, m in items)
        for c, (label, mesh) in enumerate(items):
            ax = fig.add_subplot(len(rows), cols, r * cols + c + 1, projection="3d")
            v = np.asarray(mesh.vertices)
            mid = 0.5 * (v.min(0) + v.max(0))
            _shaded(ax, mesh)
            h = 0.5 * span
            ax.set_xlim(mid[0] - h, mid[0] + h)
            ax.set_ylim(mid[1] - h, mid[1] + h)
            ax.set_zlim(0.0, 2 * h)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=28, azim=-60)
            x0, y0 = mid[0] - h, mid[1] - h
            ax.plot([x0, x0 + ruler], [y0, y0], [0, 0], c="k", lw=2)
            ax.set_axis_off()
            ax.set_title(label, fontsize=7, pad=0)
            if c == 0:
                ax.text2D(-0.08, 0.5, title, transform=ax.transAxes, fontsize=9, rotation=90, va="center", ha="center")
    fig.suptitle(f"household objects (one scale per row; the black bar is {ruler * 100:.0f} cm)", fontsize=11)
    fig.subplots_adjust(wspace=0.0, hspace=0.12, left=0.03, right=0.99, top=0.96, bottom=0.01)
    return save(fig, path, dpi=80, tight_box=False)


# ---------------------------------------------------------------------------------------------
# run reports: an evaluation's success per object, a comparison's figures (thesis Figures 5.5, 5.6, 5.9)


def plot_object_success(summary: dict[str, Any], path: str | Path) -> Path:
    """Bar chart of per-object success rates (sorted), as PNG."""
    plt = pyplot()
    items = sorted(summary["per_object"].items(), key=lambda kv: (-kv[1]["success_rate"], kv[0]))
    names = [k for k, _ in items]
    rates = [v["success_rate"] for _, v in items]
    width = min(40.0, max(6.0, 0.18 * len(names) + 2))
    fig, ax = plt.subplots(figsize=(width, 4.0))
    ax.bar(range(len(names)), rates, color="tab:blue")
    ax.axhline(summary["success_rate"], color="tab:red", lw=1, ls="--", label=f"overall {summary['success_rate']:.2f}")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels([n.replace("random_urdfs/", "r") for n in names], rotation=90, fontsize=7)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("success rate")
    m = summary.get("meta", {})
    ax.set_title(f"top-1 success per object: {m.get('method', '')} / {m.get('gripper', '')} / {m.get('view', '')}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return save(fig, path, tight_box=False)


_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def plot_success(c: dict[str, Any], path: str | Path, reference: bool = False) -> Path:
    """Figure 5.9: top-1 success per method; error bars span the worst to the best object."""
    plt = pyplot()
    ms = c["methods"]
    rates = [c["results"][m]["success_rate"] for m in ms]
    lo = [c["results"][m]["per_object"]["min"] for m in ms]
    hi = [c["results"][m]["per_object"]["max"] for m in ms]
    names = list(ms)
    colours = [_COLOURS[i % len(_COLOURS)] for i in range(len(ms))]
    if reference:
        from shapegrasp.reports.comparison import THESIS_SUCCESS

        for k, v in THESIS_SUCCESS.items():
            names.append(f"thesis:\n{k}")
            rates.append(v)
            lo.append(None)
            hi.append(None)
            colours.append("0.75")
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(names) + 1.5), 4.0))
    ax.bar(x, rates, color=colours, edgecolor="k", linewidth=0.5)
    for i, (r, a, b) in enumerate(zip(rates, lo, hi)):
        if a is not None and b is not None:
            ax.errorbar(i, r, yerr=[[max(0.0, r - a)], [max(0.0, b - r)]], color="k", capsize=4, lw=1)
        ax.text(i, 0.02, f"{r * 100:.1f}%", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x)
    ax.set_xticklabels(names, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("top-1 success rate")
    st = c["settings"]
    ax.set_title(f"success over {st['n_objects']} objects ({st['gripper']}, {st['view']} views); bars: worst-best object", fontsize=9)
    fig.tight_layout()
    return save(fig, path, tight_box=False)


def _density(rates: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Gaussian KDE (Scott's bandwidth); a fixed 0.05 bandwidth where it is degenerate."""
    from scipy.stats import gaussian_kde

    if len(rates) >= 2 and np.ptp(rates) > 1e-12:
        try:
            return gaussian_kde(rates)(grid)
        except (np.linalg.LinAlgError, ValueError):
            pass
    # one group, or every group at the same rate (e.g. all 0 or all 1): a singular covariance
    bw = 0.05
    z = (grid[:, None] - rates[None, :]) / bw
    return np.exp(-0.5 * z**2).mean(axis=1) / (bw * math.sqrt(2 * math.pi))


def plot_kde(c: dict[str, Any], path: str | Path) -> Path:
    """Figure 5.5: kernel density of the per-group success rates of each method."""
    plt = pyplot()
    grid = np.linspace(-0.15, 1.15, 261)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for i, m in enumerate(c["methods"]):
        rates = np.array(list(c["results"][m]["group_success"].values()), dtype=np.float64)
        if len(rates) == 0:
            continue
        ax.plot(
            grid,
            _density(rates, grid),
            color=_COLOURS[i % len(_COLOURS)],
            lw=1.5,
            label=f"{m} (mean {rates.mean():.2f}, {len(rates)} groups)",
        )
    for v in (0.0, 1.0):
        ax.axvline(v, color="0.8", lw=0.8, zorder=0)
    ax.set_xlim(grid[0], grid[-1])
    ax.set_ylim(bottom=0)
    ax.set_xlabel("success rate per group (object × yaw × elevation)")
    ax.set_ylabel("density")
    ax.set_title("KDE of per-group success rates", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path, tight_box=False)


def plot_diversity(c: dict[str, Any], path: str | Path) -> Path:
    """Figure 5.6: per group, translation (x, up to the 98th percentile) vs rotation diversity."""
    plt = pyplot()
    ms = c["methods"]
    cols = min(3, max(1, len(ms)))
    rows = math.ceil(len(ms) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False, sharex=True, sharey=True)
    all_t = [v["attempted"][0] for m in ms for v in c["results"][m]["diversity"]["groups"].values() if v.get("attempted")]
    xmax = float(np.percentile(all_t, 98)) * 100 * 1.05 if all_t else 1.0
    for i, m in enumerate(ms):
        ax = axes[i // cols][i % cols]
        groups = c["results"][m]["diversity"]["groups"].values()
        for which, colour in (("attempted", "tab:blue"), ("successful", "tab:red")):
            pts = np.array([v[which][:2] for v in groups if v.get(which)], dtype=np.float64).reshape(-1, 2)
            ax.scatter(pts[:, 0] * 100, pts[:, 1], s=10, alpha=0.6, color=colour, label=f"{which} ({len(pts)})")
        ax.set_title(m, fontsize=9)
        ax.set_xlim(0, max(xmax, 1e-3))
        ax.legend(fontsize=7, loc="upper right")
        if i % cols == 0:
            ax.set_ylabel("rotation diversity")
        if i + cols >= len(ms):  # no panel below this one
            ax.tick_params(labelbottom=True)
            ax.set_xlabel("translation diversity (cm)")
    for j in range(len(ms), rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].set_ylim(bottom=0)
    fig.suptitle(
        f"grasp diversity per group (ℓ = {c['diversity_definition']['length_m'] * 100:g} cm; x up to the 98th percentile)", fontsize=10
    )
    fig.tight_layout()
    return save(fig, path, tight_box=False)


def plot_timing(c: dict[str, Any], path: str | Path) -> Path:
    """Planning time per method: a box plot per trial (log scale when the spread exceeds 20×) and
    the mean time per planner stage, stacked (Table 5.2's breakdown)."""
    plt = pyplot()
    ms = c["methods"]
    data = [c["results"][m]["plan_times_s"] or [float("nan")] for m in ms]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(max(8.0, 2.0 * len(ms) + 3.0), 3.8))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(ms) + 1))
    ax.set_xticklabels(ms, fontsize=8)
    flat = np.array([v for d in data for v in d if math.isfinite(v) and v > 0])
    if len(flat) and flat.max() / flat.min() > 20:
        ax.set_yscale("log")
    ax.set_ylabel("planning time (s)")
    ax.set_title(f"planning time per trial (device {c['settings']['device']})", fontsize=10)
    stages = sorted({k for m in ms for k in c["results"][m]["planning_stages_mean_s"] if k != "total"})
    bottom = np.zeros(len(ms))
    for j, st in enumerate(stages):
        v = np.array([c["results"][m]["planning_stages_mean_s"].get(st, 0.0) for m in ms])
        bx.bar(range(len(ms)), v, bottom=bottom, color=f"C{j % 10}", label=st)
        bottom += v
    bx.set_xticks(range(len(ms)))
    bx.set_xticklabels(ms, fontsize=8)
    bx.set_ylabel("mean time (s)")
    bx.set_title("mean time per planner stage", fontsize=10)
    if stages:
        bx.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path, tight_box=False)


# ---------------------------------------------------------------------------------------------
# the energy model, the demo


def draw_energy_map(inp, grid: dict, path: str | Path, title: str = "") -> Path:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    ext = [grid["x"][0], grid["x"][-1], grid["y"][0], grid["y"][-1]]
    im = ax.imshow(grid["energy"], origin="lower", extent=ext, cmap="coolwarm", aspect="equal")
    blocked = np.ma.masked_where(grid["free"], np.ones_like(grid["energy"]))
    ax.contourf(grid["x"], grid["y"], blocked, levels=[0.5, 1.5], colors="none", hatches=["////"])
    R = np.asarray(inp.object_points)
    ax.scatter(R[:, 0], R[:, 1], s=2, c="k", alpha=0.5, label="object points (top view)")
    ax.scatter([inp.com[0]], [inp.com[1]], marker="+", s=120, c="k", label="CoM estimate")
    fig.colorbar(im, ax=ax, label="energy (low = favourable)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        title or "energy of top-down grasps",
        fontsize=10,
    )
    ax.text(
        0.01, 0.01,
        f"TCP at z = {grid['height']:.3f} m, yaw {grid['yaw_deg']:.0f} deg, preshape {grid['preshape']}; hatched: in collision",
        transform=ax.transAxes, fontsize=7, va="bottom",
    )  # fmt: skip
    ax.legend(loc="upper right", fontsize=7)
    return save(fig, path)


def plot_training(history: list[dict], path: Path) -> Path:
    """The training curve: contrastive loss and energy gap per epoch, train and validation."""
    plt = pyplot()

    ep = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    a.plot(ep, [h["val_loss"] for h in history], "s-", label="validation")
    a.axhline(np.log(2), color="0.6", ls="--", lw=0.8, label="chance (log 2)")
    a.set_xlabel("epoch")
    a.set_ylabel("softplus(E+ - E-)")
    a.legend()
    a.set_title("contrastive loss")
    b.plot(ep, [h["train_gap"] for h in history], "o-", label="train")
    b.plot(ep, [h["val_gap"] for h in history], "s-", label="validation")
    b.axhline(0, color="0.6", ls="--", lw=0.8)
    b.set_xlabel("epoch")
    b.set_ylabel("mean E- - E+")
    b.legend()
    b.set_title("energy gap (higher is better)")
    for ax in (a, b):
        ax.grid(True, lw=0.3)
    return save(fig, path)


def draw_outcomes(trials: list[dict], path: Path) -> Path:
    """The demo's executed grasps: which phases each passed."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 3.2))
    phases = ["lifted", "held", "survived_shake"]
    for i, t in enumerate(trials):
        for j, k in enumerate(phases):
            ax.scatter(j, i, s=300, marker="s", c="tab:green" if t[k] else "tab:red")
        ax.text(len(phases) - 0.4, i, t["failure"] or "success", va="center", fontsize=8)
    ax.set_xticks(range(len(phases)), ["lifted 20 cm", "held 5 s", "survived shake"])
    ax.set_yticks(range(len(trials)), [f"#{t['rank']} {t['preshape']}" for t in trials])
    ax.set_xlim(-0.5, len(phases) + 1.5)
    ax.invert_yaxis()
    ax.set_title("executed grasps, best ranked first (green: passed)", fontsize=10)
    return save(fig, path)
