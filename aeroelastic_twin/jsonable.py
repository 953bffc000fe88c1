"""Plain-JSON form of results: numpy scalars and arrays to Python, NaN/inf to null."""
from __future__ import annotations

from typing import Any


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy types made plain and non-finite floats as None (JSON null)."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
