"""Depth views of the grasp scene by ray casting (SPEC "Simulation harness"; thesis §5.3.1).

:func:`render_depth` casts one ray per pixel of a pinhole camera with :func:`mujoco.mj_multiRay`
(no OpenGL needed) into the scene, adds a depth-noise model and returns the partial cloud in the
harness frame (z up, table top at z = 0): the visible object surface plus the visible table points
near the object (cropped to a box around it), and the camera position (the viewpoint). The hand's
geoms are in group :data:`~shapegrasp.sim.scene.HAND_GROUP`, which the rays skip; the hand is also
parked out of view when the scene is reset.

Camera placement: spherical coordinates around the object's centre — ``elevation`` above the table
plane, ``azimuth`` about z measured from +x (180° puts the camera on the −x side, the robot side
the planners initialise on), and ``distance``. Pixel convention is OpenCV's (x right, y down,
z forward); a pixel's ray has unit z in the camera frame, so the ray distance MuJoCo returns is the
depth z directly.

Noise model (structured-light/stereo-like): depth noise σ(z) = a + b·z², independent random pixel
dropout, and dropout that grows at grazing incidence (no return when the surface is seen edge-on).

:func:`full_cloud` samples the object's whole surface instead (the "full" view mode).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np
import trimesh

from shapegrasp.data.objects import SimObject
from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.sim.scene import HAND_GROUP, Scene

__all__ = ["CameraConfig", "DepthView", "camera_pose", "render_depth", "full_cloud"]


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole depth camera, its placement and its noise model."""

    width: int = 320  # px
    height: int = 240  # px
    fx: float = 290.0  # px, focal length along x (≈ 58° horizontal field of view at 320 px)
    fy: float = 290.0  # px, focal length along y
    cx: float | None = None  # px, principal point x (None: image centre)
    cy: float | None = None  # px, principal point y (None: image centre)
    distance: float = 0.55  # m, camera to the object's centre
    elevation: float = 35.0  # deg above the table plane
    azimuth: float = 180.0  # deg about z from +x; 180 = camera on the -x (robot) side
    min_depth: float = 0.1  # m, nearer returns are dropped
    max_depth: float = 2.0  # m, farther returns are dropped
    noise_a: float = 0.0005  # m, constant part of the depth noise σ
    noise_b: float = 0.002  # 1/m, quadratic part of σ: σ(z) = a + b·z²
    dropout: float = 0.01  # probability that a pixel returns nothing
    grazing_start: float = 70.0  # deg of incidence where grazing dropout starts ...
    grazing_end: float = 88.0  # ... and where it reaches certainty
    crop_margin: float = 0.05  # m, table points kept this far around the object's footprint
    crop_height: float = 0.05  # m, points kept up to this far above the object's top

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2 or self.fx <= 0 or self.fy <= 0:
            raise ConfigError("CameraConfig: width, height >= 2 px and fx, fy > 0 are required")
        if not (-90.0 < self.elevation <= 90.0):
            raise ConfigError(f"CameraConfig.elevation must be in (-90, 90] deg, got {self.elevation}")
        if self.distance <= 0 or self.min_depth < 0 or self.max_depth <= self.min_depth:
            raise ConfigError("CameraConfig: distance > 0 and 0 <= min_depth < max_depth are required")
        if not (0.0 <= self.dropout < 1.0):
            raise ConfigError(f"CameraConfig.dropout must be in [0, 1), got {self.dropout}")

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = (self.width - 1) / 2.0 if self.cx is None else self.cx
        cy = (self.height - 1) / 2.0 if self.cy is None else self.cy
        return cx, cy

    def intrinsics(self) -> dict[str, float]:
        cx, cy = self.principal_point
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": cx, "cy": cy}

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class DepthView:
    """One rendered view."""

    points: np.ndarray  # (N, 3) harness frame: object and nearby table points
    labels: np.ndarray  # (N,) int8: 1 object, 0 table
    camera_position: np.ndarray  # (3,) viewpoint in the harness frame
    T_world_cam: np.ndarray  # (7,) camera pose (OpenCV axes: x right, y down, z forward)
    depth: np.ndarray  # (H, W) float32 depth z in m, NaN where no return
    intrinsics: dict[str, float]
    info: dict = field(default_factory=dict)

    @property
    def object_points(self) -> np.ndarray:
        return self.points[self.labels == 1]


def camera_pose(target: np.ndarray, distance: float, elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """``T_world_cam`` (7,) looking at ``target`` from spherical coordinates (OpenCV axes)."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    offset = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    pos = np.asarray(target, dtype=np.float64) + distance * offset
    fwd = -offset
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight down: pick +y as "up" in the image
        right = np.cross(fwd, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd], axis=1)
    return np.concatenate([pos, quat.from_rotmat(R)])


def render_depth(
    scene: Scene,
    config: CameraConfig | None = None,
    seed: int | np.random.Generator | None = 0,
    target: np.ndarray | None = None,
    noise: bool = True,
) -> DepthView:
    """Ray-cast a depth view of the scene's current state.

    Args:
        scene: the scene (call :meth:`Scene.reset` first; the hand should be parked).
        config: camera and noise settings.
        seed: seed or generator of the noise (a fixed seed gives an identical view).
        target: look-at point (None: centre of the object's world bounding box).
        noise: apply the noise model (False: exact depths, no dropout).
    """
    cfg = config or CameraConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    m, d = scene.model, scene.data
    verts = scene.object_vertices_world()
    lo, hi = verts.min(0), verts.max(0)
    look = (lo + hi) / 2.0 if target is None else np.asarray(target, dtype=np.float64)
    T = camera_pose(look, cfg.distance, cfg.elevation, cfg.azimuth)
    R = quat.to_rotmat(T[3:])
    cx, cy = cfg.principal_point
    u, v = np.meshgrid(np.arange(cfg.width, dtype=np.float64), np.arange(cfg.height, dtype=np.float64))
    rays_cam = np.stack([(u - cx) / cfg.fx, (v - cy) / cfg.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)  # (P, 3), z = 1
    rays_w = rays_cam @ R.T  # (P, 3)
    n = len(rays_w)
    geomid = np.full(n, -1, dtype=np.int32)
    dist = np.full(n, -1.0)
    normal = np.zeros((n, 3))
    groups = np.ones(6, dtype=np.uint8)
    groups[HAND_GROUP] = 0
    mujoco.mj_multiRay(
        m, d, T[:3].copy(), rays_w.reshape(-1).copy(), groups, 1, -1, geomid, dist, normal.reshape(-1), n, cfg.max_depth * 2.0
    )
    z = dist.copy()  # depth along the camera z axis (rays have unit z)
    valid = (geomid >= 0) & (z >= cfg.min_depth) & (z <= cfg.max_depth)
    is_obj = np.zeros(n, dtype=bool)
    is_obj[valid] = scene.is_object_geom[geomid[valid]]
    is_table = valid & (geomid == scene.table_geom)
    valid &= is_obj | is_table
    if noise:
        unit = rays_w / np.linalg.norm(rays_w, axis=1, keepdims=True)
        cos_inc = np.abs(np.einsum("ij,ij->i", unit, normal))
        inc = np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))
        p_graze = np.clip((inc - cfg.grazing_start) / max(cfg.grazing_end - cfg.grazing_start, 1e-6), 0.0, 1.0)
        drop = rng.random(n) < np.maximum(cfg.dropout, p_graze)
        sigma = cfg.noise_a + cfg.noise_b * z * z
        z = z + rng.standard_normal(n) * sigma
        valid &= ~drop
    pts = T[:3] + rays_w * z[:, None]  # (P, 3)
    # Keep what is near the object: its footprint plus a margin, up to a little above its top.
    box_lo = np.array([lo[0] - cfg.crop_margin, lo[1] - cfg.crop_margin, -0.02])
    box_hi = np.array([hi[0] + cfg.crop_margin, hi[1] + cfg.crop_margin, hi[2] + cfg.crop_height])
    inside = np.all((pts >= box_lo) & (pts <= box_hi), axis=1)
    keep = valid & inside
    depth = np.where(valid, z, np.nan).astype(np.float32).reshape(cfg.height, cfg.width)
    return DepthView(
        points=pts[keep],
        labels=is_obj[keep].astype(np.int8),
        camera_position=T[:3].copy(),
        T_world_cam=T,
        depth=depth,
        intrinsics=cfg.intrinsics(),
        info={"rays": n, "object_points": int((keep & is_obj).sum()), "table_points": int((keep & is_table).sum())},
    )


def full_cloud(obj: SimObject, n: int = 2048, pose: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """``n`` points sampled uniformly on the object's outer surface.

    The surface is the union of the convex pieces: points of one piece that lie inside another, or
    on its boundary (the faces two pieces of a decomposition share), are dropped before
    subsampling, so no internal faces appear.

    Args:
        obj: the object.
        n: number of points.
        pose: ``T_world_obj`` (7,) to express them in the harness frame (None: object frame).
        seed: sampling seed.
    """
    if n <= 0:
        raise ConfigError(f"full_cloud needs n > 0, got {n}")
    rng = np.random.default_rng(seed)
    areas = np.array([p.mesh.area for p in obj.parts])
    counts = np.maximum(8, np.ceil(4 * n * areas / areas.sum())).astype(int)
    pts = []
    for k, (part, c) in enumerate(zip(obj.parts, counts)):
        s, _ = trimesh.sample.sample_surface(part.mesh, int(c), seed=int(rng.integers(1 << 31)))
        s = np.asarray(s)
        outside = np.ones(len(s), dtype=bool)
        for j, other in enumerate(obj.parts):
            if j == k:
                continue
            nrm = np.asarray(other.mesh.face_normals)
            off = np.einsum("ij,ij->i", nrm, np.asarray(other.mesh.triangles_center))
            inside = (s @ nrm.T - off).max(axis=1) < 5e-4  # inside, or within 0.5 mm of its boundary
            outside &= ~inside
        pts.append(s[outside])
    P = np.concatenate(pts)
    if len(P) == 0:
        P = np.concatenate([np.asarray(p.mesh.vertices) for p in obj.parts])
    idx = rng.choice(len(P), size=n, replace=len(P) < n)
    P = P[idx]
    return tf.transform_points(pose, P) if pose is not None else P
