"""The acquisition daemon: tracker frames onto the bus and into the journal, trials on request.

Three threads:

- the reader owns the tracker: it reads each frame and, holding the stream lock, journals and
  publishes it itself (one thread from the tracker's socket to the bus: no hand-off on the way);
- the stream keeper publishes, under the same lock, the events posted while no frame comes (a
  trial stopped during a tracker recovery), and a status message at least once a second; the
  journal's own thread writes and fsyncs its chunks, so the stream never waits for the disk;
- the control thread owns the control socket; :mod:`.commands` holds what each request does
  (every message is declared in :mod:`..bus.schema`), :mod:`.landmarks` the landmarks it
  captures and loads.

Each piece of the daemon's state has one owner: the trial book (:mod:`.trials`) what is
recording, the event stream (:mod:`.eventstream`) the events posted and published, the
subscribers' reports their counts; the command handlers get those, never the daemon.

The stream (:mod:`.stream`) keeps the publisher, the journal and the trial boundaries in one
order under its lock: events go out before the next frame, so a trial holds exactly the frames
published between its events.

Trial start and stop are events on the bus and in the journal, in sequence with the frames.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zmq

from mocaplab.processing.config import LabConfig, default_config
from mocaplab.shared.addresses import BUS_ENDPOINT, CONTROL_ENDPOINT
from mocaplab.shared.errors import BusError, MocapError

from ...bus import schema
from ...bus.journal import JournalWriter
from ...bus.messages import TOPIC_EVENT
from ...bus.security import Authenticator, Curve, secure
from ...bus.sockets import Publisher
from ...tracker.backend import Backoff, TrackerBackend
from .commands import Commands, Parts, stop_event
from .eventstream import EventStream
from .landmarks import SessionLandmarks, SubjectBooks
from .stream import RecentFrames, Stream
from .subscribers import SubscriberReports
from .trials import TrialBook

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

    CONTROL_POLL_MS = 20    # how soon a finished job's reply goes out

    def __init__(self, tracker: TrackerBackend, settings: DaemonSettings | None = None) -> None:
        self.tracker = tracker
        self.settings = settings or DaemonSettings()
        self.context = zmq.Context()
        self.stream: Stream | None = None      # what goes out, in order: set by start()
        self.stopping = threading.Event()
        # events out in stream order, before the next frame; kept as published
        self.events = EventStream(
            gone=lambda: self.stopping.is_set() and not self._alive("daemon-stream"))
        self.trials = TrialBook()
        self.frame_sinks: list = []            # callables given each frame after it is out
        self.link = "connecting"
        self.control_endpoint = ""
        self.authenticator: Authenticator | None = None
        self._threads: list[threading.Thread] = []
        self._ready = threading.Event()
        self._closed = False
        self.config = self.settings.config or default_config()
        self.recent = RecentFrames(int((2 * self.config.pointer.still_s + 1.0) * 1e9))
        self.books = SubjectBooks(self.settings, self.config)
        self.landmarks = SessionLandmarks(self.books, tracker.set_landmarks)
        self.reports = SubscriberReports()
        self.commands = Commands(Parts(
            trials=self.trials, events=self.events, status=self.status, books=self.books,
            landmarks=self.landmarks, reports=self.reports, recent=self.recent,
            config=self.config, settings=self.settings, stopping=self.stopping))

    @property
    def publisher(self) -> Publisher | None:
        return self.stream.publisher if self.stream is not None else None

    @property
    def journal(self) -> JournalWriter | None:
        return self.stream.journal if self.stream is not None else None

    @property
    def journal_path(self) -> Path | None:
        return self.stream.journal_path if self.stream is not None else None

    # --- life cycle -------------------------------------------------------------------------

    def start(self) -> "Daemon":
        s = self.settings
        s.journal_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        journal_path = s.journal_dir / f"{stamp}-{time.time_ns() % 1_000_000:06d}.journal"
        journal = JournalWriter(journal_path, background=True)  # fsync off the stream
        if s.curve is not None and s.curve.authorized is not None:
            self.authenticator = Authenticator(self.context, s.curve)   # before any bind
        publisher = Publisher(s.bus, context=self.context, curve=s.curve, insecure=s.insecure)
        self.stream = Stream(publisher, journal, journal_path, trials=self.trials,
                             events=self.events, recent=self.recent, frame_sinks=self.frame_sinks)
        control = self.context.socket(zmq.ROUTER)
        control.linger = 0
        try:
            secure(control, s.control, s.curve, s.insecure, server=True)
            control.bind(s.control)
        except (zmq.ZMQError, BusError) as exc:
            control.close()
            publisher.close()
            journal.close()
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
        log.info("bus %s, control %s, journal %s", publisher.endpoint, self.control_endpoint,
                 journal_path)
        return self

    def wait_ready(self, timeout_s: float) -> bool:
        """True once the tracker delivers frames."""
        return self._ready.wait(timeout_s)

    # each thread is given this long to end once asked to: it ends within 0.1 s on an idle
    # machine; 1.5 s was too short for a QTM reader on a machine loaded by four test workers
    STOP_JOIN_S = 5.0

    def stop(self) -> None:
        """Stop tracking and close everything, whatever the state (tracking, recovering a lost
        tracker, refusing trials, a trial open): a trial still open is closed with a
        ``trial_stop`` that gives the reason; the reader is interrupted (a recovery in progress
        ends); the stream keeper publishes and journals what is left and closes the journal, flushed;
        the tracker is closed once its reader has exited. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        trial = self.trials.stop_if_open()
        if trial is not None and self._alive("daemon-stream"):
            self.events.post(stop_event(trial, "the acquisition daemon stopped"))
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
        """The reader: the tracker's frames into the stream, the tracker waited for (and taken
        up again) however long it is gone."""
        stream = self.stream
        assert stream is not None
        backoff = Backoff(*self.tracker.settings.backoff_s)
        while not self.stopping.is_set():
            try:
                if self.link != "up":
                    self.tracker.connect()
                    self.tracker.load_tools()
                    self.tracker.start()
                    self.link = "up"
                blocks = self.tracker.read_blocks()
                # the back-off starts again only once frames come: a tracker that takes the
                # connection and then fails is tried ever less often, not three times a second
                if blocks and backoff.failures and backoff.succeeded():
                    log.warning("tracker: answering, frames coming")
            except Exception as exc:  # noqa: BLE001 - the daemon never gives up on its tracker
                if self.stopping.is_set():
                    break                        # interrupted by stop(): not a failure
                if not isinstance(exc, MocapError):
                    exc = MocapError(f"{type(exc).__name__}: {exc}")   # said, then retried
                # a tracker never reached is waited for; one that was there and went is down
                self.link = "waiting" if self.tracker.waiting else "down"
                if backoff.failures % 30 == 0:
                    log.error("tracker %s: %s; trying again (every %.1f s at most)",
                              self.link, exc, backoff.longest)
                self.stopping.wait(backoff.failed())
                continue
            self._ready.set()
            if not stream.take(blocks):
                break

    def _keep_stream(self) -> None:
        """The stream keeper: events posted while no frame comes, a status every period; at
        the end, once the reader has exited, what is left, and the journal closed, flushed."""
        stream = self.stream
        assert stream is not None
        try:
            next_status = time.monotonic()
            while not self.stopping.is_set():
                self.events.posted.wait(max(0.0, min(0.05, next_status - time.monotonic())))
                self.events.posted.clear()
                due = time.monotonic() >= next_status
                stream.tick(self.status if due else None)
                if due:
                    next_status = time.monotonic() + self.settings.status_period_s
            reader = self._thread("daemon-reader")
            if reader is not None:
                reader.join(self.STOP_JOIN_S)
        finally:
            stream.close()

    def status(self) -> schema.Status:
        """The daemon's state: what ``status`` answers, and the stream publishes every period."""
        st = self.tracker.stats
        trial = self.trials.current
        stream = self.stream
        pub = self.publisher
        return schema.Status(
            link="recovering" if self.tracker.recovering else self.link,
            rate_hz=self.tracker.rate_hz, frames=stream.frames if stream else 0,
            last_frame=stream.last_frame if stream else None, skipped=st.skipped, repeated=st.repeated,
            crc_errors=st.crc_errors, timeouts=st.timeouts, reconnects=st.reconnects,
            dropped=schema.Dropped(publisher=pub.dropped if pub else 0,
                                   subscribers=self.reports.by_class()),
            journal=str(self.journal_path), refusing=self.trials.refusing,
            event_seq=pub.seq[TOPIC_EVENT] if pub else 0,
            trial=None if trial is None else schema.TrialRef(trial.subject, trial.name),
            landmarks=self.landmarks.carried())

    def _thread(self, name: str) -> threading.Thread | None:
        return next((t for t in self._threads if t.name == name), None)

    def _alive(self, name: str) -> bool:
        return (t := self._thread(name)) is not None and t.is_alive()

    def _control(self, sock: zmq.Socket) -> None:
        """The control socket's thread: every request gets one reply, in the order its work is
        done (a ROUTER socket, so a landmark capture's reply can follow later ones); a
        request's failure is a refusal, never fatal. Should this thread end anyway, the daemon
        says so and stops cleanly."""
        finished: queue.SimpleQueue[list[bytes]] = queue.SimpleQueue()
        try:
            while not self.stopping.is_set():
                while not finished.empty():
                    sock.send_multipart(finished.get())
                if not sock.poll(self.CONTROL_POLL_MS):
                    continue
                msg = sock.recv_multipart()
                if b"" not in msg[1:]:
                    continue                               # no REQ/DEALER envelope: no one to answer
                cut = msg.index(b"", 1) + 1
                envelope = msg[:cut]
                def later(data: bytes, e: list[bytes] = envelope) -> None:
                    finished.put(e + [data])

                answer = self.commands.answer(msg[cut:], later)
                if answer is not None:
                    sock.send_multipart(envelope + [answer])
        except Exception:                                  # noqa: BLE001
            log.exception("the control thread failed; stopping the daemon cleanly")
            self.stopping.set()
        finally:
            sock.close(linger=0)
