"""Depth images to point clouds with a pinhole camera (OpenCV convention).

The camera frame is OpenCV's: x right, y down, z forward (along the optical axis), origin at the
optical centre. Pixel ``(u, v)`` (column, row; integer coordinates at pixel centres) with depth ``z``
back-projects to ``((u - cx) z / fx, (v - cy) z / fy, z)``.

Depth comes from a 16-bit PNG (raw units times ``depth_scale`` metres, default 0.001: millimetres)
or a ``.npy`` array (default scale 1.0: metres). The intrinsics live in a JSON file (see
``docs/CLOUDS.md``); its optional ``T_world_camera`` pose ``[x, y, z, qw, qx, qy, qz]`` expresses the
cloud in a world frame instead of the camera frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from shapegrasp.errors import CloudError, InputFileError
from shapegrasp.geometry import quaternion as quat

__all__ = [
    "PinholeIntrinsics",
    "DEPTH_SUFFIXES",
    "depth_to_cloud",
    "cloud_from_depth",
    "read_depth",
    "read_depth_image",
    "write_depth",
    "valid_pixels",
    "read_label_image",
    "read_depth_labels",
]

DEPTH_SUFFIXES = (".png", ".npy")
_DEFAULT_SCALE = {".png": 0.001, ".npy": 1.0}  # metres per stored unit when the JSON gives none
_REQUIRED = ("fx", "fy", "cx", "cy", "width", "height")


@dataclass(frozen=True)
class PinholeIntrinsics:
    """A pinhole depth camera.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (column, row).
        width, height: image size in pixels.
        depth_scale: metres per stored depth unit; None means the file type's default
            (0.001 for PNG, 1.0 for ``.npy``).
        T_world_camera: optional pose ``(x, y, z, qw, qx, qy, qz)`` of the camera in a world frame.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float | None = None
    T_world_camera: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise InputFileError(f"intrinsics: fx and fy must be positive (got {self.fx}, {self.fy})")
        if not (self.width > 0 and self.height > 0):
            raise InputFileError(f"intrinsics: width and height must be positive (got {self.width}, {self.height})")
        if self.depth_scale is not None and not self.depth_scale > 0:
            raise InputFileError(f"intrinsics: depth_scale must be positive (got {self.depth_scale})")
        if self.T_world_camera is not None:
            T = tuple(float(v) for v in self.T_world_camera)
            qn = math.sqrt(sum(v * v for v in T[3:])) if len(T) == 7 else 0.0
            if len(T) != 7 or not all(math.isfinite(v) for v in T) or qn < 1e-9:
                raise InputFileError("intrinsics: T_world_camera must be [x, y, z, qw, qx, qy, qz] with a non-zero quaternion")
            object.__setattr__(self, "T_world_camera", T[:3] + tuple(v / qn for v in T[3:]))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def viewpoint(self) -> np.ndarray:
        """The camera's optical centre ``(3,)`` in the frame of the clouds :func:`read_depth` returns."""
        if self.T_world_camera is None:
            return np.zeros(3)
        return np.asarray(self.T_world_camera[:3], dtype=np.float64)

    @classmethod
    def from_dict(cls, d: dict, source: str = "intrinsics") -> "PinholeIntrinsics":
        """Build from a JSON-like dict; errors name ``source``."""
        if not isinstance(d, dict):
            raise InputFileError(f"{source}: expected a JSON object with {', '.join(_REQUIRED)}")
        missing = [k for k in _REQUIRED if k not in d]
        if missing:
            raise InputFileError(f"{source}: missing key(s) {', '.join(missing)} (need {', '.join(_REQUIRED)})")
        try:
            kw = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
            for k in ("width", "height"):
                if float(d[k]) != int(d[k]):
                    raise ValueError(k)
                kw[k] = int(d[k])
            if d.get("depth_scale") is not None:
                kw["depth_scale"] = float(d["depth_scale"])
            if d.get("T_world_camera") is not None:
                kw["T_world_camera"] = tuple(float(v) for v in d["T_world_camera"])
        except (TypeError, ValueError):
            raise InputFileError(f"{source}: intrinsics values must be numbers (width and height integers)") from None
        try:
            return cls(**kw)
        except InputFileError as e:
            raise InputFileError(str(e).replace("intrinsics", source, 1)) from None

    @classmethod
    def from_json(cls, path: str | Path) -> "PinholeIntrinsics":
        """Read the intrinsics JSON file (keys fx, fy, cx, cy, width, height[, depth_scale, T_world_camera])."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise InputFileError(f"{path}: no such file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise InputFileError(f"{path}: cannot read ({e})") from None
        except json.JSONDecodeError as e:
            raise InputFileError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
        return cls.from_dict(d, source=str(path))

    def to_dict(self) -> dict:
        d = asdict(self)
        d = {k: v for k, v in d.items() if v is not None}
        if "T_world_camera" in d:
            d["T_world_camera"] = list(d["T_world_camera"])
        return d

    def to_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path


def depth_to_cloud(depth: np.ndarray, intrinsics: PinholeIntrinsics, max_depth: float | None = None) -> np.ndarray:
    """Back-project a depth image (metres) to points in the OpenCV camera frame.

    Args:
        depth: ``(H, W)`` depth along the optical axis in metres; zero, negative and non-finite
            pixels (no return) are dropped, as are pixels beyond ``max_depth``.
        intrinsics: the camera; its ``width``/``height`` must match the image.
        max_depth: optional far limit in metres.

    Returns:
        ``(N, 3)`` points, row-major pixel order (x right, y down, z forward).
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise CloudError(f"depth image must be 2-D (H, W), got shape {tuple(depth.shape)}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise CloudError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} (WxH) but the intrinsics say {intrinsics.width}x{intrinsics.height}"
        )
    valid = valid_pixels(depth, max_depth)  # (H, W)
    v, u = np.nonzero(valid)  # rows, columns of valid pixels, (N,) each
    z = depth[v, u]
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=-1)  # (N, 3)


def valid_pixels(depth: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """Mask ``(H, W)`` of the pixels of a depth image that have a return: the pixels that
    :func:`depth_to_cloud` turns into points, in its (row-major) order."""
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
        if max_depth is not None:
            valid &= depth <= max_depth
    return valid


_LABEL_MODES = ("L", "P", "I;16", "I;16B", "I;16L", "I;16N", "I")
_DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def _read_image(path: Path, png_modes: tuple[str, ...], kinds: str, what: str) -> np.ndarray:
    """The raw ``(H, W)`` array of a single-channel PNG (one of ``png_modes``) or a ``.npy`` of
    dtype kinds ``kinds``; ``what`` names the image in the one-line errors."""
    if path.suffix.lower() == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as im:
                mode = im.mode
                raw = np.asarray(im)
        except (UnidentifiedImageError, OSError, SyntaxError) as e:
            raise InputFileError(f"{path}: not a readable PNG ({e})".replace("\n", " ")) from None
        if raw.ndim != 2 or mode not in png_modes:
            bits = "8- or 16-bit" if "L" in png_modes else "16-bit"
            raise InputFileError(f"{path}: {what} PNG must be single-channel {bits} (got mode {mode})")
        return raw
    try:
        raw = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise InputFileError(f"{path}: not a valid .npy file ({e})".replace("\n", " ")) from None
    if not isinstance(raw, np.ndarray) or raw.dtype.kind not in kinds or raw.ndim != 2:
        kind = "an integer" if kinds == "iub" else "a numeric"
        raise InputFileError(
            f"{path}: {what} array must be {kind} (H, W) array, got {getattr(raw, 'dtype', '?')} {getattr(raw, 'shape', None)}"
        )
    return raw


def read_label_image(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """An instance-label image ``(H, W)`` of integers (a single-channel 8- or 16-bit PNG, or a
    ``.npy`` integer array) that must match a depth image of ``shape`` pixel for pixel."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    if path.suffix.lower() not in (".png", ".npy"):
        raise InputFileError(f"{path}: unknown label-image format {path.suffix.lower()!r}; use a .png or a .npy")
    raw = _read_image(path, _LABEL_MODES, "iub", "label image")
    if raw.shape != tuple(shape):
        raise InputFileError(f"{path}: label image is {raw.shape[1]}x{raw.shape[0]} (WxH) but the depth image is {shape[1]}x{shape[0]}")
    return raw.astype(np.int64)


def read_depth_image(path: str | Path, depth_scale: float | None = None) -> np.ndarray:
    """Depth in metres ``(H, W)`` from a 16-bit PNG or a ``.npy`` array (times ``depth_scale``)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in DEPTH_SUFFIXES:
        raise InputFileError(f"{path}: unknown depth-image format {suffix!r}; use a 16-bit .png or a .npy")
    scale = _DEFAULT_SCALE[suffix] if depth_scale is None else depth_scale
    return _read_image(path, _DEPTH_MODES, "fiu", "depth").astype(np.float64) * scale


def read_depth(depth_path: str | Path, intrinsics_path: str | Path | PinholeIntrinsics, max_depth: float | None = None) -> np.ndarray:
    """Read a depth image and its intrinsics and return the cloud ``(N, 3)`` in metres.

    The cloud is in the camera frame (OpenCV), or in the world frame when the intrinsics carry
    ``T_world_camera``. The camera's optical centre in that frame is ``intrinsics.viewpoint``: pass
    it to :func:`shapegrasp.io.prepare.prepare` as ``viewpoint``.
    """
    intr = intrinsics_path if isinstance(intrinsics_path, PinholeIntrinsics) else PinholeIntrinsics.from_json(intrinsics_path)
    depth = read_depth_image(depth_path, intr.depth_scale)
    if depth.shape != (intr.height, intr.width):
        src = intrinsics_path if not isinstance(intrinsics_path, PinholeIntrinsics) else "the intrinsics"
        raise InputFileError(f"{depth_path}: image is {depth.shape[1]}x{depth.shape[0]} (WxH) but {src} says {intr.width}x{intr.height}")
    return cloud_from_depth(depth, intr, max_depth=max_depth)


def read_depth_labels(
    depth_path: str | Path, intrinsics: PinholeIntrinsics, labels_path: str | Path, max_depth: float | None = None
) -> np.ndarray:
    """The label ``(N,)`` of every point :func:`read_depth` makes of ``depth_path``, read from a
    label image aligned with it pixel for pixel."""
    depth = read_depth_image(depth_path, intrinsics.depth_scale)
    return read_label_image(labels_path, depth.shape)[valid_pixels(depth, max_depth)]


def cloud_from_depth(depth: np.ndarray, intrinsics: PinholeIntrinsics, max_depth: float | None = None) -> np.ndarray:
    """The cloud ``(N, 3)`` of a depth image in metres: camera frame (OpenCV), or the world frame
    when the intrinsics carry ``T_world_camera`` (as :func:`read_depth`, for an image in memory)."""
    points_cam = depth_to_cloud(depth, intrinsics, max_depth=max_depth)  # (N, 3)
    if intrinsics.T_world_camera is None:
        return points_cam
    T = np.asarray(intrinsics.T_world_camera, dtype=np.float64)
    return points_cam @ quat.to_rotmat(T[3:]).T + T[:3]


def write_depth(path: str | Path, depth_m: np.ndarray, depth_scale: float | None = None) -> Path:
    """Save a depth image in metres ``(H, W)``: 16-bit PNG (units of ``depth_scale``, default 1 mm,
    0 for no return) or ``.npy`` (float64 metres unless ``depth_scale`` is given)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in DEPTH_SUFFIXES:
        raise InputFileError(f"{path}: unknown depth-image format {suffix!r}; use .png or .npy")
    scale = _DEFAULT_SCALE[suffix] if depth_scale is None else depth_scale
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0) / scale  # (H, W) stored units
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".png":
        from PIL import Image

        if depth.max(initial=0.0) > 65535:
            raise CloudError(f"{path}: depth up to {depth.max() * scale:.2f} m does not fit 16 bits at {scale} m per unit")
        Image.fromarray(np.round(depth).astype(np.uint16)).save(path)
    else:
        np.save(path, depth)
    return path
