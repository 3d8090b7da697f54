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

The parts, each the one owner of its state: :mod:`.intake` the open trial and its frames,
:mod:`.order` which of the daemon's events were handled, :mod:`.finishing` what was saved,
:mod:`.saving` the saver thread and where files go; this module the subscription, the link to
the daemon and the receiving loop that feeds them.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mocaplab.processing.config import LabConfig
from mocaplab.shared.errors import BadMessage, ControlTimeout, MocapError, RequestRefused

from ...bus.client import DaemonClient, Reporter
from ...bus.journal import JournalTail
from ...bus.messages import TOPIC_EVENT, TOPIC_FRAME, TOPIC_STATUS
from ...bus.rows import FrameRows
from ...bus.schema import AnyEvent, LandmarkCaptured, TrialStart, TrialStop, event_of, status_of
from ...bus.sockets import PeerWatch, Received, Subscriber
from .capture import OpenTrial
from .finishing import Finisher, OnLandmark, OnSaved
from .intake import TrialIntake
from .order import EventOrder
from .replay import replay_journal
from .saving import FolderLock, SaveLandmark, Saver, SaveTrial, TrialFiles

log = logging.getLogger(__name__)
DAEMON_SILENT_S = 5.0     # the daemon sends a status every second; this long without one, it is gone
RECEIVE_HWM = 200_000     # bus messages the subscription holds (500 s of frames at 400 Hz)


class Recorder:
    """Pass ``control`` (the daemon's control endpoint) to rebuild, at start, a trial that was
    already recording (from the journal, up to the frames the bus then brings) and to ask the
    daemon for events the bus lost."""

    FIRST_ASK_S = 1.0     # at start, how long the daemon's status is waited for (it may be later)

    def __init__(self, bus: str, out_dir: str | Path, config: LabConfig, *,
                 kinematics: bool = True, version: str = "", context=None,
                 control: str | None = None, on_saved: OnSaved | None = None,
                 on_landmark: OnLandmark | None = None, curve=None, c3d: bool = False) -> None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.lock = FolderLock(out)   # one recorder a folder
        self.curve = curve              # this client's CURVE keys, for a keyed daemon
        self.subscriber = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT, TOPIC_STATUS),
                                     context=context, curve=curve, hwm=RECEIVE_HWM,
                                     decode_frames=False)
        self.intake = TrialIntake(FrameRows(config.marker_names + config.point_names,
                                            config.markers_by_body))
        self.order = EventOrder()
        self.finisher = Finisher(TrialFiles(out, config, version=version, kinematics=kinematics,
                                            c3d=c3d),
                                 self.intake, on_saved=on_saved, on_landmark=on_landmark)
        self.saver = Saver(self.finisher.do)           # its own thread while run() runs
        # the daemon's events this recorder acts on (the others it passes over)
        self._on_event: dict[type, Callable[[Any], SaveTrial | SaveLandmark | None]] = {
            TrialStart: self.intake.start, TrialStop: self.intake.stop,
            LandmarkCaptured: SaveLandmark}
        self.control: DaemonClient | None = None     # set by resume()
        self.reporter = None
        self.watch = PeerWatch("the acquisition daemon", bus)
        self.heard_at: float | None = None   # the last message from the daemon (monotonic s)
        self._control_endpoint = control
        self._resumed = False
        if control:
            self._resumed = self.resume(control, self.FIRST_ASK_S) is not None
            self.reporter = Reporter(self.subscriber.context, control, "recorder", curve=curve)

    @property
    def saved(self) -> list[Path]:
        """The workbooks written so far, in order."""
        return self.finisher.saved

    @property
    def open_trial(self) -> OpenTrial | None:
        return self.intake.trial

    # --- what the daemon says ---------------------------------------------------------------

    def resume(self, control: str, timeout_s: float = 5.0) -> bool | None:
        """Ask the daemon whether a trial is recording and, if so, rebuild it from the journal
        (its start event and every frame after it). Returns whether a trial was resumed, None
        when the daemon did not answer (it is asked again when its first status comes)."""
        if self.control is None:
            self.control = self.finisher.announce_to = DaemonClient(
                self.subscriber.context, control, curve=self.curve)
        try:
            status = self.control.status(timeout_s)
        except (RequestRefused, ControlTimeout, BadMessage) as exc:
            log.warning("no answer from the acquisition daemon at %s yet (%s); the recorder "
                        "waits for it", control, exc)
            return None
        self.order.start_at(status.event_seq)
        self.order.journal = status.journal
        if status.trial is None or not status.journal:
            return False
        try:
            events = self.control.events(0, timeout_s).events
        except (RequestRefused, ControlTimeout, BadMessage) as exc:
            log.error("the daemon's events: %s", exc)
            events = []
        start = self.intake.resume(status.journal, status.trial, events)
        if self.intake.trial is None:
            # its start not on disk yet: taken from the bus instead, so not counted as handled
            if start is not None and start.seq is not None and self.order.seq is not None:
                self.order.start_at(min(self.order.seq, start.seq - 1))
            return False
        return True

    def _catch_up(self, upto: int) -> None:
        """Handle the events up to ``upto`` that the bus lost: asked of the daemon, else read
        from its journal."""
        order = self.order
        if not order.behind(upto):
            return
        after = order.seq if order.seq is not None else 0
        missed = (self.control.events_between(after, upto) if self.control is not None
                  else order.from_journal(after, upto))
        for ev in missed:
            self.take_event(ev)
        order.settle(upto, len(missed))

    # --- receiving --------------------------------------------------------------------------

    def handle(self, msg: Received) -> Path | None:
        """Take one bus message; returns the workbook written when a trial ends (when saving is
        not in the background, i.e. outside :meth:`run`)."""
        if msg.topic == TOPIC_FRAME:
            self.intake.take_frames(msg.header, msg.parts)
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
        """A ``frame.`` message (from the bus, or the journal), for the open trial."""
        self.intake.take_frames(header, parts)

    def _status(self, h: dict) -> None:
        if not self._resumed and self._control_endpoint and self.intake.trial is None:
            # the daemon came after the recorder: a trial it is recording is taken up now
            self._resumed = self.resume(self._control_endpoint) is not None
            if self._resumed:
                return
        try:
            status = status_of(h)
        except BadMessage as exc:
            log.error("%s", exc)
            return
        if self.order.restarted(status):
            self._submit(self.intake.end(reason=(
                f"the acquisition daemon restarted (its journal is now {status.journal}); the "
                f"trial ends with the frames it had")))
        if self.order.seq is None:
            self.order.start_at(status.event_seq)
        else:
            self._catch_up(status.event_seq)

    def take_event(self, ev: AnyEvent) -> Path | None:
        """One of the daemon's events (from the bus, the daemon's ``events``, or the journal),
        each handled once whichever way it came."""
        if not self.order.admit(ev):
            return None
        act = self._on_event.get(type(ev))
        return self._submit(act(ev)) if act is not None else None

    def end_open_trial(self, last_seq: int | None, reason: str) -> Path | None:
        """Save the open trial with its frames up to ``last_seq`` (default: its last), saying
        why it ended."""
        return self._submit(self.intake.end(last_seq, reason))

    def _submit(self, job: SaveTrial | SaveLandmark | None) -> Path | None:
        return self.saver.submit(job) if job is not None else None

    # --- journal and loop -------------------------------------------------------------------

    def replay(self, journal: str | Path) -> tuple[list[Path], JournalTail]:
        """Rebuild every trial of a daemon's journal (:func:`.replay.replay_journal`): the
        workbooks written, and what was passed over in the journal."""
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
            self.end_open_trial(None, "the recorder stopped while the trial was recording")
        finally:
            self.saver.stop()

    def _check_daemon(self) -> None:
        """A trial whose daemon went silent (no message at all, not even the status it sends
        every second) is saved with what it has."""
        if self.intake.trial is None or self.heard_at is None:
            return
        silent = time.monotonic() - self.heard_at
        if silent > DAEMON_SILENT_S:
            self.end_open_trial(None, f"no word from the acquisition daemon for {silent:.0f} s (it "
                                      f"stopped, or the link to it was lost); the trial ends with "
                                      f"the frames it had")

    def close(self) -> None:
        if self.reporter is not None:
            self.reporter.close()
        self.subscriber.close()
        self.lock.release()
