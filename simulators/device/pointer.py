"""The simulator's digitising pointer: a four-marker plate whose tip, when asked, rests on one of
the replayed subject's landmarks, aligned with the landmark's body and moving with it."""

from __future__ import annotations

import numpy as np

from mocaplab.acquisition.protocol.frame import quaternion_to_matrix
from mocaplab.acquisition.protocol.tracking import HANDLE_MISSING, HANDLE_VALID, ToolData

from ..scene import Scene

POINTER_PLATE = np.array([[0, 0, 0], [60, 0, 0], [0, 40, 0], [60, 40, 0]], dtype=float)
POINTER_TARGET = "Sim.Pointer.Target"     # the parameter that puts the tip on a landmark


def pointer_tool(scene: Scene, target: str | None, tip_mm, handle: int, status: int,
                 number: int, k: int | None) -> ToolData:
    """The pointer's tool data at scene frame ``k``: its tip (``tip_mm``, in its own frame) on
    landmark ``target``, or out of view when there is no target, no frame, or the landmark's
    body is not visible."""
    found = scene.landmarks.get(target or "")
    n = len(POINTER_PLATE)
    if found is None or k is None or not scene.visible(k, found[0]):
        return ToolData(handle, HANDLE_MISSING, port_status=status, frame_number=number,
                        tool_info=0x02, marker_info=(0,) * n, markers_mm=(),
                        markers_out_of_volume=())
    body, local = found
    q = scene.quaternion[k, body]
    rot = quaternion_to_matrix(q)
    tip = rot @ local + scene.translation_mm[k, body]
    origin = tip - rot @ np.asarray(tip_mm, dtype=float)
    markers = tuple(tuple(v) for v in (POINTER_PLATE @ rot.T + origin).tolist())
    return ToolData(handle, HANDLE_VALID, tuple(q.tolist()), tuple(origin.tolist()), 0.0, status,
                    number, 0x00, (3,) * n, None, None, markers, (False,) * n)
