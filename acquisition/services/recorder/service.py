"""The recorder: trials from the bus into subject workbooks, every frame the tracker delivered.

Receiving and saving are apart. The receiving loop (:meth:`Recorder.run`) only turns each frame
message of an open trial into one row of that trial's arrays (float64 chunks, nothing per frame
but the numbers); a trial that ends goes to the saver thread, so frames keep arriving while an
earlier trial is written, and the subscription never overflows behind a save.

A trial holds the frames published between its start and stop events (the events name the last
frame sequence number before each, the daemon's journal and the offset in it where they stand).
Frames the bus lost are read from the journal from that offset, so the sheet holds every frame
the daemon received. Boundaries never rest on one PUB message: events carry their own sequence
numbers and ``status`` (once a second) the last one, so a lost ``trial_start`` or ``trial_stop``
is noticed at the next event or status and asked of the daemon (``events``), or read from the
journal when there is no control socket. A trial whose daemon goes silent (no message for
:data:`DAEMON_SILENT_S`), restarts (a new journal) or whose recorder stops is saved with what it
has, and the reason goes into the workbook's ``meta`` (``stop_reason_<trial>``) and the log.

Saving adds the trial to ``<subject>.xlsx`` and its kinematics to ``<subject>_kinematics.xlsx``
without rewriting earlier trials (:mod:`.saving`), so a save costs the same at trial 30
as at trial 1. A workbook that cannot take the trial (unreadable, a name it already holds, the
size limit) is never touched: the trial goes alone into ``recovered/``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mocaplab.processing.config import LabConfig
from mocaplab.processing.formats.workbook import check_subject_id
from mocaplab.shared.errors import MocapError
from mocaplab.shared.names import TRIAL_NAME_RULE, is_trial_name

from ...bus.client import ControlTimeout, DaemonClient, Reporter, RequestRefused
from ...bus.journal import JournalTail, journal_event, read_messages
from ...bus.messages import (
    TOPIC_EVENT,
    TOPIC_FRAME,
    TOPIC_STATUS,
    BusError,
    decode_frames,
    frame_count,
)
from ...bus.rows import FrameRows
from ...bus.schema import (
    AnyEvent,
    BadMessage,
    LandmarkCaptured,
    TrialStart,
    TrialStop,
    event_of,
    status_of,
)
from ...bus.sockets import PeerWatch, Received, Subscriber
from .capture import OpenTrial, fill_from_journal, trial_in_journal, whole_trial
from .saving import FolderLock, SaveLandmark, Saver, SaveTrial, TrialFiles

log = logging.getLogger(__name__)
DAEMON_SILENT_S = 5.0     # the daemon sends a status every second; this long without one, it is gone
RECEIVE_HWM = 200_000     # bus messages the subscription holds (500 s of frames at 400 Hz)


class Recorder:
    """Pass ``control`` (the daemon's control endpoint) to rebuild, at start, a trial that was
    already recording (from the journal, up to the frames the bus then brings) and to ask the
    daemon for events the bus lost."""

    def __init__(self, bus: str, out_dir: str | Path, config: LabConfig, *,
                 kinematics: bool = True, version: str = "", context=None,
                 control: str | None = None, on_saved=None, on_landmark=None,
                 curve=None, c3d: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.journal_damage = JournalTail()   # what replay() passed over in a damaged journal
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.lock = FolderLock(self.out_dir)   # one recorder a folder
        self.config = config
        self.curve = curve              # this client's CURVE keys, for a keyed daemon
        self.rows = FrameRows(config.marker_names + config.point_names, config.markers_by_body)
        self.subscriber = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT, TOPIC_STATUS),
                                     context=context, curve=curve, hwm=RECEIVE_HWM,
                                     decode_frames=False)
        self.control: DaemonClient | None = None     # set by resume()
        self.trial: OpenTrial | None = None
        self.saved: list[Path] = []
        self.on_saved = on_saved       # called (subject, trial, frames, path, kinematics error)
        self.on_landmark = on_landmark  # called (subject, landmark, path) once a landmark is saved
        self.from_journal = 0
        self.bad_frames = 0
        self.event_seq: int | None = None   # the last event handled
        self.event_offset = 0               # its place in the journal
        self.daemon_journal: str | None = None
        self.heard_at: float | None = None   # the last message from the daemon (monotonic s)
        self.files = TrialFiles(self.out_dir, config, version=version, kinematics=kinematics, c3d=c3d)
        self.saver = Saver(self._save)           # its own thread while run() runs
        # the daemon's events this recorder acts on (the others it passes over)
        self._on_event: dict[type, Callable[[Any], Path | None]] = {
            TrialStart: self._trial_start, TrialStop: self._trial_stop,
            LandmarkCaptured: self._landmark}
        self.reporter = None
        self.watch = PeerWatch("the acquisition daemon", bus)
        self._control_endpoint = control
        self._resumed = False
        if control:
            self._resumed = self.resume(control, self.FIRST_ASK_S) is not None
            self.reporter = Reporter(self.subscriber.context, control, "recorder", curve=curve)

    # --- what the daemon says ---------------------------------------------------------------

    FIRST_ASK_S = 1.0     # at start, how long the daemon's status is waited for (it may be later)

    def resume(self, control: str, timeout_s: float = 5.0) -> bool | None:
        """Ask the daemon whether a trial is recording and, if so, rebuild it from the journal
        (its start event and every frame after it). Returns whether a trial was resumed, None
        when the daemon did not answer (it is asked again when its first status comes)."""
        if self.control is None:
            self.control = DaemonClient(self.subscriber.context, control, curve=self.curve)
        try:
            status = self.control.status(timeout_s)
        except (RequestRefused, ControlTimeout, BadMessage) as exc:
            log.warning("no answer from the acquisition daemon at %s yet (%s); the recorder "
                        "waits for it", control, exc)
            return None
        self.event_seq = status.event_seq
        self.daemon_journal = status.journal
        if status.trial is None or not status.journal:
            return False
        try:
            events = self.control.events(0, timeout_s).events
        except (RequestRefused, ControlTimeout, BadMessage) as exc:
            log.error("the daemon's events: %s", exc)
            events = []
        start, opened = trial_in_journal(status.journal, status.trial, events, self._open,
                                         self._add_frame)
        if opened is None:
            # its start not on disk yet: taken from the bus instead, so not counted as handled
            if start is not None and start.seq is not None and self.event_seq is not None:
                self.event_seq = min(self.event_seq, start.seq - 1)
            return False
        self.trial = opened
        log.info("resumed %s of %s from the journal: %d frames so far", opened.name,
                 opened.subject, len(opened.buffer))
        return True

    def _fetch_events(self, after: int, upto: int) -> list[AnyEvent]:
        """The events numbered ``after + 1`` to ``upto``: asked of the daemon, else read from
        the journal from the last event's place."""
        if self.control is not None:
            return self.control.events_between(after, upto)
        found: list[AnyEvent] = []
        if self.daemon_journal:
            try:
                for parts, h in read_messages(self.daemon_journal, start=self.event_offset):
                    if parts[0] == TOPIC_EVENT and after < h["seq"] <= upto:
                        ev = event_of(h)
                        if ev is not None:
                            found.append(ev)
            except (OSError, ValueError, MocapError) as exc:
                log.error("cannot read the journal %s: %s", self.daemon_journal, exc)
        return found

    def _catch_up(self, upto: int) -> None:
        """Handle the events up to ``upto`` that the bus lost."""
        if self.event_seq is None or upto <= self.event_seq:
            return
        missed = self._fetch_events(self.event_seq, upto)
        for ev in missed:
            self.take_event(ev)
        if self.event_seq < upto:
            log.error("events %d to %d were lost on the bus and cannot be had from the daemon "
                      "or its journal", self.event_seq + 1, upto)
            self.event_seq = upto
        elif missed:
            log.warning("%d event(s) lost on the bus were taken from the daemon", len(missed))

    # --- receiving --------------------------------------------------------------------------

    def _open(self, ev: TrialStart) -> OpenTrial:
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

    def _add_frame(self, trial: OpenTrial, h: dict, parts: list[bytes]) -> None:
        """A frame message's frames that come after the trial's start, into its buffer."""
        try:
            trial.take(*decode_frames(parts, h), self.rows)
        except (BusError, KeyError, TypeError, ValueError) as exc:
            self.bad_frames += 1
            log.error("%s; left out of %s", exc, trial.name)

    def handle(self, msg: Received) -> Path | None:
        """Take one bus message; returns the workbook written when a trial ends (when saving is
        not in the background, i.e. outside :meth:`run`)."""
        if msg.topic == TOPIC_FRAME:
            self.take_frames(msg.header, msg.parts)
            return None
        if msg.topic == TOPIC_STATUS:
            self._status(msg.header)
            return None
        before = len(self.saved)
        self._catch_up(msg.seq - 1)
        try:
            ev = event_of(msg.header)
        except BadMessage as exc:
            log.error("%s", exc)
            return None
        path = self.take_event(ev) if ev is not None else None
        return path if path is not None or len(self.saved) == before else self.saved[-1]

    def take_frames(self, header: dict, parts: list[bytes]) -> None:
        """A ``frame.`` message (from the bus, or the journal): its frames after the open
        trial's start go into the trial."""
        trial = self.trial
        if trial is not None and header["seq"] + frame_count(header) - 1 > trial.after_seq:
            self._add_frame(trial, header, parts)

    def _status(self, h: dict) -> None:
        if not self._resumed and self._control_endpoint and self.trial is None:
            # the daemon came after the recorder: a trial it is recording is taken up now
            self._resumed = self.resume(self._control_endpoint) is not None
            if self._resumed:
                return
        try:
            status = status_of(h)
        except BadMessage as exc:
            log.error("%s", exc)
            return
        journal = status.journal
        if self.daemon_journal and journal != self.daemon_journal:
            if self.trial is not None:
                self._end(self.trial, self.trial.buffer.last_seq,
                          f"the acquisition daemon restarted (its journal is now {journal}); "
                          f"the trial ends with the frames it had")
            self.event_seq = None                    # a new daemon counts afresh
        self.daemon_journal = journal
        if self.event_seq is None:
            self.event_seq = status.event_seq
        else:
            self._catch_up(status.event_seq)

    def take_event(self, ev: AnyEvent) -> Path | None:
        """One of the daemon's events (from the bus, the daemon's ``events``, or the journal),
        each handled once whichever way it came."""
        if ev.seq is not None:
            if self.event_seq is not None and ev.seq <= self.event_seq:
                return None                          # handled already (asked for, then came)
            self.event_seq = ev.seq
        if ev.journal_offset is not None:
            self.event_offset = ev.journal_offset
        handler = self._on_event.get(type(ev))
        return handler(ev) if handler is not None else None

    def _trial_start(self, ev: TrialStart) -> Path | None:
        out = None
        if self.trial is not None:
            last = ev.frame_seq if ev.frame_seq is not None else self.trial.buffer.last_seq
            out = self._end(self.trial, last,
                            f"its trial_stop never reached the recorder; ended at the start "
                            f"of {ev.trial!r}")
        try:
            self.trial = self._open(ev)
        except MocapError as exc:
            log.error("%s", exc)
            return out
        log.info("recording %s of %s", self.trial.name, self.trial.subject)
        return out

    def _trial_stop(self, ev: TrialStop) -> Path | None:
        if self.trial is None or self.trial.name != ev.trial or self.trial.subject != ev.subject:
            log.warning("trial_stop of %s %s, which this recorder has not open", ev.subject,
                        ev.trial)
            return None
        trial, self.trial = self.trial, None
        last = ev.frame_seq if ev.frame_seq is not None else trial.buffer.last_seq
        return self._end(trial, last, ev.reason)

    def _landmark(self, ev: LandmarkCaptured) -> Path | None:
        return self.saver.submit(SaveLandmark(ev))

    def end_open_trial(self, last_seq: int, reason: str) -> Path | None:
        """Save the open trial with its frames up to ``last_seq``, saying why it ended."""
        return self._end(self.trial, last_seq, reason) if self.trial is not None else None

    def _end(self, trial: OpenTrial, last_seq: int, reason: str | None) -> Path | None:
        if self.trial is trial:
            self.trial = None
        if reason:
            log.warning("%s of %s ends: %s", trial.name, trial.subject, reason)
        return self.saver.submit(SaveTrial(trial, last_seq, reason))

    # --- saving -----------------------------------------------------------------------------

    ANNOUNCE_TIMEOUT_S = 2.0   # a save is told to the daemon; a daemon that is gone costs this

    def finish(self, trial: OpenTrial, last_seq: int, reason: str | None = None) -> Path | None:
        """Save a trial that ended: its frames up to ``last_seq`` (those the bus lost from the
        journal) into the subject workbook, then its kinematics (run by the saver thread)."""
        self.from_journal += fill_from_journal(trial, last_seq, self._add_frame)
        whole = whole_trial(trial, last_seq, self.rows.names, len(self.config.marker_names))
        if whole is None:
            log.error("%s of %s has no frame; nothing written", trial.name, trial.subject)
            return None
        saved = self.files.save_trial(trial, whole, reason)
        written = saved.workbooks
        for path in written:
            self.saved.append(path)
            log.info("saved %s of %s in %s (%d frames from the journal so far)", trial.name,
                     trial.subject, path, self.from_journal)
        if written and self.control is not None:
            # announced on the bus: trial_saved, or trial_failed with why it has no kinematics
            try:
                self.control.saved(trial.subject, trial.name, len(whole.frame),
                                   saved.kinematics_error, timeout_s=self.ANNOUNCE_TIMEOUT_S)
            except (RequestRefused, ControlTimeout, BadMessage) as exc:
                log.error("the save of %s of %s not announced: %s", trial.name, trial.subject,
                          exc)
        if written and self.on_saved is not None:   # once the whole trial is in
            self.on_saved(trial.subject, trial.name, len(whole.frame), written[0],
                          saved.kinematics_error)
        return written[0] if written else None

    def _save(self, job: SaveTrial | SaveLandmark) -> Path | None:
        """One save job, on the saver thread (or at once outside :meth:`run`)."""
        if isinstance(job, SaveLandmark):
            subject, landmark, path = self.files.save_landmark(job.event)
            if self.on_landmark is not None:
                self.on_landmark(subject, landmark, path)
            return path
        return self.finish(job.trial, job.last_seq, job.reason)

    # --- journal and loop -------------------------------------------------------------------

    def replay(self, journal: str | Path) -> list[Path]:
        """Rebuild every trial of a daemon's journal (:func:`replay_journal`)."""
        return replay_journal(self, journal)

    def run(self, stop: threading.Event) -> None:
        """Receive until ``stop``; trials are saved by a thread of their own meanwhile. On the
        way out, a trial still open is saved with what it has, and every save is finished."""
        self.saver.start()
        try:
            while not stop.is_set():
                msg = None
                try:
                    msg = self.subscriber.receive(timeout_s=0.1)
                except (MocapError, ValueError) as exc:
                    log.error("a bus message the recorder cannot read: %s", exc)
                if msg is None:
                    self.watch.tick()
                else:
                    self.heard_at = time.monotonic()
                    self.watch.heard()
                    try:
                        self.handle(msg)
                    except (MocapError, OSError, KeyError, TypeError, ValueError) as exc:
                        log.error("%s", exc)       # never lose the recorder itself
                self._check_daemon()
                if self.reporter is not None:
                    self.reporter.tick(self.subscriber)
            if self.trial is not None:
                self._end(self.trial, self.trial.buffer.last_seq,
                          "the recorder stopped while the trial was recording")
        finally:
            self.saver.stop()

    def _check_daemon(self) -> None:
        """A trial whose daemon went silent (no message at all, not even the status it sends
        every second) is saved with what it has."""
        if self.trial is None or self.heard_at is None:
            return
        silent = time.monotonic() - self.heard_at
        if silent > DAEMON_SILENT_S:
            self._end(self.trial, self.trial.buffer.last_seq,
                      f"no word from the acquisition daemon for {silent:.0f} s (it stopped, or "
                      f"the link to it was lost); the trial ends with the frames it had")

    def close(self) -> None:
        if self.reporter is not None:
            self.reporter.close()
        self.subscriber.close()
        self.lock.release()


def replay_journal(rec: Recorder, journal: str | Path) -> list[Path]:
    """Rebuild every trial of a daemon's journal (after a lost recorder or a disk that was
    full): each is written as when it was recorded. A trial the journal ends inside (the
    daemon died) is saved with the frames it has."""
    before = len(rec.saved)
    last_seq = 0
    tail = rec.journal_damage = JournalTail()
    reported = 0                 # skipped ranges already reported
    for parts, header in read_messages(journal, tail):
        seq = header["seq"]
        if parts[0] == TOPIC_FRAME:
            if reported < len(tail.skipped):     # damage since the last frame
                log.error("%s: damaged, passed over %s: %d frame(s) lost (frames %d to %d "
                          "of the bus sequence)", journal, tail.describe(reported),
                          seq - last_seq - 1, last_seq + 1, seq - 1)
                reported = len(tail.skipped)
            last_seq = seq + frame_count(header) - 1
        if parts[0] == TOPIC_EVENT:
            ev = journal_event(journal, header)
            if ev is not None:
                rec.take_event(ev)
        elif parts[0] == TOPIC_FRAME:
            rec.take_frames(header, parts)
    if reported < len(tail.skipped):
        log.error("%s: damaged, passed over %s after the last frame", journal,
                  tail.describe(reported))
    if tail.bytes_left:
        log.warning("%s: the last %d bytes were left (%s): the torn tail of a crash",
                    journal, tail.bytes_left, tail.reason)
    if rec.trial is not None:
        trial = rec.trial
        log.warning("the journal ends inside %s of %s; saving the %d frames it has",
                    trial.name, trial.subject, len(trial.buffer))
        rec.end_open_trial(last_seq, "the journal ends inside the trial (the daemon stopped "
                                     "without closing it)")
    return [p for p in rec.saved[before:] if p.suffix == ".xlsx"]

