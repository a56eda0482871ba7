"""The one JSON converter: plain data from dataclasses, numpy and torch values, with non-finite
numbers as ``null`` (JSON has no NaN or infinity)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["finite", "jsonable", "dumps"]


def finite(x: Any) -> float | None:
    """``float(x)``, or None for None, NaN and infinities."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(x: Any) -> Any:
    """``x`` as plain JSON data: dataclasses and mappings become dicts (keys as strings),
    sequences and arrays lists, numpy and torch scalars Python numbers, paths strings."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        return finite(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "detach") and hasattr(x, "tolist"):  # a torch tensor
        return jsonable(x.detach().cpu().tolist())
    return x


def dumps(x: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`jsonable` ``(x)`` (strict: no NaN can slip through)."""
    return json.dumps(jsonable(x), allow_nan=False, **kwargs)
