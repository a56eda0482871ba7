"""Object library and splits (SPEC "Objects and splits"), dataset files."""

from shapegrasp._lazy import lazy_exports

_EXPORTS = {
    "NAMED_OBJECTS": "objects",
    "SPLITS": "objects",
    "ObjectPart": "objects",
    "SimObject": "objects",
    "fit_scale": "objects",
    "list_objects": "objects",
    "load_object": "objects",
    "object_split": "objects",
    "resolve_objects": "objects",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
