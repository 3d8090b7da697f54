"""The recorder's save jobs carried out (on the saver thread, or at once outside the receiving
loop): a trial that ended, with the frames the bus lost first taken from the daemon's journal,
into its files and announced to the daemon; a digitised landmark into the subject workbook.
The one owner of what the recorder has saved."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from mocaplab.shared.errors import BadMessage, ControlTimeout, RequestRefused

from ...bus.client import DaemonClient
from .capture import OpenTrial, fill_from_journal, whole_trial
from .intake import TrialIntake
from .saving import SaveLandmark, SaveTrial, TrialFiles

log = logging.getLogger(__name__)

# called (subject, trial, frames, workbook, kinematics error) once a whole trial is in
OnSaved = Callable[[str, str, int, Path, "str | None"], None]
OnLandmark = Callable[[str, str, Path], None]        # called (subject, landmark, workbook)

NO_FRAME = "holds no frame; nothing written"         # a trial stopped before its first frame


class Finisher:
    """``saved`` the workbooks written, in order; ``from_journal`` how many frames the bus lost
    were found in the journal. ``announce_to``, when set, is told of each save, and of each trial
    that held no frame (a ``trial_failed`` of 0 frames)."""

    ANNOUNCE_TIMEOUT_S = 2.0   # a save is told to the daemon; a daemon that is gone costs this

    def __init__(self, files: TrialFiles, intake: TrialIntake, *, on_saved: OnSaved | None = None,
                 on_landmark: OnLandmark | None = None) -> None:
        self.files = files
        self.intake = intake            # the frames' layout, and the intake of journal frames
        self.on_saved = on_saved
        self.on_landmark = on_landmark
        self.announce_to: DaemonClient | None = None
        self.saved: list[Path] = []
        self.from_journal = 0

    def do(self, job: SaveTrial | SaveLandmark) -> Path | None:
        """One save job; what it wrote (the trial's first workbook, the landmark's)."""
        if isinstance(job, SaveLandmark):
            subject, landmark, path = self.files.save_landmark(job.event)
            if self.on_landmark is not None:
                self.on_landmark(subject, landmark, path)
            return path
        return self.finish(job.trial, job.last_seq, job.reason)

    def finish(self, trial: OpenTrial, last_seq: int, reason: str | None = None) -> Path | None:
        """Save a trial that ended: its frames up to ``last_seq`` (those the bus lost from the
        journal) into the subject workbook, then its kinematics."""
        self.from_journal += fill_from_journal(trial, last_seq, self.intake.add)
        rows = self.intake.rows
        whole = whole_trial(trial, last_seq, rows.names, len(self.files.config.marker_names))
        if whole is None:
            log.error("%s of %s %s", trial.name, trial.subject, NO_FRAME)
            self._announce(trial, 0, NO_FRAME)
            return None
        saved = self.files.save_trial(trial, whole, reason)
        written = saved.workbooks
        for path in written:
            self.saved.append(path)
            log.info("saved %s of %s in %s (%d frames from the journal so far)", trial.name,
                     trial.subject, path, self.from_journal)
        if written:
            self._announce(trial, len(whole.frame), saved.kinematics_error)
        if written and self.on_saved is not None:
            self.on_saved(trial.subject, trial.name, len(whole.frame), written[0],
                          saved.kinematics_error)
        return written[0] if written else None

    def _announce(self, trial: OpenTrial, frames: int, error: str | None) -> None:
        """Said on the bus: trial_saved, or trial_failed with why it has no kinematics (or, no
        frame, why nothing was written)."""
        if self.announce_to is None:
            return
        try:
            self.announce_to.saved(trial.subject, trial.name, frames, error,
                                   timeout_s=self.ANNOUNCE_TIMEOUT_S)
        except (RequestRefused, ControlTimeout, BadMessage) as exc:
            log.error("the save of %s of %s not announced: %s", trial.name, trial.subject, exc)
