"""Point-cloud input: files (PLY, PCD, XYZ, NPY/NPZ), depth images, and the preparation of the
planners' inputs (object cloud R, object+table cloud C, CoM, planning frame). See ``docs/CLOUDS.md``.

``prepare`` is imported from its module, ``from shapegrasp.io.prepare import prepare``: re-exporting it
here would hide the module ``shapegrasp.io.prepare`` behind the function of the same name."""

from shapegrasp._lazy import lazy_exports

_EXPORTS = {
    "MIN_POINTS": "clouds",
    "read_cloud": "clouds",
    "validate_cloud": "clouds",
    "write_cloud": "clouds",
    "PinholeIntrinsics": "depth",
    "depth_to_cloud": "depth",
    "read_depth": "depth",
    "PlanningInput": "prepare",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
