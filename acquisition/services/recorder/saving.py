"""The recorder's saving: where a recorded trial and a landmark go, and the thread that writes
them while the recorder goes on receiving.

A trial goes into the subject's series of workbooks (``<subject>.xlsx``, continued in
``<subject>.2.xlsx``... past ``limits.max_workbook_mb``) without rewriting earlier trials, its
kinematics into ``<subject>_kinematics.xlsx`` (the batch's own computation, from the sheet as
saved), and with ``c3d`` the whole trial into ``<subject>/<trial>.c3d``. A workbook or file that
cannot take the trial is never touched: the trial goes alone into ``recovered/``, and what
cannot be written at all stays in the daemon's journal (``mocaplab record --from-journal``).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocaplab.processing.config import LabConfig
from mocaplab.processing.formats.names import subject_workbook
from mocaplab.processing.formats.workbook import check_subject_id
from mocaplab.processing.records import Trial
from mocaplab.shared.errors import MocapError

from ...bus.schema import LandmarkCaptured
from .capture import OpenTrial

log = logging.getLogger(__name__)
RECOVERED = "recovered"   # trials whose subject workbook could not take them go here, alone
LOCK = ".mocaplab-recorder.lock"   # held by the recorder writing into a folder


class FolderLock:
    """One recorder a recordings folder: a second one would save clashing trials. The lock is
    an advisory lock on ``OUT/.mocaplab-recorder.lock`` (the holder's pid written in it), which
    the system releases when the holder exits, however it ends."""

    def __init__(self, folder: Path) -> None:
        import fcntl

        self.path = folder / LOCK
        self._file = open(self.path, "a+")
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.seek(0)
            holder = self._file.read().strip() or "?"
            self._file.close()
            raise MocapError(f"{folder} is being recorded into by another recorder (pid {holder}): "
                             f"stop it first, or record into another folder") from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"{os.getpid()}\n")
        self._file.flush()

    def release(self) -> None:
        if not self._file.closed:
            self._file.close()


# --- the jobs the saver thread carries out, typed ---------------------------------------------

@dataclass(frozen=True)
class SaveTrial:
    """A trial that ended: its frames up to ``last_seq``, and why it ended if not by its stop."""

    trial: OpenTrial
    last_seq: int
    reason: str | None = None


@dataclass(frozen=True)
class SaveLandmark:
    """A ``landmark`` event, for the subject workbook's ``landmarks`` sheet."""

    event: LandmarkCaptured


class Saver:
    """Carries out save jobs in order on a thread of its own while :meth:`running`, so frames
    keep arriving during a save; outside it, at once, in the caller's thread. A job that fails is
    logged and never stops the saver."""

    def __init__(self, do: Callable[[SaveTrial | SaveLandmark], Path | None]) -> None:
        self._do = do
        self._jobs: queue.Queue | None = None
        self._thread: threading.Thread | None = None

    def submit(self, job: SaveTrial | SaveLandmark) -> Path | None:
        """Queue ``job`` (None), or, when no saver thread runs, carry it out and return what it
        wrote."""
        if self._jobs is not None:
            self._jobs.put(job)
            return None
        return self._run(job)

    def _run(self, job: SaveTrial | SaveLandmark) -> Path | None:
        try:
            return self._do(job)
        except (MocapError, OSError) as exc:
            log.error("%s", exc)
            return None
        except Exception as exc:      # noqa: BLE001 - one trial's defect never ends the saver
            what = (f"{job.trial.name} of {job.trial.subject}" if isinstance(job, SaveTrial)
                    else "a landmark")
            log.error("saving %s failed (%s: %s); its frames are in the daemon's journal, and "
                      "the recorder goes on", what, type(exc).__name__, exc)
            return None

    def _loop(self) -> None:
        assert self._jobs is not None
        # the writers' modules loaded while no trial waits for them (2.6 s, most of it
        # scipy's), not at the first trial's save
        import mocaplab.processing.formats.books  # noqa: F401
        while (job := self._jobs.get()) is not None:
            self._run(job)

    def start(self) -> None:
        self._jobs = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name="recorder-saver")
        self._thread.start()

    def stop(self) -> None:
        """Finish every queued job, then stop the thread."""
        if self._jobs is not None and self._thread is not None:
            self._jobs.put(None)
            self._thread.join()
        self._jobs = self._thread = None


@dataclass(frozen=True)
class SavedTrial:
    """What saving a trial wrote: its subject workbooks, in order (none when not even the
    journal's copy could be kept apart), and, when its kinematics could not be computed or
    written, why (one line; its frames are saved all the same)."""

    workbooks: list[Path]
    kinematics_error: str | None = None


# --- where things go ----------------------------------------------------------------------------

class TrialFiles:
    """The files of one recordings folder: a recorded trial's sheet, C3D and kinematics, and a
    subject's landmarks."""

    def __init__(self, out_dir: Path, config: LabConfig, *, version: str, kinematics: bool,
                 c3d: bool) -> None:
        self.out_dir = out_dir
        self.config = config
        self.version = version
        self.kinematics = kinematics
        self.c3d = c3d
        self.max_mb = config.limits.max_workbook_mb

    def meta(self) -> dict:
        return {"lab": self.config.name, "software": f"mocaplab {self.version}".strip()}

    def save_trial(self, trial: OpenTrial, whole: Trial, reason: str | None) -> SavedTrial:
        """``whole`` into the subject's workbooks (as consecutive trials when one workbook cannot
        hold it), its kinematics, and its C3D: the workbooks written, in order, and why the
        trial has no kinematics if it has none."""
        from mocaplab.processing.formats.books import trial_parts

        start = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(trial.t_wall_ns / 1e9))
        parts = trial_parts(whole, self.max_mb)
        if len(parts) > 1:
            log.warning("%s of %s: %d frames are more than one workbook takes under "
                        "limits.max_workbook_mb; saved as %d consecutive trials %s", trial.name,
                        trial.subject, len(whole.frame), len(parts), ", ".join(p.name for p in parts))
        written: list[Path] = []
        failed: list[str] = []
        for part in parts:
            meta = {**self.meta(), f"start_{part.name}": start}
            if reason:
                meta[f"stop_reason_{part.name}"] = reason
            if len(parts) > 1:
                meta[f"segment_{part.name}"] = (f"frames {part.frame[0]} to {part.frame[-1]} of "
                                                f"trial {trial.name}")
            path = self._save_sheet(trial, part, meta)
            if path is None:
                continue
            written.append(path)
            if self.kinematics and path.parent == self.out_dir:
                reason = self._save_kinematics(path, trial.subject, part.name)
                if reason is not None:
                    failed.append(reason)
        if self.c3d:        # the whole trial, however many workbooks it took
            self._save_c3d(trial, whole)
        return SavedTrial(written, failed[0] if failed else None)

    def save_landmark(self, event: LandmarkCaptured) -> tuple[str, str, Path]:
        """A digitised landmark into the subject workbook's ``landmarks`` sheet (atomically);
        returns the subject, the landmark and the workbook."""
        from mocaplab.processing.formats.books import set_landmark

        subject = check_subject_id(event.subject, where="landmark event")
        path = self.out_dir / subject_workbook(subject)
        set_landmark(path, event.landmark, event.body, np.asarray(event.xyz_mm, dtype=float),
                     subject={"id": subject}, meta=self.meta(), max_mb=self.max_mb)
        log.info("landmark %s of %s saved in %s", event.landmark, subject, path)
        return subject, event.landmark, path

    def _save_sheet(self, trial: OpenTrial, sheet: Trial, meta: dict) -> Path | None:
        """``sheet`` into the subject's series of workbooks, or alone into ``recovered/`` when the
        series cannot take it; None (logged, the frames in the journal) if nothing could be
        written."""
        from mocaplab.processing.formats.books import add_trial, add_trial_to_series

        path = self.out_dir / subject_workbook(trial.subject)
        try:
            return add_trial_to_series(path, sheet, subject={"id": trial.subject}, meta=meta,
                                       max_mb=self.max_mb)
        except MocapError as exc:
            # Never touch a workbook that cannot take the trial whole; never lose the trial.
            alone = self.recovered_path(trial)
            log.error("%s: cannot add trial %r: %s; the trial is saved alone in %s", path,
                      sheet.name, exc, alone)
            try:
                add_trial(alone, sheet, subject={"id": trial.subject}, meta=meta, max_mb=self.max_mb)
                return alone
            except (OSError, MocapError) as err:
                _unsaved(trial, alone, err)
                return None
        except OSError as exc:
            _unsaved(trial, path, exc)
            return None

    def _save_c3d(self, trial: OpenTrial, whole: Trial) -> Path | None:
        """``whole`` as ``OUT/<subject>/<trial>.c3d`` (``recovered/`` if that file exists: a
        recorded trial is never overwritten); None, logged, when it cannot be written."""
        from mocaplab.processing.formats.c3d import write_c3d

        path = self.out_dir / trial.subject / f"{trial.name}.c3d"
        folder = path.parent
        taken = [p for p in folder.iterdir() if p.name.casefold() == path.name.casefold()] \
            if folder.is_dir() else []
        if taken:        # never over a recorded trial, nor beside one of the same name but case
            alone = self.recovered_path(trial, ".c3d")
            log.error("%s exists; trial %s of %s is written to %s", taken[0], trial.name,
                      trial.subject, alone)
            path = alone
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            for note in write_c3d(path, whole, info={"id": trial.subject},
                                  software=f"mocaplab {self.version}".strip()):
                log.warning("%s: %s", path, note)
        except (OSError, ValueError, RuntimeError) as exc:
            log.error("cannot write %s: %s; the trial is in the workbook and the journal %s",
                      path, exc, trial.journal)
            return None
        log.info("saved %s of %s as %s", trial.name, trial.subject, path)
        return path

    def recovered_path(self, trial: OpenTrial, suffix: str = ".xlsx") -> Path:
        """A new file under ``recovered/`` for a trial kept apart (never over an earlier one)."""
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(trial.t_wall_ns / 1e9))
        path = self.out_dir / RECOVERED / f"{trial.subject}-{trial.name}-{stamp}{suffix}"
        n = 1
        while path.exists():
            n += 1
            path = path.with_name(f"{trial.subject}-{trial.name}-{stamp}-{n}{suffix}")
        path.parent.mkdir(exist_ok=True)
        return path

    def _save_kinematics(self, path: Path, subject: str, name: str) -> str | None:
        """The new trial's kinematics into the kinematics workbook beside the subject's, as
        ``mocaplab batch`` computes them (:func:`add_recorded_trial`, the batch's own step, from
        the subject and the sheet as saved); why there are none, one line, if there are none."""
        from mocaplab.processing.batch.trial import add_recorded_trial

        first = self.out_dir / subject_workbook(subject)
        try:
            done = add_recorded_trial(first, name, self.config, version=self.version,
                                      part=path)
        except MocapError as exc:
            reason = str(exc)
        except (ValueError, np.linalg.LinAlgError) as exc:
            reason = f"{path}: sheet {name!r}: cannot compute kinematics ({exc})"
        except OSError as exc:
            reason = (f"cannot write the kinematics of {name} of {subject}: "
                      f"{getattr(exc, 'strerror', None) or exc}")
        else:
            for failure in done.failures:
                log.error("kinematics of %s, trial %s: %s", subject, name, failure)
            return None
        log.error("kinematics of %s, trial %s: %s", subject, name, reason)
        return reason


def _unsaved(trial: OpenTrial, path: Path, exc: Exception) -> None:
    log.error("cannot write %s of %s to %s: %s; its frames are in the journal %s "
              "(mocaplab record --from-journal rebuilds it)", trial.name, trial.subject,
              path, getattr(exc, "strerror", None) or exc, trial.journal)
    return None
