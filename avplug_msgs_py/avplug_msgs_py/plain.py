"""Plain-Python conversion for JSON payloads (pure numpy, no ROS imports, so ROS-free cores can use it too)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np


def to_plain(obj: Any) -> Any:
    """Recursively turn numpy arrays/scalars and tuples into plain Python, and non-finite floats into None
    (JSON has no NaN or infinity)."""
    if isinstance(obj, dict):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist())
    if isinstance(obj, np.generic):
        return to_plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
