"""The data model of a recorded subject, shared by every reader, the numerics and the writers:
a subject's info, metadata and landmarks, its trials (frames, times and markers) and the events a
file marks in a trial. Readers make these (:mod:`.formats`), :mod:`.analysis` computes on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mocaplab.shared.names import trial_type


@dataclass(frozen=True)
class MarkedEvent:
    """A moment a file marks in its trial (a C3D ``EVENT``): ``Foot Strike`` on the ``Left``.

    ``time_s`` is on the trial's own clock, the one its ``time_s`` column uses."""

    label: str
    context: str
    time_s: float


@dataclass(frozen=True)
class ForcePlate:
    """One force plate of a trial: where it is and the load on it, at the analog rate.

    ``force`` ``(m, 3)`` N is the force on the plate and ``moment`` ``(m, 3)`` N mm its moment
    about the plate's surface centre, both in lab axes, ``m`` being the trial's frames times
    ``samples_per_frame``; a frame's samples start at the frame's instant. ``samples`` ``(m,
    k)`` are the plate's analog channels as read (scaled, in their ``units``) and ``channels``
    their labels, which an exported C3D writes again."""

    number: int                    # the plate's place in the file, from 1
    geometry: Any                  # a numerics.plates.PlateGeometry: where it is, its type
    force: np.ndarray
    moment: np.ndarray
    rate_hz: float
    samples_per_frame: int
    channels: tuple[str, ...] = ()
    samples: np.ndarray | None = None
    units: tuple[str, ...] = ()


@dataclass(frozen=True)
class Trial:
    """One trial: frames, times and marker positions in sheet column order.

    ``markers`` is ``(n_frames, n_markers, 3)`` in mm, NaN where the cell was blank.
    """

    name: str
    frame: np.ndarray
    time_s: np.ndarray
    marker_names: tuple[str, ...]
    markers: np.ndarray
    notes: tuple[str, ...] = ()     # what the reader set aside (formula cells), said in warnings
    events: tuple[MarkedEvent, ...] = ()  # what the file marks in the trial (C3D files)
    plates: tuple[ForcePlate, ...] = ()   # the force plates recorded with it (C3D files)
    plate_errors: tuple[str, ...] = ()    # why a plate of the file could not be read, a line each

    @property
    def trial_type(self) -> str:
        return trial_type(self.name)

    def select(self, names: tuple[str, ...]) -> np.ndarray:
        """Markers ``(n, len(names), 3)`` in the order asked, NaN for names the sheet lacks."""
        out = np.full((len(self.frame), len(names), 3), np.nan)
        pos = {m: i for i, m in enumerate(self.marker_names)}
        for j, m in enumerate(names):
            if m in pos:
                out[:, j] = self.markers[:, pos[m]]
        return out


@dataclass
class SubjectRecord:
    """A subject: its info, capture metadata, landmarks, trials and the trials that failed to read."""

    subject_id: str
    info: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    landmarks: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)
    trials: list[Trial] = field(default_factory=list)
    trial_errors: list[tuple[str, str]] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)


