"""The frame-row buffer: frame blocks from the bus turned into rows of the lab's markers and
points as float64 arrays, with no Python object per frame (the recorder's trials and the
monitor's angles both start here)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..protocol.frame import FrameBlock


class FrameRows:
    """Frame blocks to rows of the columns ``names`` (a lab's markers, then its points: x y z
    each), NaN where not seen: each body's markers by ``bodies`` (a body's name -> its
    markers, in the tracker's order), virtual markers and points by name. The mapping is worked
    out once per layout of bodies in the messages."""

    def __init__(self, names: Sequence[str], bodies: Mapping[str, Sequence[str]]) -> None:
        self.names = tuple(names)
        self.bodies = {b: tuple(m) for b, m in bodies.items()}
        self.col = {m: i for i, m in enumerate(self.names)}
        self.width = 3 * len(self.col)
        self._plans: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _plan(self, bodies: tuple[tuple[str, int], ...], virtual: tuple[str, ...]
              ) -> tuple[np.ndarray, np.ndarray]:
        key = (bodies, virtual)
        plan = self._plans.get(key)
        if plan is None:
            src: list[int] = []
            dst: list[int] = []
            at = 0
            for name, n in bodies:
                markers = self.bodies.get(name, ())[:n]
                for i, m in enumerate(markers):
                    src += [3 * (at + i) + a for a in range(3)]
                    dst += [3 * self.col[m] + a for a in range(3)]
                at += n
            for i, v in enumerate(virtual):
                if v in self.col:
                    src += [3 * (at + i) + a for a in range(3)]
                    dst += [3 * self.col[v] + a for a in range(3)]
            if len(self._plans) > 64:
                self._plans.clear()
            plan = self._plans[key] = (np.array(src, dtype=np.intp), np.array(dst, dtype=np.intp))
        return plan

    def rows(self, block: FrameBlock) -> np.ndarray:
        """The rows ``(n, 3 * markers)`` of a block's frames."""
        lay = block.layout
        src, dst = self._plan(tuple(zip(lay.names, lay.n_markers)), lay.virtual)
        out = np.full((len(block), self.width), np.nan)
        out[:, dst] = block.marker_values()[:, src]
        return out
