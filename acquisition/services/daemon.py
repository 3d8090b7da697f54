"""The acquisition daemon: tracker frames onto the bus and into the journal, trials on request.

Three threads:

- the reader owns the tracker: it reads each frame and, holding the stream lock, journals and
  publishes it itself (one thread from the tracker's socket to the bus: no hand-off on the way);
- the stream keeper publishes, under the same lock, the events posted while no frame comes (a
  trial stopped during a tracker recovery), and a status message at least once a second; the
  journal's own thread writes and fsyncs its chunks, so the stream never waits for the disk;
- the control thread owns the request/reply socket (docs in :mod:`acquisition.control`).

The stream lock keeps the publisher, the journal and the trial boundaries in one order: events
go out before the next frame, so a trial holds exactly the frames published between its events.

Trial start and stop are events on the bus and in the journal, in sequence with the frames.
"""

from __future__ import annotations

import collections
import logging
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zmq

from mocaplab.common import BUS_ENDPOINT, CONTROL_ENDPOINT, MocapError
from mocaplab.processing.config import LabConfig, default_config

from ..bus.control import (
    RequestError,
    TrialState,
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
from ..bus.messages import TOPIC_EVENT, TOPIC_FRAME, BusError, encode_frame, encode_json
from ..bus.security import Authenticator, Curve, secure
from ..bus.sockets import Publisher
from ..tracker.driver import Tracker
from .journal import JournalWriter

log = logging.getLogger(__name__)


@dataclass
class DaemonSettings:
    bus: str = BUS_ENDPOINT
    control: str = CONTROL_ENDPOINT
    journal_dir: Path = Path("journal")
    insecure: bool = False
    curve: Curve | None = None
    status_period_s: float = 1.0
    min_free_mb: float = 100.0           # refuse new trials below this much free disk
    config: LabConfig | None = None      # the lab (pointer, landmarks' bodies); default lab if None
    subjects_dir: Path | None = None     # subject workbooks (the recorder's folder), whose
    # landmarks sheets give a subject's landmarks when this session has digitised none


class Daemon:
    """Run with :meth:`start`; :meth:`stop` (or a ``shutdown`` request) ends it cleanly."""

    EVENT_LOG = 100_000     # events kept for ``events`` requests (a session has hundreds)
    EVENTS_PER_REPLY = 1_000

    def __init__(self, tracker: Tracker, settings: DaemonSettings | None = None) -> None:
        self.tracker = tracker
        self.settings = settings or DaemonSettings()
        self.context = zmq.Context()
        self._stream_lock = threading.Lock()   # publisher, journal and boundaries, in order
        self._posted = threading.Event()       # an event waits for the stream keeper
        self._stream_closed = False            # the journal is closed: nothing more goes out
        # (event, emitted): events to publish in stream order, before the next frame; ``emitted``
        # is set once published, with the frames the trial holds filled in.
        self.events: collections.deque = collections.deque()
        self.trials = TrialState()
        self._trial_open = False               # stream lock: between trial_start and stop
        self._trial_first: int | None = None   # stream lock: the open trial's first frame
        self._stop_at: int | None = None       # stop_trial at_frame: the last frame it holds
        self._trial_lock = threading.Lock()    # trials.current and _stop_at, between threads
        self.stopping = threading.Event()
        self.counters = {"frames": 0, "journal_errors": 0}
        self.frame_sinks: list = []            # callables given each frame after it is out
        self.link = "connecting"
        self.last_frame: int | None = None
        self.publisher: Publisher | None = None
        self.journal: JournalWriter | None = None
        self.journal_path: Path | None = None
        self.control_endpoint = ""
        self.authenticator: Authenticator | None = None
        self._threads: list[threading.Thread] = []
        self._ready = threading.Event()
        self._closed = False
        self.config = self.settings.config or default_config()
        # The last frames, for digitisation: the still window and a second more. Kept short on
        # purpose: every frame held is objects the garbage collector walks (8,192 frames cost a
        # full collection 11 ms, 400 frames 0.3 ms).
        self.recent: collections.deque = collections.deque(maxlen=20_000)
        self.recent_ns = int((self.config.pointer.still_s + 1.0) * 1e9)
        self.landmarks: dict[str, dict[str, tuple[str, tuple[float, ...]]]] = {}  # per subject
        self.landmark_subject: str | None = None   # whose landmarks the frames carry
        self.reports: dict[tuple[str, str], tuple[int, int]] = {}  # (class, id) -> received, lost
        # every event published, as published: a subscriber that lost one asks for it again
        # (``events``), so a trial boundary never rests on one PUB message alone
        self.event_log: collections.deque = collections.deque(maxlen=self.EVENT_LOG)

    # --- life cycle -------------------------------------------------------------------------

    def start(self) -> "Daemon":
        s = self.settings
        s.journal_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self.journal_path = s.journal_dir / f"{stamp}-{time.time_ns() % 1_000_000:06d}.journal"
        self.journal = JournalWriter(self.journal_path, background=True)  # fsync off the stream
        if s.curve is not None and s.curve.authorized is not None:
            self.authenticator = Authenticator(self.context, s.curve)   # before any bind
        self.publisher = Publisher(s.bus, context=self.context, curve=s.curve,
                                   insecure=s.insecure)
        control = self.context.socket(zmq.REP)
        control.linger = 0
        try:
            secure(control, s.control, s.curve, s.insecure, server=True)
            control.bind(s.control)
        except (zmq.ZMQError, BusError) as exc:
            control.close()
            self.publisher.close()
            self.journal.close()
            if self.authenticator is not None:
                self.authenticator.stop()
            raise BusError(f"cannot bind the control socket {s.control}: {exc}") from None
        self.control_endpoint = control.getsockopt_string(zmq.LAST_ENDPOINT)
        for target, name, args in ((self._read, "daemon-reader", ()),
                                   (self._keep_stream, "daemon-stream", ()),
                                   (self._control, "daemon-control", (control,))):
            t = threading.Thread(target=target, name=name, args=args)
            self._threads.append(t)
            t.start()
        log.info("bus %s, control %s, journal %s", self.publisher.endpoint,
                 self.control_endpoint, self.journal_path)
        return self

    def wait_ready(self, timeout_s: float) -> bool:
        """True once the tracker delivers frames."""
        return self._ready.wait(timeout_s)

    STOP_JOIN_S = 1.5    # each thread is given this long to end once asked to

    def stop(self) -> None:
        """Stop tracking and close everything, whatever the state (tracking, recovering a lost
        tracker, refusing trials, a trial open): a trial still open is closed with a
        ``trial_stop`` that gives the reason; the reader is interrupted (a recovery in progress
        ends); the stream keeper publishes and journals what is left and closes the journal, flushed;
        the tracker is closed once its reader has exited. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        with self._trial_lock:
            trial = stop_trial(self.trials) if self.trials.current is not None else None
            self._stop_at = None
        if trial is not None and self._alive("daemon-stream"):
            self._post(self._stop_payload(trial, "the acquisition daemon stopped"))
        self.stopping.set()
        self.tracker.interrupt()
        for t in self._threads:
            t.join(self.STOP_JOIN_S)
        stuck = [t.name for t in self._threads if t.is_alive()]
        if stuck:
            log.error("threads still running at shutdown: %s", ", ".join(stuck))
        if "daemon-reader" not in stuck:
            self.tracker.close()                 # never under the feet of its reader
        if self.publisher is not None:
            self.publisher.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        if stuck:
            self.context.destroy(linger=0)
        else:
            self.context.term()

    # --- threads ----------------------------------------------------------------------------

    def _read(self) -> None:
        while not self.stopping.is_set():
            try:
                if self.link != "up":
                    self.tracker.connect()
                    self.tracker.load_tools()
                    self.tracker.start()
                    self.link = "up"
                frame = self.tracker.read_frame()
            except MocapError as exc:
                if self.stopping.is_set():
                    break                        # interrupted by stop(): not a failure
                self.link = "down"
                log.error("tracker: %s; trying again", exc)
                self.stopping.wait(1.0)
                continue
            self._ready.set()
            with self._stream_lock:
                if self._stream_closed:
                    break
                self._emit_events()              # posted before this frame: out before it
                self._frame(frame)

    def _emit(self, parts: list[bytes], *, flush: bool = False) -> None:
        """Journal (and with ``flush`` write it to disk), then publish. The journal reaches the
        disk in fsynced chunks, written by the journal's own thread so that the stream never
        waits for the disk; a SIGKILL can lose the chunks not yet on disk (at most 200 records
        or 0.25 s each, normally the last one) after subscribers saw them; with ``flush``
        (events) nothing published before is lost."""
        assert self.journal is not None and self.publisher is not None
        try:
            self.journal.append(parts)
            if flush:
                self.journal.flush()
        except OSError as exc:
            self.counters["journal_errors"] += 1
            self.trials.refusing = f"cannot write the journal {self.journal_path}: {exc}"
            log.error("%s", self.trials.refusing)
        self.publisher.send(parts)

    def _keep_stream(self) -> None:
        """The stream keeper: events posted while no frame comes, a status every period; at
        the end, once the reader has exited, what is left, and the journal closed, flushed."""
        pub = self.publisher
        assert pub is not None and self.journal is not None
        try:
            next_status = time.monotonic()
            while not self.stopping.is_set():
                self._posted.wait(max(0.0, min(0.05, next_status - time.monotonic())))
                self._posted.clear()
                with self._stream_lock:
                    self._emit_events()
                    if time.monotonic() >= next_status:
                        pub.status(self.status())
                        next_status = time.monotonic() + self.settings.status_period_s
            reader = self._thread("daemon-reader")
            if reader is not None:
                reader.join(self.STOP_JOIN_S)
        finally:
            with self._stream_lock:
                self._stream_closed = True
                try:
                    self._emit_events()
                finally:
                    self.journal.close()

    def _frame(self, frame) -> None:
        """One frame out (under the stream lock): a scheduled stop before it if it is past the
        trial's last frame, then journaled and published."""
        pub = self.publisher
        assert pub is not None
        if self._stop_at is not None and self._trial_open:
            trial = None
            with self._trial_lock:               # the scheduled stop: before this frame
                if (self._stop_at is not None and frame.frame_number > self._stop_at
                        and self.trials.current is not None):
                    self._stop_at = None
                    trial = stop_trial(self.trials)
            if trial is not None:
                self._emit_event(self._stop_payload(trial), None)
        self.counters["frames"] += 1
        self.last_frame = frame.frame_number
        self.recent.append(frame)
        while frame.t_host_ns - self.recent[0].t_host_ns > self.recent_ns:
            self.recent.popleft()
        if self._trial_open and self._trial_first is None:
            self._trial_first = frame.frame_number
        self._emit(encode_frame(frame, pub.next_seq(TOPIC_FRAME)))
        for sink in self.frame_sinks:            # LSL: after the bus, never in its way
            try:
                sink(frame)
            except Exception as exc:  # a sink's failure must not stop the stream
                self.frame_sinks.remove(sink)
                log.error("frame sink %s failed and is dropped: %s", sink, exc)

    def _emit_events(self) -> None:
        """Events go out in sequence with the frames: each names the last frame published
        before it (``frame_seq``, ``after_frame``) and the journal that holds them. A trial holds
        exactly the frames published between its start and stop events, so its boundaries are
        decided here, in stream order: ``trial_stop`` carries the trial's ``first_frame`` and
        ``last_frame`` (None when it holds no frame), and so does the reply to ``stop_trial``."""
        while self.events:
            self._emit_event(*self.events.popleft())

    def _emit_event(self, payload: dict, emitted: dict | None) -> None:
        pub = self.publisher
        assert pub is not None
        assert self.journal is not None
        event = {**payload, "frame_seq": pub.seq[TOPIC_FRAME], "after_frame": self.last_frame,
                 "journal": str(self.journal_path), "journal_offset": self.journal.size}
        if event["event"] == "trial_start":
            self._trial_open, self._trial_first = True, None
        elif event["event"] == "trial_stop":
            held = self._trial_first is not None
            event["first_frame"] = self._trial_first
            event["last_frame"] = self.last_frame if held else None
            self._trial_open, self._trial_first = False, None
        # flushed: a trial's frames are on disk before anyone hears of its end
        seq = pub.next_seq(TOPIC_EVENT)
        self._emit(encode_json(TOPIC_EVENT, seq, event), flush=True)
        self.event_log.append({"v": 1, "seq": seq, **event})
        if emitted is not None:
            emitted.update(event)
            emitted["done"].set()

    @staticmethod
    def _stop_payload(trial, reason: str | None = None) -> dict:
        payload = {"event": "trial_stop", "subject": trial.subject, "trial": trial.name,
                   "t_wall_ns": time.time_ns()}
        if reason:
            payload["reason"] = reason
        return payload

    def _post(self, payload: dict, *, wait_s: float = 0.0) -> dict:
        """Hand an event to the stream (published before the next frame, or by the stream keeper
        if none comes); with ``wait_s``, wait until it is published and return it as published
        (``{}`` if it was not in time)."""
        emitted = {"done": threading.Event()} if wait_s else None
        self.events.append((payload, emitted))
        self._posted.set()
        if emitted is None:
            return {}
        deadline = time.monotonic() + wait_s
        while not emitted["done"].wait(0.05):
            stream_gone = self.stopping.is_set() and not self._alive("daemon-stream")
            if stream_gone or time.monotonic() > deadline:
                return {}
        return emitted

    def _thread(self, name: str) -> threading.Thread | None:
        return next((t for t in self._threads if t.name == name), None)

    def _alive(self, name: str) -> bool:
        """Whether the daemon's thread ``name`` is running."""
        t = self._thread(name)
        return t is not None and t.is_alive()

    def status(self) -> dict:
        st = self.tracker.stats
        trial = self.trials.current
        return {
            "link": "recovering" if self.tracker.recovering else self.link,
            "rate_hz": self.tracker.rate_hz, "frames": self.counters["frames"],
            "last_frame": self.last_frame, "skipped": st.skipped, "repeated": st.repeated,
            "crc_errors": st.crc_errors, "timeouts": st.timeouts, "reconnects": st.reconnects,
            "dropped": {"publisher": self.publisher.dropped if self.publisher else 0,
                        "subscribers": self._dropped_by_class()},
            "journal": str(self.journal_path), "refusing": self.trials.refusing,
            "event_seq": self.publisher.seq[TOPIC_EVENT] if self.publisher else 0,
            "trial": None if trial is None else {"subject": trial.subject, "trial": trial.name},
        }

    MAX_REPORTERS = 256

    def _dropped_by_class(self) -> dict[str, dict[str, int]]:
        """Per subscriber class: how many report, and the messages they received and lost."""
        out: dict[str, dict[str, int]] = {}
        for (klass, _), (received, lost) in list(self.reports.items()):
            c = out.setdefault(klass, {"subscribers": 0, "received": 0, "lost": 0})
            c["subscribers"] += 1
            c["received"] += received
            c["lost"] += lost
        return out

    def _control(self, sock: zmq.Socket) -> None:
        """Every request, whatever its bytes or framing, gets one reply: a refusal names what was
        wrong. An unexpected error inside a request is logged and refused, never fatal; should
        this thread end anyway, the daemon says so and stops cleanly."""
        try:
            while not self.stopping.is_set():
                if not sock.poll(100):
                    continue
                parts = sock.recv_multipart()
                try:
                    if len(parts) != 1:
                        raise RequestError(f"a request is one message part, not {len(parts)}")
                    answer = self.handle(parts[0])
                except RequestError as exc:
                    answer = rejection(str(exc))
                except Exception as exc:                   # noqa: BLE001 - never fatal
                    log.exception("control request failed")
                    answer = rejection(f"internal error ({type(exc).__name__}); the daemon "
                                         f"goes on, see its log")
                sock.send(answer)
        except Exception:                                  # noqa: BLE001
            log.exception("the control thread failed; stopping the daemon cleanly")
            self.stopping.set()
        finally:
            sock.close(linger=0)

    def _check_disk(self) -> None:
        free_mb = shutil.disk_usage(self.settings.journal_dir).free / 1e6
        if free_mb < self.settings.min_free_mb:
            self.trials.refusing = (f"only {free_mb:.0f} MB free for the journal in "
                                    f"{self.settings.journal_dir} (needs "
                                    f"{self.settings.min_free_mb:g} MB)")
        elif self.trials.refusing.startswith("only "):
            self.trials.refusing = ""

    STOP_REPLY_S = 5.0   # how long stop_trial waits for its event to be published

    def handle(self, raw: bytes) -> bytes:
        """One control request to its reply (raises :class:`RequestError`)."""
        req = parse_request(raw)
        cmd = req["cmd"]
        if cmd == "status":
            return reply(**self.status())
        if cmd == "start_trial":
            self._check_disk()
            self._check_not_recorded(req)
            with self._trial_lock:
                trial = start_trial(self.trials, req, wall_ns=time.time_ns())
                self._stop_at = None
            marks = self._use_landmarks(trial.subject)
            self._post({"event": "trial_start", "subject": trial.subject, "trial": trial.name,
                        "t_wall_ns": trial.started_wall_ns})
            return reply(subject=trial.subject, trial=trial.name, landmarks=sorted(marks))
        if cmd == "stop_trial":
            at = check_frame_number(req["at_frame"], "at_frame") if "at_frame" in req else None
            with self._trial_lock:
                current = self.trials.current
                if current is None:
                    raise RequestError("no trial is recording")
                if at is not None and (self.last_frame is None or self.last_frame < at):
                    self._stop_at = at
                    return reply(subject=current.subject, trial=current.name, scheduled=True,
                                 at_frame=at)
                self._stop_at = None
                trial = stop_trial(self.trials)
            emitted = self._post(self._stop_payload(trial), wait_s=self.STOP_REPLY_S)
            return reply(subject=trial.subject, trial=trial.name,
                         first_frame=emitted.get("first_frame"),
                         last_frame=emitted.get("last_frame"))
        if cmd == "shutdown":
            self.stopping.set()
            return reply(stopping=True)
        if cmd == "digitize":
            return self._digitize(req)
        if cmd == "events":
            after = check_sequence_number(req.get("after", 0), "after")
            log_ = list(self.event_log)
            kept_from = log_[0]["seq"] if log_ else None
            found = [e for e in log_ if e["seq"] > after][:self.EVENTS_PER_REPLY]
            return reply(events=found, first_kept=kept_from,
                         last=self.publisher.seq[TOPIC_EVENT] if self.publisher else 0)
        if cmd == "report":
            klass, ident, received, lost = check_report(req)
            if (klass, ident) not in self.reports and len(self.reports) >= self.MAX_REPORTERS:
                raise RequestError(f"more than {self.MAX_REPORTERS} subscribers reporting")
            self.reports[(klass, ident)] = (received, lost)
            return reply()
        raise RequestError(f"{cmd!r} is not a daemon command")

    def _use_landmarks(self, subject: str) -> dict:
        """Make the frames carry ``subject``'s landmarks: those digitised in this session, else
        those of the landmarks sheet of its workbook in ``subjects_dir``, else none (a subject's
        virtual markers never come from another subject)."""
        if subject != self.landmark_subject:
            if subject not in self.landmarks:
                self.landmarks[subject] = self._saved_landmarks(subject)
            self.tracker.settings.landmarks = dict(self.landmarks[subject])
            self.landmark_subject = subject
        return self.landmarks[subject]

    def _check_not_recorded(self, req: dict) -> None:
        """Refuse a trial name the subject's workbook in ``subjects_dir`` already holds: a
        recorded trial is never overwritten (the recorder refuses it too)."""
        subject, name = check_subject(req.get("subject")), check_trial(req.get("trial"))
        path = self._subject_workbook(subject)
        if path is None:
            return
        from mocaplab.processing.formats.books import parts_of
        from mocaplab.processing.formats.workbook import sheet_names

        for part in parts_of(path):           # S01.xlsx and its continuations
            try:
                sheets = sheet_names(part, max_mb=self.config.limits.max_workbook_mb)
            except MocapError as exc:         # no cells read, only the names
                log.warning("%s: sheet names not readable (%s); the recorder will keep the "
                            "trial apart if it cannot add it", part, exc)
                continue
            if name in sheets:
                raise RequestError(f"trial {name!r} of subject {subject!r} is already recorded "
                                   f"in {part}; choose another name")

    def _subject_workbook(self, subject: str) -> Path | None:
        """``subject``'s workbook in ``subjects_dir``, if there is one."""
        folder = self.settings.subjects_dir
        path = None if folder is None else folder / f"{subject}.xlsx"
        return path if path is not None and path.is_file() else None

    def _saved_landmarks(self, subject: str) -> dict:
        path = self._subject_workbook(subject)
        if path is None:
            return {}
        from mocaplab.processing.formats.workbook import read_subject_workbook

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

    def _digitize(self, req: dict) -> bytes:
        """Capture a landmark: the pointer's tip in its carrying body's frame, averaged over the
        still window, refused if it moved more than the tolerance relative to that body."""
        subject = check_subject(req.get("subject"))
        landmark = req.get("landmark")
        carrier = self.config.virtual_markers.get(landmark) if isinstance(landmark, str) else None
        if carrier is None:
            raise RequestError(f"{landmark!r} is not a virtual marker of lab "
                               f"{self.config.name!r}")
        current = self.trials.current
        if current is not None and current.subject != subject:
            raise RequestError(f"trial {current.name!r} of {current.subject} is recording; "
                               f"digitise {subject}'s landmarks after it stops")
        ptr = self.config.pointer
        t_start = time.monotonic_ns()
        self.stopping.wait(ptr.still_s)
        window = [f for f in list(self.recent) if f.t_host_ns >= t_start]
        local = []
        for f in window:
            try:
                p, c = f.body(ptr.name), f.body(carrier)
            except KeyError:
                continue
            if p.visible and c.visible:
                tip = p.rotation @ np.asarray(ptr.tip_mm) + p.translation_mm
                local.append(c.rotation.T @ (tip - c.translation_mm))
        if len(local) < 3:
            raise RequestError(f"the pointer ({ptr.name}) and {carrier} were not both visible "
                               f"during the {ptr.still_s:g} s window")
        pts = np.array(local)
        spread = float(np.max(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
        if spread > ptr.tolerance_mm:
            raise RequestError(f"the pointer moved {spread:.2f} mm relative to {carrier} during "
                               f"the capture (tolerance {ptr.tolerance_mm:g} mm); hold it still")
        xyz = pts.mean(axis=0)
        self._use_landmarks(subject)
        self.landmarks[subject][landmark] = (carrier, tuple(xyz.tolist()))
        self.tracker.settings.landmarks = dict(self.landmarks[subject])  # in every frame from now
        self._post({"event": "landmark", "subject": subject, "landmark": landmark,
                    "body": carrier, "xyz_mm": xyz.tolist(), "frames": len(pts),
                    "spread_mm": spread})
        return reply(landmark=landmark, body=carrier, xyz_mm=xyz.tolist(), frames=len(pts),
                     spread_mm=spread)
