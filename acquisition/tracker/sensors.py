"""Sensors that stand for markers (docs/aurora.md): an NDI Aurora's wired sensors named like the
lab's markers, gathered into the lab's bodies, so that the frames of an Aurora look like those of
an optical tracker to everything after the driver.

A sensor named like a marker of a lab body gives that marker its position (a 5-DOF sensor has no
roll, and a position needs none). A sensor named like a lab body gives that body its pose (it
must be a 6-DOF sensor). Any other sensor (the pointer, one the lab does not name) stays a body
of its own. A body whose pose no sensor gives is reported missing, with its markers.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..protocol.frame import FRAME_INTS, MISSING, POSE, STATUSES, FrameBlock, FrameLayout

MISSING_CODE = STATUSES.index(MISSING)     # a body's status code when no sensor poses it


class SensorGroups:
    """The regrouping of blocks whose bodies are sensors (see the module's doc), planned once
    per layout of sensors."""

    def __init__(self, body_markers: Mapping[str, tuple[str, ...]]) -> None:
        self.body_markers = {b: tuple(m) for b, m in body_markers.items()}
        self.markers = {m for ms in self.body_markers.values() for m in ms}
        self._plans: dict[FrameLayout, tuple] = {}

    @classmethod
    def needed(cls, names, body_markers: Mapping[str, tuple[str, ...]]) -> "SensorGroups | None":
        """The regrouping, if some of the tools ``names`` are named like markers of the lab."""
        groups = cls(body_markers)
        return groups if groups.markers & set(names) else None

    def _plan(self, lay: FrameLayout) -> tuple:
        sensor = {n: i for i, n in enumerate(lay.names)}
        groups = [(b, ms) for b, ms in self.body_markers.items()
                  if b in sensor or any(m in sensor for m in ms)]
        own = [i for i, n in enumerate(lay.names)
               if n not in self.markers and n not in self.body_markers]
        b_in = len(lay.names)
        starts = np.concatenate([[0], np.cumsum(lay.n_markers)]).astype(int)
        m_in = 1 + POSE * b_in
        names, handles, counts = [], [], []
        pose_src: list[int] = []              # -1: no source (NaN, or missing / 0)
        marker_src: list[int] = []
        int_src: list[int] = []
        for body, ms in groups:
            s = sensor.get(body, -1)
            names.append(body)
            handles.append(lay.handles[s] if s >= 0 else 0)
            counts.append(len(ms))
            pose_src.append(s)
            for m in ms:
                k = sensor.get(m, -1)
                marker_src.extend([1 + POSE * k + 4 + a if k >= 0 else -1 for a in range(3)])
        for i in own:
            names.append(lay.names[i])
            handles.append(lay.handles[i])
            counts.append(lay.n_markers[i])
            pose_src.append(i)
            marker_src.extend(range(m_in + 3 * starts[i], m_in + 3 * starts[i + 1]))
        b_out = len(names)
        cols = [0]
        for s in pose_src:
            cols.extend(range(1 + POSE * s, 1 + POSE * (s + 1)) if s >= 0 else [-1] * POSE)
        cols.extend(marker_src)
        cols.extend(range(m_in + 3 * starts[-1], lay.n_floats))     # virtual markers, plates
        for part in range(3):                           # status, port status, out of volume
            int_src.extend(FRAME_INTS + part * b_in + s if s >= 0 else -1 for s in pose_src)
        out = FrameLayout(tuple(names), tuple(handles), tuple(counts), lay.virtual, lay.plates)
        floats = np.asarray(cols, dtype=np.intp)
        ints = np.asarray(list(range(FRAME_INTS)) + int_src, dtype=np.intp)
        fill = np.zeros(len(ints), dtype=np.int64)
        fill[FRAME_INTS:FRAME_INTS + b_out] = MISSING_CODE
        return out, floats, ints, fill

    def block(self, block: FrameBlock) -> FrameBlock:
        plan = self._plans.get(block.layout)
        if plan is None:
            plan = self._plans[block.layout] = self._plan(block.layout)
        lay, floats, ints, fill = plan
        f = block.floats[:, floats]
        f[:, floats < 0] = np.nan
        i = block.ints[:, ints]
        i[:, ints < 0] = fill[ints < 0]
        return FrameBlock(lay, i, f, block.strays_mm)
