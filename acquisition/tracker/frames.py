"""A tracking reply as the one frame type: each tool's pose, status and markers as a
:class:`~..protocol.frame.BodyState`, and the digitised landmarks the frame carries.

Markers on tools come from BX option 0x0008 together with 0x0002: the marker-information nibbles
say which of the tool's markers were seen, and the positions are those markers in order.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..protocol.frame import DISABLED, MISSING, VISIBLE, BodyState
from ..protocol.tracking import HANDLE_DISABLED, HANDLE_VALID, ToolData, TrackingReply

_NO_POSE = (float("nan"),) * 4


@dataclass(frozen=True)
class ToolSlot:
    """A port handle as the driver knows it: the body it is, and its marker count if known."""

    handle: int
    name: str
    n_markers: int | None = None


def body_state(t: ToolData, slot: ToolSlot | None) -> BodyState:
    """One tool of a tracking reply as a body of the frame (``slot``: its port handle's name
    and marker count, when the driver knows them)."""
    slot = slot or ToolSlot(t.handle, f"tool{t.handle:02X}")
    n = slot.n_markers
    positions = t.markers_mm or ()
    info = t.marker_info
    if info is None:                         # positions in marker order
        if n is None or n == len(positions):
            markers = np.array(positions, dtype=float).reshape(-1, 3)
        else:
            markers = np.full((n, 3), np.nan)
            k = min(n, len(positions))
            if k:
                markers[:k] = positions[:k]
    else:                                    # positions of the markers marked seen
        seen = [i for i, v in enumerate(info) if v != 0]
        if n is None:
            n = max(len(positions), (seen[-1] + 1) if seen else 0)
        markers = np.full((n, 3), np.nan)
        for k, pos in zip(seen, positions):
            if k < n:
                markers[k] = pos
    if t.status == HANDLE_VALID:
        status, q = VISIBLE, np.array(t.quaternion, dtype=float)
        tr, err = np.array(t.translation_mm, dtype=float), float(t.rms_error_mm)
    else:
        status = DISABLED if t.status == HANDLE_DISABLED else MISSING
        q, tr, err = np.array(_NO_POSE), np.array(_NO_POSE[:3]), float("nan")
    ps = t.port_status or 0
    return BodyState(slot.name, t.handle, status, q, tr, err, ps, markers, bool(ps & 0x40))


def landmark_positions(marks: Mapping[str, tuple[str, Sequence[float]]],
                       bodies: tuple[BodyState, ...]) -> dict[str, np.ndarray]:
    """Digitised landmarks (``marks``: landmark -> carrying body, position in its frame, mm)
    carried by their body's pose; NaN while it is not visible."""
    if not marks:
        return {}
    by_name = {b.name: b for b in bodies}
    out = {}
    for name, (body, local) in marks.items():
        b = by_name.get(body)
        if b is None or not b.visible:
            out[name] = np.full(3, np.nan)
        else:
            out[name] = b.rotation @ np.asarray(local, dtype=float) + b.translation_mm
    return out


def frame_number(reply: TrackingReply) -> int | None:
    """The device frame number of a reply: the first tool's that has one."""
    for t in reply.tools:
        if t.frame_number is not None:
            return t.frame_number
    return None
