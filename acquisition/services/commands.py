"""The daemon's control commands: a table from each command to the handler that checks its own
request and answers it (the protocol is described in :mod:`..bus.control`).

A handler returns the reply's bytes, or, for work that takes time (a landmark's capture waits for
the pointer's still window), a job: the job runs on a worker thread of its own and its reply is
sent when it is done, so the control socket keeps answering everyone else meanwhile.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from mocaplab.common import is_trial_type

from ..bus.control import (
    COMMANDS,
    RequestError,
    check_frame_number,
    check_report,
    check_sequence_number,
    check_subject,
    check_trial,
    parse_request,
    rejection,
    reply,
    start_trial,
    stop_trial,
)
from ..bus.messages import TOPIC_EVENT
from .landmarks import capture, carrier_of, check_plausible

if TYPE_CHECKING:
    from .daemon import Daemon

log = logging.getLogger(__name__)

Job = Callable[[], bytes]             # the slow part of a request, run off the control thread
Handler = Callable[[dict], "bytes | Job"]


def stop_payload(trial, reason: str | None = None) -> dict:
    """The ``trial_stop`` event of ``trial`` (with why it ended, if not by a stop request)."""
    payload = {"event": "trial_stop", "subject": trial.subject, "trial": trial.name,
               "t_wall_ns": time.time_ns()}
    if reason:
        payload["reason"] = reason
    return payload


class Commands:
    """The control commands of one daemon."""

    STOP_REPLY_S = 5.0      # how long stop_trial waits for its event to be published
    EVENTS_PER_REPLY = 1_000
    MAX_REPORTERS = 256

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.table: dict[str, Handler] = {
            "status": self.status, "start_trial": self.start_trial, "stop_trial": self.stop_trial,
            "digitize": self.digitize, "shutdown": self.shutdown, "report": self.report,
            "events": self.events, "saved": self.saved, "session": self.session,
            "next_trial": self.next_trial,
        }
        assert tuple(self.table) == COMMANDS, "every command of the protocol has its handler"
        self._capturing = threading.Lock()   # one landmark capture at a time

    def answer(self, parts: list[bytes], later: Callable[[bytes], None]) -> bytes | None:
        """The reply to a request's message parts; None when a job answers it later through
        ``later``. Every request gets exactly one reply: a refusal names what was wrong, and an
        unexpected error is logged and refused, never fatal."""
        try:
            if len(parts) != 1:
                raise RequestError(f"a request is one message part, not {len(parts)}")
            req = parse_request(parts[0])
            result = self.table[req["cmd"]](req)
        except RequestError as exc:
            return rejection(str(exc))
        except Exception as exc:                   # noqa: BLE001 - never fatal
            log.exception("control request failed")
            return _internal(exc)
        if isinstance(result, bytes):
            return result
        threading.Thread(target=self._run, args=(result, later), name="daemon-job",
                         daemon=True).start()
        return None

    @staticmethod
    def _run(job: Job, later: Callable[[bytes], None]) -> None:
        try:
            answer = job()
        except RequestError as exc:
            answer = rejection(str(exc))
        except Exception as exc:                   # noqa: BLE001 - never fatal
            log.exception("control job failed")
            answer = _internal(exc)
        later(answer)

    def state(self) -> dict:
        """What ``status`` answers, and the stream publishes every period."""
        d = self.daemon
        st = d.tracker.stats
        trial = d.trials.current
        return {
            "link": self._link(),
            "rate_hz": d.tracker.rate_hz, "frames": d.counters["frames"],
            "last_frame": d.last_frame, "skipped": st.skipped, "repeated": st.repeated,
            "crc_errors": st.crc_errors, "timeouts": st.timeouts, "reconnects": st.reconnects,
            "dropped": {"publisher": d.publisher.dropped if d.publisher else 0,
                        "subscribers": self._dropped_by_class()},
            "journal": str(d.journal_path), "refusing": d.trials.refusing,
            "event_seq": d.publisher.seq[TOPIC_EVENT] if d.publisher else 0,
            "trial": None if trial is None else {"subject": trial.subject, "trial": trial.name},
            "landmarks": d.landmarks.carried(),
        }


    def _link(self) -> str:
        """The tracker link as status says it: up, connecting, waiting (for a tracker that was
        not there at start), down or recovering."""
        d = self.daemon
        return "recovering" if d.tracker.recovering else d.link

    def _dropped_by_class(self) -> dict[str, dict[str, int]]:
        """Per subscriber class: how many report, and the messages they received and lost."""
        out: dict[str, dict[str, int]] = {}
        for (klass, _), (received, lost) in list(self.daemon.reports.items()):
            c = out.setdefault(klass, {"subscribers": 0, "received": 0, "lost": 0})
            c["subscribers"] += 1
            c["received"] += received
            c["lost"] += lost
        return out

    # --- the handlers -------------------------------------------------------------------------

    def status(self, req: dict) -> bytes:
        return reply(**self.state())

    def start_trial(self, req: dict) -> bytes:
        return self._start(req.get("subject"), req.get("trial"))

    def _start(self, subject: object, name: object) -> bytes:
        d = self.daemon
        link = self._link()
        if link != "up":
            raise RequestError(f"the tracker link is {link}: a trial starts once it is tracking "
                               f"(mocaplab status says link up)")
        self._check_disk()
        subject, name = check_subject(subject), check_trial(name)
        d.books.check_not_recorded(subject, name)
        with d.trial_lock:
            trial = start_trial(d.trials, {"subject": subject, "trial": name},
                                wall_ns=time.time_ns())
            d.stop_at = None
        marks = d.landmarks.use(trial.subject)
        d.post({"event": "trial_start", "subject": trial.subject, "trial": trial.name,
                "t_wall_ns": trial.started_wall_ns})
        return reply(subject=trial.subject, trial=trial.name, landmarks=sorted(marks))

    def stop_trial(self, req: dict) -> bytes:
        d = self.daemon
        at = check_frame_number(req["at_frame"], "at_frame") if "at_frame" in req else None
        with d.trial_lock:
            current = d.trials.current
            if current is None:
                raise RequestError("no trial is recording")
            if at is not None and (d.last_frame is None or d.last_frame < at):
                d.stop_at = at
                return reply(subject=current.subject, trial=current.name, scheduled=True,
                             at_frame=at)
            d.stop_at = None
            trial = stop_trial(d.trials)
        emitted = d.post(stop_payload(trial), wait_s=self.STOP_REPLY_S)
        return reply(subject=trial.subject, trial=trial.name,
                     first_frame=emitted.get("first_frame"), last_frame=emitted.get("last_frame"))

    def shutdown(self, req: dict) -> bytes:
        self.daemon.stopping.set()
        return reply(stopping=True)

    def events(self, req: dict) -> bytes:
        d = self.daemon
        after = check_sequence_number(req.get("after", 0), "after")
        log_ = list(d.event_log)
        kept_from = log_[0]["seq"] if log_ else None
        found = [e for e in log_ if e["seq"] > after][:self.EVENTS_PER_REPLY]
        return reply(events=found, first_kept=kept_from,
                     last=d.publisher.seq[TOPIC_EVENT] if d.publisher else 0)

    def report(self, req: dict) -> bytes:
        reports = self.daemon.reports
        klass, ident, received, lost = check_report(req)
        if (klass, ident) not in reports and len(reports) >= self.MAX_REPORTERS:
            raise RequestError(f"more than {self.MAX_REPORTERS} subscribers reporting")
        reports[(klass, ident)] = (received, lost)
        return reply()

    def _check_disk(self) -> None:
        """Refuse new trials while the journal's disk has less than ``min_free_mb`` free."""
        d = self.daemon
        free_mb = shutil.disk_usage(d.settings.journal_dir).free / 1e6
        if free_mb < d.settings.min_free_mb:
            d.trials.refusing = (f"only {free_mb:.0f} MB free for the journal in "
                                    f"{d.settings.journal_dir} (needs "
                                    f"{d.settings.min_free_mb:g} MB)")
        elif d.trials.refusing.startswith("only "):
            d.trials.refusing = ""

    MAX_REASON = 2_000      # characters of a recorder's reason a trial has no kinematics

    def saved(self, req: dict) -> bytes:
        """A recorder saved a trial: told to every subscriber as a ``trial_saved`` event, or,
        when the recorder says why its kinematics could not be computed (``kinematics_error``),
        as a ``trial_failed`` event with that ``reason`` (its frames are saved all the same)."""
        subject, trial = check_subject(req.get("subject")), check_trial(req.get("trial"))
        frames = check_sequence_number(req.get("frames"), "frames")
        error = req.get("kinematics_error")
        if error is None:
            self.daemon.post({"event": "trial_saved", "subject": subject, "trial": trial,
                              "frames": frames})
            return reply()
        if not isinstance(error, str) or not error.strip():
            raise RequestError("kinematics_error must be a non-empty string")
        reason = " ".join(error.split())[:self.MAX_REASON]
        self.daemon.post({"event": "trial_failed", "subject": subject, "trial": trial,
                          "frames": frames, "reason": reason})
        return reply()

    def _done(self, subject: str) -> set[str]:
        """The subject's trials recorded so far: in its workbooks, or in this daemon's run."""
        d = self.daemon
        done = {t.name for t in d.trials.done if t.subject == subject}
        if d.trials.current is not None and d.trials.current.subject == subject:
            done.add(d.trials.current.name)
        return done | d.books.recorded(subject)

    def _protocol(self) -> tuple[str, ...]:
        config = self.daemon.config
        return config.session.names(config.anthropometry.static_trial)

    def session(self, req: dict) -> bytes:
        """The session protocol of a subject: each trial, done or not, and the next."""
        subject = check_subject(req.get("subject"))
        done = self._done(subject)
        protocol = self._protocol()
        return reply(subject=subject, lab=self.daemon.config.name,
                     trials=[{"name": n, "done": n in done} for n in protocol],
                     next=next((n for n in protocol if n not in done), None))

    def next_trial(self, req: dict) -> bytes:
        """Start the subject's next trial: the protocol's first not done, or with ``type`` the
        next number of that trial type; nobody types a trial name."""
        d = self.daemon
        subject = check_subject(req.get("subject"))
        kind = req.get("type")
        done = self._done(subject)
        if kind is None:
            protocol = self._protocol()
            if not protocol:
                raise RequestError(f"lab {d.config.name!r} lists no session protocol ([session] "
                                   f"trials); name the trial (start_trial) or give a type")
            name = next((n for n in protocol if n not in done), None)
            if name is None:
                raise RequestError(f"the protocol of {subject} is complete ({', '.join(protocol)} "
                                   f"recorded); give a type for another trial")
        else:
            if not is_trial_type(kind):
                raise RequestError(f"type {kind!r} is not a trial type (a trial name without its "
                                   f"number, such as gait)")
            static = d.config.anthropometry.static_trial
            numbered = (f"{kind}{k:02d}" for k in range(1, 100))
            candidates = ([kind] if kind == static else []) + list(numbered)
            name = next((n for n in candidates if n not in done), None)
            if name is None:
                raise RequestError(f"{subject} has every {kind} trial from 01 to 99")
        return self._start(subject, name)

    def digitize(self, req: dict) -> Job:
        """Capture a landmark: the pointer's tip in its carrying body's frame, averaged over the
        still window (docs/live.md); the capture itself is a job."""
        d = self.daemon
        subject = check_subject(req.get("subject"))
        landmark = req.get("landmark")
        carrier = carrier_of(d.config, landmark)
        current = d.trials.current
        if current is not None and current.subject != subject:
            raise RequestError(f"trial {current.name!r} of {current.subject} is recording; "
                               f"digitise {subject}'s landmarks after it stops")
        if not self._capturing.acquire(blocking=False):
            raise RequestError("a landmark capture is in progress; digitise one at a time")

        def job() -> bytes:
            try:
                pointer = d.config.pointer
                t_start = time.monotonic_ns()
                d.stopping.wait(pointer.still_s)
                window = d.recent.since(t_start)
                got = capture(window, pointer, landmark, carrier)
                check_plausible(got, d.landmarks.of(subject), pointer)
                d.landmarks.add(subject, got)
                d.post({"event": "landmark", "subject": subject, "landmark": landmark,
                        "body": carrier, "xyz_mm": list(got.xyz_mm), "frames": got.frames,
                        "spread_mm": got.spread_mm})
                return reply(landmark=landmark, body=carrier, xyz_mm=list(got.xyz_mm),
                             frames=got.frames, spread_mm=got.spread_mm)
            finally:
                self._capturing.release()

        return job


def _internal(exc: BaseException) -> bytes:
    return rejection(f"internal error ({type(exc).__name__}); the daemon goes on, see its log")
