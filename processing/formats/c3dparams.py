"""Reading a C3D file's parameters as ezc3d hands them over (a group, a name, a value that is
an array of numbers or a list of text), for the readers of :mod:`.c3d` and :mod:`.c3dplates`."""

from __future__ import annotations

from typing import Any

import numpy as np

UNIT_MM = {"mm": 1.0, "millimeters": 1.0, "cm": 10.0, "m": 1000.0, "meters": 1000.0}


def value(params: Any, group: str, name: str) -> Any:
    """A parameter's value, or None when the file lacks it."""
    try:
        return params[group][name]["value"]
    except KeyError:
        return None


def scalar(params: Any, group: str, name: str) -> float | None:
    v = value(params, group, name)
    if not isinstance(v, np.ndarray) or v.size == 0:     # a text parameter, or an empty one
        return None
    return float(v.ravel()[0])


def strings(params: Any, group: str, name: str) -> list[str]:
    v = value(params, group, name)
    if v is None:
        return []
    if isinstance(v, str):
        return [v]
    return [str(x) for x in v]


def listed(params: Any, group: str, name: str) -> list[str]:
    """``LABELS`` then ``LABELS2``, ``LABELS3``... (one parameter holds at most 255 entries)."""
    out = strings(params, group, name)
    k = 2
    while value(params, group, f"{name}{k}") is not None:
        out += strings(params, group, f"{name}{k}")
        k += 1
    return out
