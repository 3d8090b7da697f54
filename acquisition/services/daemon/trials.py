"""The daemon's trial book: the one owner of what is recording, what was recorded in this run, a
scheduled stop and why new trials are refused. Every read and change goes through its methods,
under its own lock, and the methods hold its rules (one trial at a time, never a name twice nor
two names equal but for case, no start while a cause refuses one)."""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from mocaplab.shared.errors import RequestError
from mocaplab.shared.names import case_clash, clash_reason

# What can refuse new trials; each cause's reason is set and cleared on its own.
DISK = "disk"          # too little room for the journal
JOURNAL = "journal"    # the journal cannot be written


@dataclass(frozen=True)
class ActiveTrial:
    subject: str
    name: str
    started_wall_ns: int = 0


def check_no_clash(name: str, existing: Iterable[str], subject: str, where: str) -> None:
    """Refuse a trial name that differs only in case from one of the subject's trials (or whose
    trial type does): one workbook sheet, and one population sheet, for spreadsheet programs."""
    other = case_clash(name, existing)
    if other is not None:
        raise RequestError(f"trial {name!r} of subject {subject!r} {clash_reason(name, other)}, "
                           f"recorded {where}; spreadsheets take them for one name")


class TrialBook:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: ActiveTrial | None = None
        self._done: list[ActiveTrial] = []
        self._stop_at: int | None = None
        self._refusals: dict[str, str] = {}

    # --- what it holds -------------------------------------------------------------------

    @property
    def current(self) -> ActiveTrial | None:
        return self._current           # one reference, read whole

    def done_names(self, subject: str) -> set[str]:
        """The subject's trials recorded in this run, the one recording included."""
        with self._lock:
            names = {t.name for t in self._done if t.subject == subject}
            if self._current is not None and self._current.subject == subject:
                names.add(self._current.name)
            return names

    @property
    def refusing(self) -> str:
        """Why new trials are refused ("" when they are not), every cause's reason."""
        with self._lock:
            return "; ".join(self._refusals.values())

    def refuse(self, cause: str, reason: str) -> None:
        with self._lock:
            self._refusals[cause] = reason

    def allow(self, cause: str) -> None:
        with self._lock:
            self._refusals.pop(cause, None)

    # --- starting and stopping -----------------------------------------------------------

    def start(self, subject: str, name: str, *, wall_ns: int) -> ActiveTrial:
        """Open trial ``name`` of ``subject``; raises :class:`RequestError` saying why not."""
        with self._lock:
            if self._refusals:
                raise RequestError(f"new trials are refused: {'; '.join(self._refusals.values())}")
            if self._current is not None:
                c = self._current
                raise RequestError(f"trial {c.name!r} of subject {c.subject!r} is still "
                                   f"recording; stop it first")
            if any(t.subject == subject and t.name == name for t in self._done):
                raise RequestError(f"trial {name!r} of subject {subject!r} was already recorded "
                                   f"in this session; choose another name")
            check_no_clash(name, (t.name for t in self._done if t.subject == subject), subject,
                           "in this session")
            self._current, self._stop_at = ActiveTrial(subject, name, wall_ns), None
            return self._current

    def stop(self) -> ActiveTrial:
        """Close the trial recording now; raises :class:`RequestError` when none is."""
        with self._lock:
            return self._close()

    def stop_if_open(self) -> ActiveTrial | None:
        """Close the trial recording, if one is (the daemon stopping)."""
        with self._lock:
            return self._close() if self._current is not None else None

    def stop_at(self, at: int, last_frame: int | None) -> tuple[ActiveTrial, bool]:
        """Close the trial with the last frame numbered at most ``at``: now when that frame has
        passed (``last_frame`` is the newest published), else scheduled. Returns the trial and
        whether the stop is scheduled."""
        with self._lock:
            if self._current is None:
                raise RequestError("no trial is recording")
            if last_frame is None or last_frame < at:
                self._stop_at = at
                return self._current, True
            return self._close(), False

    def due(self, frame_numbers: np.ndarray) -> tuple[int, ActiveTrial] | None:
        """Where a scheduled stop falls in frames about to be published: the index of the first
        frame past it and the trial, now closed; None when no stop falls in them."""
        with self._lock:
            if self._stop_at is None or self._current is None:
                return None
            past = np.flatnonzero(frame_numbers > self._stop_at)
            if not len(past):
                return None
            return int(past[0]), self._close()

    def _close(self) -> ActiveTrial:
        if self._current is None:
            raise RequestError("no trial is recording")
        trial, self._current, self._stop_at = self._current, None, None
        self._done.append(trial)
        return trial
