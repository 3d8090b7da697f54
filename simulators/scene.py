"""What the simulated tracker sees: rigid bodies posed frame by frame, replayed from recorded
markers.

A :class:`Scene` holds, per frame, each body's pose (the least-squares fit of its reference
geometry to the recorded markers) and its markers; a body with fewer than three visible markers
is missing, as a tracker reports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocaplab.acquisition.protocol.frame import matrix_to_quaternion
from mocaplab.processing.config import LabConfig
from mocaplab.processing.numerics.preprocess import BodyIndex, clean, reference_geometry
from mocaplab.processing.numerics.rigid import rigid_fit

MIN_MARKERS = 3


@dataclass(frozen=True)
class Scene:
    """Poses and markers of every body over a trial.

    Attributes
    ----------
    names : tuple of str
        Body names, in tool order.
    rate_hz : float
    geometry : tuple of ndarray
        Each body's markers in its frame, ``(n_markers, 3)`` (the tool definition).
    quaternion : ndarray (n_frames, n_bodies, 4)
        ``(q0, qx, qy, qz)``, NaN where the body is missing.
    translation_mm : ndarray (n_frames, n_bodies, 3)
    rms_mm : ndarray (n_frames, n_bodies)
    markers_mm : tuple of ndarray
        Per body ``(n_frames, n_markers, 3)``, NaN where a marker was not seen.
    strays_mm : ndarray (n_frames, n_strays, 3)
        Recorded markers that belong to no body (reported as stray markers), NaN when not seen.
    """

    names: tuple[str, ...]
    rate_hz: float
    geometry: tuple[np.ndarray, ...]
    quaternion: np.ndarray
    translation_mm: np.ndarray
    rms_mm: np.ndarray
    markers_mm: tuple[np.ndarray, ...]
    strays_mm: np.ndarray = field(default_factory=lambda: np.empty((0, 0, 3)))
    landmarks: dict[str, tuple[int, np.ndarray]] = field(default_factory=dict)
    # digitised landmarks: name -> (carrying body, position in its frame, mm); the pointer
    # visits them on request
    plates: tuple = ()       # the trial's force plates (records.ForcePlate), served by QTM
    stray_names: tuple[str, ...] = ()   # the strays' names in the trial (QTM labels them)

    @property
    def n_frames(self) -> int:
        return self.quaternion.shape[0]

    def visible(self, frame: int, body: int) -> bool:
        return bool(np.isfinite(self.quaternion[frame, body, 0]))


def scene_from_markers(markers: np.ndarray, config: LabConfig, *, rate_hz: float,
                       strays_mm: np.ndarray | None = None,
                       landmarks: dict[str, tuple[str, np.ndarray]] | None = None,
                       plates: tuple = (), stray_names: tuple[str, ...] = ()) -> Scene:
    """A scene from recorded markers ``(n, k, 3)`` in ``config.marker_names`` order, and
    optionally markers of no body ``(n, s, 3)``, replayed as strays, and the trial's force
    plates."""
    names = config.marker_names
    pos = {m: i for i, m in enumerate(names)}
    markers, missing = clean(markers)
    n = markers.shape[0]
    nb = len(config.bodies)
    quat = np.full((n, nb, 4), np.nan)
    trans = np.full((n, nb, 3), np.nan)
    rms = np.full((n, nb), np.nan)
    geoms, per_body = [], []
    for b_i, body in enumerate(config.bodies):
        idx = tuple(pos[m] for m in body.markers)
        bi = BodyIndex(body.name, idx, tuple(pos[m] for m in body.frame))  # type: ignore[arg-type]
        geom = reference_geometry(markers, bi)
        if np.isnan(geom).any():
            raise ValueError(f"body {body.name!r}: some marker is never seen with the frame "
                             f"markers, so its tool geometry is unknown")
        geoms.append(geom)
        pts = markers[:, list(idx)]
        seen = ~missing[:, list(idx)]
        per_body.append(pts)
        count = seen.sum(axis=1)
        frames = np.flatnonzero(count >= MIN_MARKERS)
        patterns, inverse = np.unique(seen[frames], axis=0, return_inverse=True)
        for p, pattern in enumerate(patterns):
            fr = frames[inverse.ravel() == p]
            cols = np.flatnonzero(pattern)
            r, t, e = rigid_fit(geom[cols], pts[fr][:, cols])
            quat[fr, b_i] = matrix_to_quaternion(r)
            trans[fr, b_i] = t
            rms[fr, b_i] = e
    strays = np.empty((n, 0, 3)) if strays_mm is None else clean(strays_mm)[0]
    names = tuple(b.name for b in config.bodies)
    marks = {name: (names.index(body), np.asarray(xyz, dtype=float))
             for name, (body, xyz) in (landmarks or {}).items() if body in names}
    return Scene(names, float(rate_hz), tuple(geoms), quat, trans, rms, tuple(per_body), strays,
                 marks, tuple(plates), tuple(stray_names))
