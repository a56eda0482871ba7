"""Object library and splits (SPEC "Objects and splits"), dataset files."""

from shapegrasp.data.objects import (
    NAMED_OBJECTS,
    SPLITS,
    ObjectPart,
    SimObject,
    fit_scale,
    list_objects,
    load_object,
    object_split,
    resolve_objects,
)

__all__ = [
    "NAMED_OBJECTS",
    "SPLITS",
    "ObjectPart",
    "SimObject",
    "fit_scale",
    "list_objects",
    "load_object",
    "object_split",
    "resolve_objects",
]
