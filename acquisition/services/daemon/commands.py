"""The daemon's control commands: a table from each request type (:mod:`..bus.schema`) to the
handler that answers it.

The handlers see what they need and nothing more: the trial book (what is recording), the
event stream (to post events and page through those published), the status source, the
subject workbooks and the session's landmarks, the subscribers' reports, the frames of the last
seconds, the lab, and the daemon's settings for the disk guard. They never see the daemon.

A handler returns its reply, or, for work that takes time (a landmark's capture waits for the
pointer's still window), a job: the job runs on a worker thread of its own and its reply is
sent when it is done, so the control socket keeps answering everyone else meanwhile.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mocaplab.shared.errors import RequestError

from ...bus import schema
from ...bus.schema import (
    ControlReply,
    Digitize,
    Digitized,
    Done,
    Events,
    LandmarkCaptured,
    NextTrial,
    Report,
    Request,
    Saved,
    SessionRequest,
    SessionState,
    SessionTrial,
    Shutdown,
    StartTrial,
    Status,
    StatusRequest,
    Stopping,
    StopTrial,
    TrialFailed,
    TrialSaved,
    TrialStart,
    TrialStarted,
    TrialStop,
    TrialStopped,
)
from .eventstream import EventStream
from .landmarks import (
    SessionLandmarks,
    SubjectBooks,
    capture_at_rest,
    carrier_of,
    check_plausible,
)
from .subscribers import SubscriberReports
from .trials import DISK, ActiveTrial, TrialBook

log = logging.getLogger(__name__)

Job = Callable[[], ControlReply]             # the slow part of a request, run off the control thread


def stop_event(trial: ActiveTrial, reason: str | None = None, *,
               at_frame: int | None = None) -> TrialStop:
    """The ``trial_stop`` event of ``trial`` (with why it ended, if not by a stop request; with
    the frame it ends at, for a stop at a frame already past)."""
    return TrialStop(subject=trial.subject, trial=trial.name, t_wall_ns=time.time_ns(),
                     reason=reason, at_frame=at_frame)


@dataclass(frozen=True)
class Parts:
    """What the command handlers work with: each piece has its own owner and lock."""

    trials: TrialBook
    events: EventStream
    status: Callable[[], Status]
    books: SubjectBooks
    landmarks: SessionLandmarks
    reports: SubscriberReports
    recent: Any                    # the frames of the last seconds (``since(t_ns)``)
    config: Any                    # the lab
    settings: Any                  # journal_dir and min_free_mb, as they are when asked
    stopping: threading.Event


class Commands:
    """The control commands of one daemon."""

    STOP_REPLY_S = 5.0      # how long stop_trial waits for its event to be published
    FRESH_S = 1.0           # a trial starts only if a frame went out this recently (or two
    #                         frame periods, for a tracker slower than 2 Hz)

    def __init__(self, parts: Parts) -> None:
        self.p = parts
        self.table: dict[type[Request], Callable[[Any], ControlReply | Job]] = {
            StatusRequest: self.status, StartTrial: self.start_trial, StopTrial: self.stop_trial,
            Digitize: self.digitize, Shutdown: self.shutdown, Report: self.report,
            Events: self.events, Saved: self.saved, SessionRequest: self.session,
            NextTrial: self.next_trial,
        }
        assert set(self.table) == set(schema.REQUEST_TYPES), "every request has its handler"
        self._capturing = threading.Lock()   # one landmark capture at a time

    def answer(self, parts: list[bytes], later: Callable[[bytes], None]) -> bytes | None:
        """The reply to a request's message parts; None when a job answers it later through
        ``later``. Every request gets exactly one reply: a refusal names what was wrong, and an
        unexpected error is logged and refused, never fatal."""
        try:
            if len(parts) != 1:
                raise RequestError(f"a request is one message part, not {len(parts)}")
            req = schema.decode_request(parts[0])
            result = self.table[type(req)](req)
        except RequestError as exc:
            return schema.encode_refusal(str(exc))
        except Exception as exc:                   # noqa: BLE001 - never fatal
            log.exception("control request failed")
            return _internal(exc)
        if isinstance(result, ControlReply):
            return schema.encode_reply(result)
        threading.Thread(target=self._run, args=(result, later), name="daemon-job",
                         daemon=True).start()
        return None

    @staticmethod
    def _run(job: Job, later: Callable[[bytes], None]) -> None:
        try:
            answer = schema.encode_reply(job())
        except RequestError as exc:
            answer = schema.encode_refusal(str(exc))
        except Exception as exc:                   # noqa: BLE001 - never fatal
            log.exception("control job failed")
            answer = _internal(exc)
        later(answer)

    # --- the handlers -------------------------------------------------------------------------

    def status(self, req: StatusRequest) -> Status:
        return self.p.status()

    def start_trial(self, req: StartTrial) -> TrialStarted:
        return self._start(req.subject, req.trial)

    def _start(self, subject: str, name: str) -> TrialStarted:
        p = self.p
        status = p.status()
        link = status.link
        if link != "up":
            raise RequestError(f"the tracker link is {link}: a trial starts once it is tracking "
                               f"(mocaplab status says link up)")
        silent = p.recent.silent_for()
        rate = status.rate_hz
        fresh = max(self.FRESH_S, 2.0 / rate) if rate else self.FRESH_S   # two frames at least
        if silent is None or silent > fresh:
            # the link is called down only after the tracker's timeout (5 s): a trial started
            # in that silence would begin with a gap of seconds
            raise RequestError(f"no frame has come from the tracker in the last {fresh:g} s: "
                               f"a trial starts while frames come")
        self._check_disk()
        p.books.check_not_recorded(subject, name)
        trial = p.trials.start(subject, name, wall_ns=time.time_ns())
        marks = p.landmarks.use(trial.subject)
        p.events.post(TrialStart(subject=trial.subject, trial=trial.name,
                                 t_wall_ns=trial.started_wall_ns))
        needed = set(p.config.virtual_markers) if p.config is not None else set()
        return TrialStarted(subject=trial.subject, trial=trial.name, landmarks=sorted(marks),
                            missing=sorted(needed - set(marks)))

    def stop_trial(self, req: StopTrial) -> TrialStopped:
        p = self.p
        if req.at_frame is not None:
            trial, scheduled = p.trials.stop_at(req.at_frame, p.status().last_frame)
            if scheduled:
                return TrialStopped(subject=trial.subject, trial=trial.name, scheduled=True,
                                    at_frame=req.at_frame)
        else:
            trial = p.trials.stop()
        emitted = p.events.post(stop_event(trial, at_frame=req.at_frame),
                                wait_s=self.STOP_REPLY_S)
        first = last = None
        if isinstance(emitted, TrialStop):
            first, last = emitted.first_frame, emitted.last_frame
        return TrialStopped(subject=trial.subject, trial=trial.name, first_frame=first,
                            last_frame=last)

    def shutdown(self, req: Shutdown) -> Stopping:
        self.p.stopping.set()
        return Stopping()

    def events(self, req: Events) -> schema.EventsPage:
        return self.p.events.page(req.after)

    def report(self, req: Report) -> Done:
        self.p.reports.record(req)
        return Done()

    def _check_disk(self) -> None:
        """Refuse new trials while the journal's disk has less than ``min_free_mb`` free."""
        s = self.p.settings
        free_mb = shutil.disk_usage(s.journal_dir).free / 1e6
        if free_mb < s.min_free_mb:
            self.p.trials.refuse(DISK, f"only {free_mb:.0f} MB free for the journal in "
                                       f"{s.journal_dir} (needs {s.min_free_mb:g} MB)")
        else:
            self.p.trials.allow(DISK)

    def saved(self, req: Saved) -> Done:
        """A recorder saved a trial: told to every subscriber as a ``trial_saved`` event, or,
        when the recorder says why its kinematics could not be computed (``kinematics_error``),
        as a ``trial_failed`` event with that ``reason`` (its frames are saved all the same)."""
        if req.kinematics_error is None:
            self.p.events.post(TrialSaved(subject=req.subject, trial=req.trial,
                                          frames=req.frames))
        else:
            self.p.events.post(TrialFailed(subject=req.subject, trial=req.trial,
                                           frames=req.frames, reason=req.kinematics_error))
        return Done()

    def _done(self, subject: str) -> set[str]:
        """The subject's trials recorded so far: in its workbooks, or in this daemon's run."""
        return self.p.trials.done_names(subject) | self.p.books.recorded(subject)

    def _protocol(self) -> tuple[str, ...]:
        config = self.p.config
        return config.session.names(config.anthropometry.static_trial)

    def session(self, req: SessionRequest) -> SessionState:
        """The session protocol of a subject: each trial, done or not, and the next."""
        done = self._done(req.subject)
        protocol = self._protocol()
        return SessionState(subject=req.subject, lab=self.p.config.name,
                            trials=[SessionTrial(n, n in done) for n in protocol],
                            next=next((n for n in protocol if n not in done), None))

    def next_trial(self, req: NextTrial) -> TrialStarted:
        """Start the subject's next trial: the protocol's first not done, or with ``type`` the
        next number of that trial type; nobody types a trial name."""
        subject, kind = req.subject, req.type
        done = self._done(subject)
        if kind is None:
            protocol = self._protocol()
            if not protocol:
                raise RequestError(f"lab {self.p.config.name!r} lists no session protocol "
                                   f"([session] trials); name the trial (start_trial) or give a "
                                   f"type")
            name = next((n for n in protocol if n not in done), None)
            if name is None:
                raise RequestError(f"the protocol of {subject} is complete ({', '.join(protocol)} "
                                   f"recorded); give a type for another trial")
        else:
            static = self.p.config.anthropometry.static_trial
            numbered = (f"{kind}{k:02d}" for k in range(1, 100))
            candidates = ([kind] if kind == static else []) + list(numbered)
            name = next((n for n in candidates if n not in done), None)
            if name is None:
                raise RequestError(f"{subject} has every {kind} trial from 01 to 99")
        return self._start(subject, name)

    def digitize(self, req: Digitize) -> Job:
        """Capture a landmark: the pointer's tip in its carrying body's frame, averaged over the
        still window (docs/live.md); the capture itself is a job."""
        p = self.p
        subject, landmark = req.subject, req.landmark
        carrier = carrier_of(p.config, landmark)
        current = p.trials.current
        if current is not None and current.subject != subject:
            raise RequestError(f"trial {current.name!r} of {current.subject} is recording; "
                               f"digitise {subject}'s landmarks after it stops")
        if not self._capturing.acquire(blocking=False):
            raise RequestError("a landmark capture is in progress; digitise one at a time")

        def job() -> Digitized:
            try:
                pointer = p.config.pointer
                got = capture_at_rest(p.recent.since, time.monotonic_ns(), p.stopping, pointer,
                                      landmark, carrier)
                check_plausible(got, p.landmarks.of(subject), pointer)
                p.landmarks.add(subject, got)
                p.events.post(LandmarkCaptured(
                    subject=subject, landmark=landmark, body=carrier, xyz_mm=list(got.xyz_mm),
                    frames=got.frames, spread_mm=got.spread_mm))
                return Digitized(landmark=landmark, body=carrier, xyz_mm=list(got.xyz_mm),
                                 frames=got.frames, spread_mm=got.spread_mm)
            finally:
                self._capturing.release()

        return job


def _internal(exc: BaseException) -> bytes:
    return schema.encode_refusal(f"internal error ({type(exc).__name__}); the daemon goes on, see its "
                          f"log")
