"""The recorder's open trial: the one owner of which trial is recording and of the frames it
takes, opened and ended by the daemon's events. Ending a trial gives the save job for it; the
recorder hands that job to its saver, so this part never writes a file."""

from __future__ import annotations

import logging

from mocaplab.processing.formats.workbook import check_subject_id
from mocaplab.shared.errors import BusError, MocapError
from mocaplab.shared.names import TRIAL_NAME_RULE, is_trial_name

from ...bus.messages import decode_frames, frame_count
from ...bus.rows import FrameRows
from ...bus.schema import AnyEvent, TrialRef, TrialStart, TrialStop
from .capture import OpenTrial, trial_in_journal
from .saving import SaveTrial

log = logging.getLogger(__name__)


class TrialIntake:
    """The trial recording now (``trial``, None between trials), its frames as ``rows`` makes
    them, and how many frame messages could not be read (``bad_frames``)."""

    def __init__(self, rows: FrameRows) -> None:
        self.rows = rows
        self.trial: OpenTrial | None = None
        self.bad_frames = 0

    def open(self, ev: TrialStart) -> OpenTrial:
        """The trial a ``trial_start`` event opens; raises :class:`BusError` for an event whose
        subject, trial name or numbers could not have come from a daemon (a damaged or forged
        journal): such a name never becomes a sheet or a file."""
        subject = check_subject_id(ev.subject, where="trial_start event")
        if not is_trial_name(ev.trial):
            raise BusError(f"trial_start event of {subject}: trial {ev.trial!r} is not a trial "
                           f"name ({TRIAL_NAME_RULE}); its frames are left in the journal")
        if ev.frame_seq is None:                # the schema bounds it; a daemon always sets it
            raise BusError(f"trial_start event of {subject} ({ev.trial!r}) says no frame_seq; "
                           f"its frames are left in the journal")
        return OpenTrial(subject, ev.trial, ev.frame_seq, ev.journal, ev.t_wall_ns,
                         self.rows.width, ev.journal_offset or 0)

    def add(self, trial: OpenTrial, header: dict, parts: list[bytes]) -> None:
        """A frame message's frames that come after ``trial``'s start, into its buffer (an
        unreadable message is counted and logged, never fatal)."""
        try:
            trial.take(*decode_frames(parts, header), self.rows)
        except (BusError, KeyError, TypeError, ValueError) as exc:
            self.bad_frames += 1
            log.error("%s; left out of %s", exc, trial.name)

    def take_frames(self, header: dict, parts: list[bytes]) -> None:
        """A ``frame.`` message (from the bus, or the journal): its frames after the open
        trial's start go into the trial."""
        trial = self.trial
        if trial is not None and header["seq"] + frame_count(header) - 1 > trial.after_seq:
            self.add(trial, header, parts)

    def start(self, ev: TrialStart) -> SaveTrial | None:
        """Open the trial ``ev`` starts; the save job of the one it ends, if one was open (its
        stop never came)."""
        job = None
        if self.trial is not None:
            last = ev.frame_seq if ev.frame_seq is not None else self.trial.buffer.last_seq
            job = self.end(last, f"its trial_stop never reached the recorder; ended at the "
                                 f"start of {ev.trial!r}")
        try:
            self.trial = self.open(ev)
        except MocapError as exc:
            log.error("%s", exc)
            return job
        log.info("recording %s of %s", self.trial.name, self.trial.subject)
        return job

    def stop(self, ev: TrialStop) -> SaveTrial | None:
        """The save job of the trial ``ev`` stops; None if it is not the open one."""
        trial = self.trial
        if trial is None or trial.name != ev.trial or trial.subject != ev.subject:
            log.warning("trial_stop of %s %s, which this recorder has not open", ev.subject,
                        ev.trial)
            return None
        return self.end(ev.frame_seq if ev.frame_seq is not None else trial.buffer.last_seq,
                        ev.reason)

    def end(self, last_seq: int | None = None, reason: str | None = None) -> SaveTrial | None:
        """End the open trial at ``last_seq`` (default: its last frame): its save job, saying
        why it ended when not by its stop; None when no trial is open."""
        trial, self.trial = self.trial, None
        if trial is None:
            return None
        if reason:
            log.warning("%s of %s ends: %s", trial.name, trial.subject, reason)
        return SaveTrial(trial, trial.buffer.last_seq if last_seq is None else last_seq, reason)

    def resume(self, journal: str, current: TrialRef, events: list[AnyEvent]) -> TrialStart | None:
        """Rebuild the daemon's open trial ``current`` from its journal (its start among
        ``events``, every frame after it) as the open trial; the start event found among
        ``events``, whether or not the journal holds it yet."""
        start, opened = trial_in_journal(journal, current, events, self.open, self.add)
        if opened is not None:
            self.trial = opened
            log.info("resumed %s of %s from the journal: %d frames so far", opened.name,
                     opened.subject, len(opened.buffer))
        return start
