"""Point-cloud input: files (PLY, PCD, XYZ, NPY/NPZ), depth images, and the preparation of the
planners' inputs (object cloud R, object+table cloud C, CoM, planning frame). See ``docs/CLOUDS.md``.

``prepare`` is imported from its module, ``from shapegrasp.io.prepare import prepare``: re-exporting it
here would hide the module ``shapegrasp.io.prepare`` behind the function of the same name."""

from shapegrasp.io.clouds import MIN_POINTS, read_cloud, validate_cloud, write_cloud
from shapegrasp.io.depth import PinholeIntrinsics, depth_to_cloud, read_depth
from shapegrasp.io.prepare import PlanningInput

__all__ = [
    "MIN_POINTS",
    "read_cloud",
    "write_cloud",
    "validate_cloud",
    "PinholeIntrinsics",
    "depth_to_cloud",
    "read_depth",
    "PlanningInput",
]
