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

On a cluttered table (a scene with neighbours) the view is cropped to the whole clutter area
(:attr:`Scene.layout`, plus every object still on the table) instead of the target's footprint, the
camera looks at the area's centre, and every point carries an instance label: the index of the
object it lies on, -1 for the table (``DepthView.instance``; ``labels`` stays 1 object, 0 table).

Sensor models (``CameraConfig.sensor``):

* ``simple`` — depth noise σ(z) = a + b·z² along the ray, independent random pixel dropout, and
  dropout that grows at grazing incidence (no return when the surface is seen edge-on). The model
  of the first harness: the same random draws, so views (and results) made with it are reproduced
  bit for bit;
* ``realistic`` (default) — ``simple`` plus what structured-light and time-of-flight sensors do at
  depth discontinuities: a pixel whose depth differs from a 4-neighbour's by more than
  ``edge_threshold`` is an edge pixel; a share ``edge_dropout`` of them returns nothing and a share
  ``flying_pixels`` returns a depth interpolated between its own surface and the neighbour's
  (uniform in between: the "flying pixels" of mixed returns), then the depth noise. Pixels next to
  a pixel without return (beyond ``max_depth``) only drop out. Flying pixels keep the label and
  instance of the surface their own ray hit;
* ``ideal`` — exact depths, no dropout (as ``noise=False``).

Everything is vectorised over the (H, W) image and drawn from the one seeded generator:
``realistic`` draws what ``simple`` draws, in the same order, and then its edge draws.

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

__all__ = ["CameraConfig", "DepthView", "SENSORS", "camera_pose", "render_depth", "full_cloud", "depth_edges"]

SENSORS = ("realistic", "simple", "ideal")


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
    sensor: str = "realistic"  # realistic | simple | ideal (see the module docstring)
    edge_threshold: float = 0.02  # m, depth jump to a 4-neighbour that makes an edge pixel (realistic)
    edge_dropout: float = 0.25  # share of edge pixels without return (realistic)
    flying_pixels: float = 0.25  # share of edge pixels with a depth between the two surfaces (realistic)

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise ConfigError(f"CameraConfig.sensor must be one of {', '.join(SENSORS)}, got {self.sensor!r}")
        if self.edge_threshold <= 0:
            raise ConfigError(f"CameraConfig.edge_threshold must be positive, got {self.edge_threshold}")
        if self.edge_dropout < 0 or self.flying_pixels < 0 or self.edge_dropout + self.flying_pixels > 1.0:
            raise ConfigError("CameraConfig: edge_dropout, flying_pixels >= 0 with edge_dropout + flying_pixels <= 1 are required")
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
    labels: np.ndarray  # (N,) int8: 1 object (any object of the scene), 0 table
    camera_position: np.ndarray  # (3,) viewpoint in the harness frame
    T_world_cam: np.ndarray  # (7,) camera pose (OpenCV axes: x right, y down, z forward)
    depth: np.ndarray  # (H, W) float32 depth z in m, NaN where no return
    intrinsics: dict[str, float]
    info: dict = field(default_factory=dict)
    instance: np.ndarray | None = None  # (N,) int16: object index of the point's surface, -1 table
    flying: np.ndarray | None = None  # (N,) bool: a flying pixel (realistic sensor)
    pixel: np.ndarray | None = None  # (N,) int32: flat pixel index (row * width + column) of each point

    @property
    def object_points(self) -> np.ndarray:
        return self.points[self.labels == 1]

    def points_of(self, k: int) -> np.ndarray:
        """The points on object ``k`` (scene order; 0 = the first object)."""
        if self.instance is None:
            return self.points[self.labels == 1] if k == 0 else self.points[:0]
        return self.points[self.instance == k]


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


def depth_edges(depth: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth discontinuities of an (H, W) depth image (NaN: no return).

    Returns ``(jump_edge, miss_edge, other)``: pixels with a return whose depth differs from a
    4-neighbour's by more than ``threshold``; pixels with a return next to one without; and, per
    pixel, the depth of the 4-neighbour with the largest jump (NaN where there is none)."""
    H, W = depth.shape
    P = np.pad(depth.astype(np.float64), 1, constant_values=np.nan)
    nb = np.stack([P[:-2, 1:-1], P[2:, 1:-1], P[1:-1, :-2], P[1:-1, 2:]])  # (4, H, W): up, down, left, right
    have = np.isfinite(depth)
    jump = np.abs(nb - depth[None])
    jump_f = np.where(np.isfinite(jump), jump, -1.0)
    k = np.argmax(jump_f, axis=0)
    best = np.take_along_axis(jump_f, k[None], axis=0)[0]
    other = np.take_along_axis(nb, k[None], axis=0)[0]
    jump_edge = have & (best > threshold)
    # a neighbour without return inside the image (the image border is not an edge)
    inner = np.isnan(nb)
    inner[0, 0, :] = inner[1, -1, :] = inner[2, :, 0] = inner[3, :, -1] = False
    miss_edge = have & inner.any(axis=0) & ~jump_edge
    return jump_edge, miss_edge, np.where(jump_edge, other, np.nan)


def render_depth(
    scene: Scene,
    config: CameraConfig | None = None,
    seed: int | np.random.Generator | None = 0,
    target: np.ndarray | None = None,
    noise: bool = True,
) -> DepthView:
    """Ray-cast a depth view of the scene's current state.

    Args:
        scene: the scene (call :meth:`Scene.reset` or :meth:`Scene.settle_clutter` first; the hand
            should be parked).
        config: camera and sensor settings.
        seed: seed or generator of the noise (a fixed seed gives an identical view).
        target: look-at point (None: centre of the object's world bounding box; on a cluttered
            table the centre of the clutter area, half as high as the tallest object).
        noise: apply the sensor model (False: ``ideal``, exact depths, no dropout).
    """
    cfg = config or CameraConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    m, d = scene.model, scene.data
    sensor = cfg.sensor if noise else "ideal"
    if scene.n_objects == 1:
        verts = scene.object_vertices_world()
        lo, hi = verts.min(0), verts.max(0)
        look = (lo + hi) / 2.0 if target is None else np.asarray(target, dtype=np.float64)
    else:
        lo, hi, look = _clutter_box(scene)
        look = look if target is None else np.asarray(target, dtype=np.float64)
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
    instance = np.full(n, -1, dtype=np.int16)
    instance[valid] = scene.geom_object[geomid[valid]]
    is_obj = instance >= 0
    is_table = valid & (geomid == scene.table_geom)
    valid &= is_obj | is_table
    flying = np.zeros(n, dtype=bool)
    n_edge = 0
    if sensor != "ideal":
        if sensor == "realistic":
            img = np.where(valid, z, np.nan).reshape(cfg.height, cfg.width)
            jump_edge, miss_edge, other = (a.reshape(-1) for a in depth_edges(img, cfg.edge_threshold))
            n_edge = int((jump_edge | miss_edge).sum())
        unit = rays_w / np.linalg.norm(rays_w, axis=1, keepdims=True)
        cos_inc = np.abs(np.einsum("ij,ij->i", unit, normal))
        inc = np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))
        p_graze = np.clip((inc - cfg.grazing_start) / max(cfg.grazing_end - cfg.grazing_start, 1e-6), 0.0, 1.0)
        drop = rng.random(n) < np.maximum(cfg.dropout, p_graze)
        gauss = rng.standard_normal(n)
        if sensor == "realistic":
            u_edge, t_fly = rng.random(n), rng.random(n)
            drop |= (jump_edge | miss_edge) & (u_edge < cfg.edge_dropout)
            flying = jump_edge & (u_edge >= cfg.edge_dropout) & (u_edge < cfg.edge_dropout + cfg.flying_pixels)
            z = np.where(flying, z + t_fly * (np.nan_to_num(other) - z), z)
        sigma = cfg.noise_a + cfg.noise_b * z * z
        z = z + gauss * sigma
        valid &= ~drop
    pts = T[:3] + rays_w * z[:, None]  # (P, 3)
    # Keep what is near the object(s): the footprint plus a margin, up to a little above the top.
    box_lo = np.array([lo[0] - cfg.crop_margin, lo[1] - cfg.crop_margin, -0.02])
    box_hi = np.array([hi[0] + cfg.crop_margin, hi[1] + cfg.crop_margin, hi[2] + cfg.crop_height])
    inside = np.all((pts >= box_lo) & (pts <= box_hi), axis=1)
    keep = valid & inside
    depth = np.where(valid, z, np.nan).astype(np.float32).reshape(cfg.height, cfg.width)
    info = {"rays": n, "object_points": int((keep & is_obj).sum()), "table_points": int((keep & is_table).sum())}
    if sensor == "realistic":
        info.update(edge_pixels=n_edge, flying_points=int((keep & flying).sum()))
    info["sensor"] = sensor
    return DepthView(
        points=pts[keep],
        labels=is_obj[keep].astype(np.int8),
        camera_position=T[:3].copy(),
        T_world_cam=T,
        depth=depth,
        intrinsics=cfg.intrinsics(),
        info=info,
        instance=instance[keep],
        flying=flying[keep],
        pixel=np.nonzero(keep)[0].astype(np.int32),
    )


def _clutter_box(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crop box corners (lo, hi: x, y of the clutter area joined with every object still on the
    table; z up to the tallest one's top) and the default look-at point (area centre, half that high)."""
    on = [k for k in range(scene.n_objects) if scene.on_table(k)]
    verts = np.concatenate([scene.object_vertices_world(k) for k in on]) if on else np.zeros((0, 3))
    lay = scene.layout
    if lay is not None:
        c, half = np.array(lay.centre), np.array(lay.area) / 2.0
        lo_xy, hi_xy = c - half, c + half
    elif len(verts):
        lo_xy, hi_xy = verts[:, :2].min(0), verts[:, :2].max(0)
    else:
        lo_xy, hi_xy = np.zeros(2), np.zeros(2)
    top = 0.0
    if len(verts):
        lo_xy, hi_xy = np.minimum(lo_xy, verts[:, :2].min(0)), np.maximum(hi_xy, verts[:, :2].max(0))
        top = float(max(verts[:, 2].max(), 0.0))
    centre = (lo_xy + hi_xy) / 2.0 if lay is None else np.array(lay.centre)
    return np.array([*lo_xy, 0.0]), np.array([*hi_xy, top]), np.array([centre[0], centre[1], 0.5 * top])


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
