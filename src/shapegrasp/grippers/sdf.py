"""Signed distance fields of the hand (thesis §2.2.7, eq. 2.6: negative inside, positive outside).

Each collision part is convex (MuJoCo collides meshes as their convex hulls, primitives are convex),
so a part's exact SDF is cheap to state: inside, it is the largest signed distance to the hull's
face planes; outside, it is the distance to the closest point on the faces that the point can see.
Each distinct part shape gets one grid in its own frame; a preshape's field is the minimum over
its parts, read by transforming the query points into each part's frame.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from shapegrasp.geometry.grid import GridSpec, trilinear

__all__ = ["convex_sdf", "PartSDF", "part_sdf_grid", "compose_preshape_sdf", "hull_planes", "segment_hits_hull"]


def hull_planes(hull: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(F, 3)`` and offsets ``(F,)`` with ``n·x <= d`` inside."""
    n = np.asarray(hull.face_normals, dtype=np.float64)
    d = np.einsum("fi,fi->f", n, hull.triangles[:, 0, :])
    return n, d


DENSE_FACES = 48  # hulls with at most this many faces: convex_sdf measures every point against every face at once
SDF_BLOCK = 0.01  # m, side of the cubes of points that convex_sdf treats together for larger hulls


def convex_sdf(hull: trimesh.Trimesh, points: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """Exact signed distance from ``points (N, 3)`` to a convex mesh, negative inside.

    Inside, the distance is the largest signed distance to the face planes; outside, it is the
    distance to the closest face that has the point in front of its plane. Small problems test
    every face; hulls of more than :data:`DENSE_FACES` faces go cube by cube and test only the
    faces that can matter there (:func:`_convex_sdf_blocked`), with the same result to rounding
    (bit-identical on the built-in hands' parts) in a fraction of the time.
    """
    n, d = hull_planes(hull)
    tris = np.asarray(hull.triangles, dtype=np.float64)  # (F, 3, 3)
    if len(n) > DENSE_FACES:
        return _convex_sdf_blocked(hull, points, n, d, tris)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        plane = p @ n.T - d  # (n, F) signed distance to each face plane
        best = plane.max(axis=1)
        res = best.copy()
        outside = np.nonzero(best > 0)[0]
        if len(outside):
            # The closest point of a convex body lies on a face whose plane has the point in front.
            pi, fi = np.nonzero(plane[outside] > 0)
            cp = trimesh.triangles.closest_point(tris[fi], p[outside][pi])
            dist = np.linalg.norm(cp - p[outside][pi], axis=1)
            dmin = np.full(len(outside), np.inf)
            np.minimum.at(dmin, pi, dist)
            res[outside] = dmin
        out[s : s + chunk] = res
    return out


def _edge_planes(tris: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane outward unit normals ``(F, 3, 3)`` of each triangle's edges and their offsets ``(F, 3)``:
    ``p · m - o`` is the signed distance from ``p``'s projection on the face plane to the edge's
    line, positive on the side away from the triangle."""
    a = tris
    b = np.roll(tris, -1, axis=1)  # edges (v0 v1), (v1 v2), (v2 v0)
    opposite = np.roll(tris, -2, axis=1)
    m = np.cross(b - a, normals[:, None, :])
    m /= np.maximum(np.linalg.norm(m, axis=2, keepdims=True), 1e-18)
    m *= np.where(np.einsum("fei,fei->fe", m, opposite - a) > 0, -1.0, 1.0)[:, :, None]  # away from the third vertex
    return m, np.einsum("fei,fei->fe", m, a)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points ``p (N, 3)`` to the segments ``a -> b`` (row by row)."""
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1)


def _convex_sdf_blocked(hull: trimesh.Trimesh, points: np.ndarray, n: np.ndarray, d: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """:func:`convex_sdf` cube by cube (side :data:`SDF_BLOCK`), testing only the faces that can matter.

    In a cube with centre ``c`` and half-extent ``h`` a face plane reads within ``|n|·h`` of its
    value at ``c``, so only planes whose upper bound reaches the largest lower bound can be the
    largest anywhere in it. Outside, a distance already reached (the nearest hull vertex, the face
    of the largest plane distance) bounds the answer; a face can only be closer if its plane
    distance, its bounding sphere and, per point, its plane distance combined with the in-plane
    distance to its edge lines come within that bound, and the point is not beyond one of its acute
    corners (there the nearest vertex is at least as close).
    """
    from scipy.spatial import cKDTree

    centres = tris.mean(axis=1)  # (F, 3)
    radius = np.linalg.norm(tris - centres[:, None, :], axis=2).max(axis=1)  # bounding-sphere radius of each face
    em, eo = _edge_planes(tris, n)
    # acute[f, j]: the angle at vertex j of face f is at most 90 degrees
    acute = np.einsum("fji,fji->fj", np.roll(tris, -1, axis=1) - tris, np.roll(tris, 1, axis=1) - tris) >= 0
    absn = np.abs(n)
    F = len(n)
    rows = np.concatenate([n, em[:, 0], em[:, 1], em[:, 2]])  # (4F, 3): face planes, then each edge's in-plane normal
    offs = np.concatenate([d, eo[:, 0], eo[:, 1], eo[:, 2]])
    vtree = cKDTree(np.asarray(hull.vertices, dtype=np.float64))
    vertex_faces = np.asarray(hull.vertex_faces)  # faces through each vertex, -1 padded
    cell = np.floor((points - points.min(axis=0)) / SDF_BLOCK).astype(np.int64)
    key = (cell[:, 0] * (cell[:, 1].max() + 1) + cell[:, 1]) * (cell[:, 2].max() + 1) + cell[:, 2]
    order = np.argsort(key, kind="stable")
    starts = np.nonzero(np.diff(key[order], prepend=-1))[0]
    out = np.empty(len(points))
    for a, b in zip(starts, [*starts[1:], len(order)]):
        idx = order[a:b]
        P = points[idx]
        lo, hi = P.min(axis=0), P.max(axis=0)
        c, h = (lo + hi) / 2, (hi - lo) / 2
        pc = n @ c - d  # (F,) plane distances of the centre
        spread = absn @ h  # (F,) how far each plane distance can move within the cube
        top_planes = np.nonzero(pc + spread >= (pc - spread).max() - 1e-9)[0]
        plane = P @ n[top_planes].T - d[top_planes]
        res = plane.max(axis=1)
        outside = np.nonzero(res > 0)[0]
        if len(outside):
            po = P[outside]
            top = top_planes[plane[outside].argmax(axis=1)]
            reach = np.linalg.norm(trimesh.triangles.closest_point(tris[top], po) - po, axis=1)
            vdist, vidx = vtree.query(po)  # the nearest hull vertex
            bound = np.minimum(vdist, reach) + 1e-9  # the distance is at most this
            B = bound.max()
            near = np.nonzero(
                (pc + spread > 0) & (pc - spread <= B) & (np.linalg.norm(centres - c, axis=1) - radius - np.linalg.norm(h) <= B)
            )[0]
            k4 = np.concatenate([near, near + F, near + 2 * F, near + 3 * F])
            R = rows[k4]
            # (m, 4k): plane distances, then in-plane distances to each edge line (element-wise: no
            # BLAS threads for these small products)
            both = po[:, 0:1] * R[:, 0] + po[:, 1:2] * R[:, 1] + po[:, 2:3] * R[:, 2] - offs[k4]
            plo, e = both[:, : len(near)], np.split(both[:, len(near) :], 3, axis=1)
            inplane = np.maximum(np.maximum(e[0], e[1]), np.maximum(e[2], 0.0))
            # The closest point of a convex body lies on a face whose plane has the point in front.
            # Beyond two edge lines that meet at an acute corner, the closest point of the face is
            # that corner, no nearer than the nearest vertex (counted below): such pairs are skipped.
            out0, out1, out2 = e[0] > 0, e[1] > 0, e[2] > 0
            ac = acute[near]
            corner = (out0 & out1 & ac[:, 1]) | (out1 & out2 & ac[:, 2]) | (out2 & out0 & ac[:, 0])
            lower2 = np.where((plo > 0) & ~corner, plo**2 + inplane**2, np.inf)  # squared lower bound of each face's distance
            pi, fi = np.nonzero(lower2 <= bound[:, None] ** 2)
            # Exact distances of these pairs: the plane distance where the point projects into the
            # face, else the distance to the nearest of its edges.
            # (only the edges whose line the point is beyond can hold the closest point)
            dist = plo[pi, fi].copy()
            beyond = inplane[pi, fi] > 0
            dist[beyond] = np.inf
            for k in range(3):
                j = np.nonzero(e[k][pi, fi] > 0)[0]
                T = tris[near[fi[j]]]
                dist[j] = np.minimum(dist[j], _segment_distance(po[pi[j]], T[:, k], T[:, (k + 1) % 3]))
            dmin = vdist.copy()
            np.minimum.at(dmin, pi, dist)
            # The reported value is the one of the closest face(s), measured as every face in front
            # would be measured; faces through the nearest vertex when that vertex is the closest.
            keep = dist <= dmin[pi] + 1e-12
            ci, cf = pi[keep], near[fi[keep]]
            at_vertex = np.nonzero(vdist <= dmin + 1e-12)[0]
            if len(at_vertex):
                vf = vertex_faces[vidx[at_vertex]]  # (v, valence) face ids, -1 padded
                vi, vj = np.nonzero(vf >= 0)
                faces = vf[vi, vj]
                front = np.einsum("ij,ij->i", po[at_vertex[vi]], n[faces]) - d[faces] > 0
                ci, cf = np.concatenate([ci, at_vertex[vi][front]]), np.concatenate([cf, faces[front]])
            cp = trimesh.triangles.closest_point(tris[cf], po[ci])
            dmin = np.full(len(outside), np.inf)
            np.minimum.at(dmin, ci, np.linalg.norm(cp - po[ci], axis=1))
            res[outside] = dmin
        out[idx] = res
    return out


class PartSDF:
    """An SDF grid of one convex part in its own frame."""

    def __init__(self, spec: GridSpec, values: np.ndarray):
        self.spec = spec
        self.values = values.astype(np.float32)  # (nz, ny, nx)


def part_sdf_grid(hull: trimesh.Trimesh, voxel: float, margin: float) -> PartSDF:
    """Sample a part's exact SDF on a grid covering its hull plus ``margin``."""
    lo, hi = hull.bounds
    spec = GridSpec.around(lo, hi, voxel, margin)
    centers = spec.cell_centers().reshape(-1, 3).numpy()
    vals = convex_sdf(hull, centers).reshape(spec.shape[2], spec.shape[1], spec.shape[0])
    return PartSDF(spec, vals)


COMPOSE_NEAR = 0.015  # m: each part is read on the block of cells this close to its grid box first


def compose_preshape_sdf(parts: list[tuple[PartSDF, np.ndarray]], spec: GridSpec) -> np.ndarray:
    """Minimum over parts of each part's SDF, sampled on the preshape grid ``spec``.

    Each part is read on the block of cells near its grid box (the box's axis-aligned bounds in
    the gripper frame, grown by :data:`COMPOSE_NEAR`). Farther out a part's grid reads at least
    its smallest border value plus the distance to its box, so it is read there only at the cells
    where that bound is below the minimum found so far: the field is the one that reading every
    part at every cell gives, at a fraction of the cost.

    Args:
        parts: ``(part grid, T_grip_part pose (7,))`` for every part of the preshape.
        spec: the grid (in the gripper frame) to fill.

    Returns:
        ``(nz, ny, nx)`` float32 values.
    """
    from shapegrasp.geometry import quaternion as quat
    from shapegrasp.geometry.transforms import inverse_transform_points

    nx, ny, nz = spec.shape
    axes = [spec.origin[i] + spec.voxel * np.arange(n) for i, n in enumerate((nx, ny, nz))]  # cell centres along x, y, z
    centers = spec.cell_centers(dtype=torch.float64)  # (nz, ny, nx, 3)
    out = torch.full((nz, ny, nx), float("inf"), dtype=torch.float64)
    bounds = []
    for part, pose in parts:
        # axis-aligned bounds (gripper frame) of the part's grid box
        lo, hi = np.asarray(part.spec.origin), part.spec.upper
        corners = np.array([[(lo, hi)[(k >> i) & 1][i] for i in range(3)] for k in range(8)])
        corners = corners @ quat.to_rotmat(np.asarray(pose[3:], dtype=np.float64)).T + np.asarray(pose[:3], dtype=np.float64)
        glo, ghi = corners.min(0), corners.max(0)
        gap = [np.maximum(np.maximum(glo[i] - axes[i], axes[i] - ghi[i]), 0.0) for i in range(3)]  # per-axis distance to the bounds
        near = [np.nonzero(g <= COMPOSE_NEAR)[0] for g in gap]
        block = tuple(slice(int(n[0]), int(n[-1]) + 1) if len(n) else slice(0, 0) for n in near[::-1])  # (z, y, x)
        v = part.values
        border = float(min(v[0].min(), v[-1].min(), v[:, 0].min(), v[:, -1].min(), v[:, :, 0].min(), v[:, :, -1].min()))
        bounds.append((block, gap, border))

    def read(part: PartSDF, pose: np.ndarray, pts: torch.Tensor) -> torch.Tensor:
        local = inverse_transform_points(torch.as_tensor(pose, dtype=torch.float64), pts)
        return trilinear(torch.as_tensor(part.values, dtype=torch.float64)[None], part.spec, local[None])[0]

    for (part, pose), (block, _, _) in zip(parts, bounds):
        pts = centers[block].reshape(-1, 3)
        if len(pts):
            out[block] = torch.minimum(out[block], read(part, pose, pts).reshape(out[block].shape))
    for (part, pose), (block, gap, border) in zip(parts, bounds):
        # the part reads at least border + distance to its box, which is at least the distance to its bounds
        dist = np.sqrt(gap[2][:, None, None] ** 2 + gap[1][None, :, None] ** 2 + gap[0][None, None, :] ** 2)
        maybe = torch.as_tensor(border + dist - 1e-9) < out
        maybe[block] = False  # read already
        idx = torch.nonzero(maybe.reshape(-1)).squeeze(1)
        if len(idx):
            flat = out.reshape(-1)
            flat[idx] = torch.minimum(flat[idx], read(part, pose, centers.reshape(-1, 3)[idx]))
    return out.numpy().astype(np.float32)


def segment_hits_hull(hull: trimesh.Trimesh, start: np.ndarray, ends: np.ndarray, stop_before: float = 1e-3) -> np.ndarray:
    """Whether the segments ``start -> ends[i]`` pass through a convex hull before their end.

    Cyrus–Beck clipping against the face planes, vectorised over segments. The last
    ``stop_before`` metres of each segment are ignored, so a segment ending on the hull's own
    surface does not count as hitting it.
    """
    n, d = hull_planes(hull)
    v = ends - start  # (N, 3)
    length = np.linalg.norm(v, axis=1)
    t_max = np.clip(1.0 - stop_before / np.maximum(length, 1e-12), 0.0, 1.0)
    num = d[None, :] - start @ n.T  # (1, F): start inside iff all > 0
    den = v @ n.T  # (N, F)
    t_enter = np.zeros(len(ends))
    t_exit = t_max.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den  # (N, F)
    entering = den < 0
    exiting = den > 0
    parallel_out = (den == 0) & (num < 0)
    t_enter = np.maximum(t_enter, np.where(entering, t, -np.inf).max(axis=1))
    t_exit = np.minimum(t_exit, np.where(exiting, t, np.inf).min(axis=1))
    return (t_enter < t_exit) & ~parallel_out.any(axis=1)
