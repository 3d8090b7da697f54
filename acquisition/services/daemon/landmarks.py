"""Landmarks for the daemon: the pointer's capture of one, and the landmarks and trial names a
subject's workbook already holds.

A capture is the pointer's tip expressed in its carrying body's frame, averaged over the part
of the still window in which the tip rested: the frames before it came to rest (a pointer still
moving onto the landmark, or frames already on their way when the capture was asked) are left
out, as long as the rest holds at least half the window's frames. It is refused when the two
bodies were not both seen in at least three frames, or when the tip did not rest relative to
the body within the lab's tolerance (docs/live.md).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocaplab.processing.config import LabConfig, Pointer
from mocaplab.processing.formats.names import parts_of, subject_workbook
from mocaplab.processing.formats.workbook import read_subject_workbook, sheet_names
from mocaplab.shared.errors import MocapError, NotStill, RequestError
from mocaplab.shared.names import SUBJECT_SHEETS

from ...bus.schema import CarriedLandmarks
from ...protocol.frame import Frame
from .trials import check_no_clash

log = logging.getLogger(__name__)

Landmarks = dict[str, tuple[str, tuple[float, ...]]]   # landmark -> (carrying body, xyz in its frame, mm)


@dataclass(frozen=True)
class Capture:
    """A captured landmark: its position in the carrying body's frame, from how many frames,
    and how far the tip strayed from their mean (mm)."""

    landmark: str
    body: str
    xyz_mm: tuple[float, float, float]
    frames: int
    spread_mm: float


def carrier_of(config: LabConfig, landmark: object) -> str:
    """The body that carries ``landmark``, or a refusal naming the lab's landmarks."""
    carrier = config.virtual_markers.get(landmark) if isinstance(landmark, str) else None
    if carrier is None:
        raise RequestError(f"{landmark!r} is not a virtual marker of lab {config.name!r}; its "
                           f"landmarks are {', '.join(config.virtual_markers)}")
    return carrier


def _spread(pts: np.ndarray) -> float:
    """How far the farthest of the points ``(n, 3)`` lies from their mean."""
    return float(np.max(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))


def resting_part(pts: np.ndarray, tolerance_mm: float) -> int:
    """Where the longest run of points ``(n, 3)`` ending at the last begins whose every point
    lies within ``tolerance_mm`` of their mean (0 at once for a window all at rest, the usual
    capture, without trying each shorter run first)."""
    if _spread(pts) <= tolerance_mm:
        return 0
    start = len(pts) - 1
    while start > 0:
        if _spread(pts[start - 1:]) > tolerance_mm:
            break
        start -= 1
    return start


def capture(window: Iterable[Frame], pointer: Pointer, landmark: str, carrier: str) -> Capture:
    """The landmark's capture from the frames of the still window, averaged over the part in
    which the tip rested (raises :class:`NotStill` when that is less than half the window's
    frames, :class:`RequestError` when the bodies were not seen)."""
    tip_local = np.asarray(pointer.tip_mm, dtype=float)
    local = []
    for f in window:
        try:
            p, c = f.body(pointer.name), f.body(carrier)
        except KeyError:
            continue
        if p.visible and c.visible:
            tip = p.rotation @ tip_local + p.translation_mm
            local.append(c.rotation.T @ (tip - c.translation_mm))
    if len(local) < 3:
        raise RequestError(f"the pointer ({pointer.name}) and {carrier} were not both visible "
                           f"during the {pointer.still_s:g} s window")
    every = np.array(local)
    pts = every[resting_part(every, pointer.tolerance_mm):]
    if len(pts) < max(3, (len(every) + 1) // 2):
        raise NotStill(f"the pointer moved {_spread(every):.2f} mm relative to {carrier} during the "
                       f"capture (tolerance {pointer.tolerance_mm:g} mm); hold it still")
    x, y, z = (float(v) for v in pts.mean(axis=0))
    return Capture(landmark, carrier, (x, y, z), len(pts), _spread(pts))


def capture_at_rest(frames_since: Callable[[int], Iterable[Frame]], since_ns: int,
                    stopping: threading.Event, pointer: Pointer, landmark: str, carrier: str
                    ) -> Capture:
    """The capture of the frames received from ``since_ns`` (host monotonic clock), once the
    still window is over; a tip that came to rest late (:class:`NotStill`) is given up to one
    window more to rest in. ``stopping`` set ends the wait."""
    stopping.wait(pointer.still_s)
    give_up = time.monotonic() + pointer.still_s
    while True:
        try:
            return capture(frames_since(since_ns), pointer, landmark, carrier)
        except NotStill:
            if time.monotonic() >= give_up or stopping.is_set():
                raise
            stopping.wait(0.05)


def check_plausible(captured: Capture, others: Landmarks, pointer: Pointer) -> None:
    """Refuse a capture that cannot be the landmark: farther from its body's origin than the
    pointer's ``max_reach_mm``, or within ``min_separation_mm`` of another landmark of the same
    body (the pointer was not moved between two captures). Distances are in the body's frame;
    capturing a landmark again replaces it."""
    xyz = np.asarray(captured.xyz_mm)
    reach = float(np.linalg.norm(xyz))
    if reach > pointer.max_reach_mm:
        raise RequestError(f"{captured.landmark} lies {reach:.0f} mm from the origin of "
                           f"{captured.body} (at most {pointer.max_reach_mm:g} mm, "
                           f"[pointer] max_reach_mm): is the pointer's tip on it?")
    for name, (body, other) in others.items():
        if name == captured.landmark or body != captured.body:
            continue
        gap = float(np.linalg.norm(xyz - np.asarray(other, dtype=float)))
        if gap < pointer.min_separation_mm:
            raise RequestError(f"{captured.landmark} lies {gap:.1f} mm from {name}, digitised "
                               f"before on {body} (at least {pointer.min_separation_mm:g} mm, "
                               f"[pointer] min_separation_mm): point at {captured.landmark} and "
                               f"capture again")


class SubjectBooks:
    """The subject workbooks of a recordings folder, as the daemon consults them: the trial
    names already recorded (never recorded over) and the landmarks of a subject's
    ``landmarks`` sheet. The folder is ``settings.subjects_dir`` as it is when asked (None:
    there are none)."""

    def __init__(self, settings, config: LabConfig) -> None:
        self.settings = settings
        self.config = config

    def workbook(self, subject: str) -> Path | None:
        """``subject``'s workbook, if there is one."""
        folder = self.settings.subjects_dir
        path = None if folder is None else folder / subject_workbook(subject)
        return path if path is not None and path.is_file() else None

    def _sheets(self, subject: str):
        """Each workbook of the subject's series (``S01.xlsx`` and its continuations) with its
        sheet names; one that cannot be read is logged and passed over (only names are read)."""
        path = self.workbook(subject)
        for part in parts_of(path) if path is not None else ():
            try:
                yield part, sheet_names(part, max_mb=self.config.limits.max_workbook_mb)
            except MocapError as exc:
                log.warning("%s: sheet names not readable (%s); the recorder will keep a trial "
                            "apart if it cannot add it", part, exc)

    def recorded(self, subject: str) -> set[str]:
        """The trial names the subject's workbooks hold (those that can be read)."""
        names = {n for _, sheets in self._sheets(subject) for n in sheets}
        return names - set(SUBJECT_SHEETS)

    def check_not_recorded(self, subject: str, name: str) -> None:
        """Refuse a trial name the subject's workbook (or a continuation of it) already holds:
        a recorded trial is never overwritten (the recorder refuses it too)."""
        for part, sheets in self._sheets(subject):
            if name in sheets:
                raise RequestError(f"trial {name!r} of subject {subject!r} is already recorded "
                                   f"in {part}; choose another name")
            check_no_clash(name, set(sheets) - set(SUBJECT_SHEETS), subject, f"in {part}")

    def saved_landmarks(self, subject: str) -> Landmarks:
        """The landmarks of the subject's ``landmarks`` sheet that this lab's virtual markers
        name on the same body; none when there is no workbook or it cannot be read."""
        path = self.workbook(subject)
        if path is None:
            return {}
        try:
            record = read_subject_workbook(path, max_mb=self.config.limits.max_workbook_mb,
                                           allow_no_trials=True)
        except MocapError as exc:
            log.warning("landmarks of %s not loaded: %s", subject, exc)
            return {}
        marks = {name: (body, tuple(float(v) for v in xyz))
                 for name, (body, xyz) in record.landmarks.items()
                 if self.config.virtual_markers.get(name) == body}
        log.info("landmarks of %s from %s: %s", subject, path, ", ".join(sorted(marks)) or "none")
        return marks


class SessionLandmarks:
    """The landmarks of this session, per subject, and whose the frames carry: those digitised
    in this session, else those of the subject's workbook, else none (a subject's virtual
    markers never come from another subject). The control thread and a capture's worker both
    change them, under one lock; the tracker is handed a fresh read-only copy each time."""

    def __init__(self, books: SubjectBooks, hand_to_tracker) -> None:
        self.books = books
        self._hand = hand_to_tracker          # callable(Landmarks): what the frames carry
        self._lock = threading.Lock()
        self.by_subject: dict[str, Landmarks] = {}
        self.subject: str | None = None       # whose landmarks the frames carry

    def of(self, subject: str) -> Landmarks:
        """``subject``'s landmarks (this session's, else its workbook's), not handed over."""
        with self._lock:
            if subject not in self.by_subject:
                self.by_subject[subject] = self.books.saved_landmarks(subject)
            return dict(self.by_subject[subject])

    def use(self, subject: str) -> Landmarks:
        """Make the frames carry ``subject``'s landmarks; returns them."""
        with self._lock:
            return dict(self._use(subject))

    def _use(self, subject: str) -> Landmarks:
        if subject != self.subject:
            if subject not in self.by_subject:
                self.by_subject[subject] = self.books.saved_landmarks(subject)
            self._hand(dict(self.by_subject[subject]))
            self.subject = subject
        return self.by_subject[subject]

    def carried(self) -> CarriedLandmarks | None:
        """Whose landmarks the frames carry and which (None: nobody's yet), what the daemon's
        status reports."""
        with self._lock:
            if self.subject is None:
                return None
            return CarriedLandmarks(self.subject, sorted(self.by_subject.get(self.subject, {})))

    def add(self, subject: str, captured: Capture) -> None:
        """A new capture of ``subject``: kept, and carried by every frame from now on."""
        with self._lock:
            marks = self._use(subject)
            marks[captured.landmark] = (captured.body, captured.xyz_mm)
            self._hand(dict(marks))
