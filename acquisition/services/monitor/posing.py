"""Live posing from any three markers: each body of the lab is posed, frame by frame, from three
or more of its markers, as the tracker poses a tool, so an occluded marker does not blank the
live angles (docs/live.md).

Each body's cluster geometry is learnt from the first frames that show all of its markers (the
median body-frame positions over :attr:`LivePosing.LEARN_FRAMES` of them, the batch's own
:func:`~mocaplab.processing.numerics.preprocess.reference_geometries`); from then on a frame that
lacks some of a body's markers gets them by the batch's rigid fit
(:func:`~mocaplab.processing.numerics.preprocess.pose_from_three`) wherever three remain. A body
never seen whole is left as it comes.
"""

from __future__ import annotations

import threading

import numpy as np

from mocaplab.processing.analysis.pipeline import Layout
from mocaplab.processing.numerics.preprocess import pose_from_three, reference_geometries


class LivePosing:
    """:meth:`block` with frames' lab markers ``(n, k, 3)`` (or call with one frame's): the
    markers with each body's missing ones rebuilt where three remain, and the names of the
    bodies posed from fewer markers than they have."""

    LEARN_FRAMES = 50       # whole frames of a body before its geometry is taken as known

    def __init__(self, layout: Layout, *, tol_mm: float) -> None:
        self.bodies = list(layout.bodies)
        self.tol_mm = tol_mm
        self.geoms: list[np.ndarray | None] = [None] * len(self.bodies)
        self._seen: list[list[np.ndarray]] = [[] for _ in self.bodies]
        self._phys = [np.asarray(b.markers, dtype=np.intp) for b in self.bodies]
        self._all = np.unique(np.concatenate(self._phys)) if self.bodies else np.empty(0, int)
        self._learning = bool(self.bodies)     # some body's geometry is still to be learnt
        # the kernels loaded beside the first frames, not in their way
        threading.Thread(target=self._warm, name="posing-warm", daemon=True).start()

    def _warm(self) -> None:
        """Run the learning and the fit once on a made-up body: loading their compiled
        kernels when the first geometry is learnt and the first marker is occluded held the
        live stream for some 40 to 90 ms each time (0.7 s in all, off the stream here)."""
        body = next((b for b in self.bodies if len(b.markers) >= 4), None)
        if body is None:
            return
        shape = np.array([[0, 0, 0], [100, 0, 0], [0, 80, 0]] +
                         [[40 + 10 * i, 30, 20 + 5 * i] for i in range(len(body.markers) - 3)],
                         dtype=float)
        markers = np.full((3, 1 + max(body.markers + body.virtual), 3), np.nan)
        markers[:, list(body.markers)] = shape + np.arange(3)[:, None, None]
        wanted = np.concatenate([np.ones(len(body.markers), dtype=bool),
                                 np.zeros(len(body.virtual), dtype=bool)])
        geom = reference_geometries(markers, [body], [wanted])[0]
        markers[2, body.markers[0]] = np.nan
        pose_from_three(markers, [body], [geom], tol_mm=self.tol_mm)

    def known(self) -> list[str]:
        """The bodies whose geometry is known."""
        return [b.name for b, g in zip(self.bodies, self.geoms) if g is not None]

    def _learn(self, markers: np.ndarray, present: np.ndarray) -> None:
        for b, (body, phys) in enumerate(zip(self.bodies, self._phys)):
            if self.geoms[b] is None and present[phys].all():
                self._seen[b].append(markers.copy())
                if len(self._seen[b]) >= self.LEARN_FRAMES:
                    wanted = np.concatenate([np.ones(len(phys), dtype=bool),
                                             np.zeros(len(body.virtual), dtype=bool)])
                    geom = reference_geometries(np.stack(self._seen[b]), [body], [wanted])[0]
                    self.geoms[b] = geom if np.isfinite(geom[:len(phys)]).all() else None
                    self._seen[b] = []

    def __call__(self, markers: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """One frame's markers ``(k, 3)``: :meth:`block` of one."""
        filled, reduced = self.block(markers[None])
        return filled[0], reduced

    def block(self, markers: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """Frames' markers ``(n, k, 3)`` with each body's missing ones rebuilt where three
        remain, and the bodies posed from fewer markers than they have in any of them."""
        if not self._learning and not np.isnan(markers[:, self._all]).any():
            return markers, ()                     # every body whole: the usual frames, fast
        present = np.isfinite(markers).all(axis=2)
        if self._learning:
            for i in range(len(markers)):          # a frame at a time, until every body is known
                self._learn(markers[i], present[i])
                self._learning = any(g is None for g in self.geoms)
                if not self._learning:
                    break
        lacking = ~present[:, self._all].all(axis=1)
        if not lacking.any():
            return markers, ()
        filled, reduced = pose_from_three(markers[lacking], self.bodies, self.geoms,
                                          tol_mm=self.tol_mm)
        out = np.array(markers, copy=True)
        out[lacking] = filled
        return out, tuple(b.name for b, r in zip(self.bodies, np.asarray(reduced.any(axis=0))) if r)
