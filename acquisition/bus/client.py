"""The daemon's clients: :class:`DaemonClient` asks the control socket with the typed requests of
:mod:`.schema` and returns its typed replies (a refusal raises :class:`RequestRefused`, one line), and
:class:`Reporter` tells the daemon, without ever waiting for it, what a subscriber received and
lost. Every caller (the commands, the recorder, the dashboard, the demo and the benchmarks)
talks to the daemon through them; nothing else builds a request or reads a reply's field by key.
"""

from __future__ import annotations

import logging
import os
import socket
import time

from mocaplab.shared.errors import BadMessage, ControlTimeout, RequestRefused

from . import schema
from .schema import (
    Digitize,
    Digitized,
    Done,
    Events,
    EventsPage,
    NextTrial,
    Report,
    Request,
    Saved,
    SessionRequest,
    SessionState,
    StartTrial,
    Status,
    StatusRequest,
    Stopping,
    StopTrial,
    TrialStarted,
    TrialStopped,
)

log = logging.getLogger(__name__)



def exchange(context, endpoint: str, raw: bytes, *, timeout_s: float = 5.0, curve=None,
             connect_s: float | None = None) -> bytes:
    """Send one request's bytes to a daemon's control socket and return the reply's bytes.

    ``context`` is a ``zmq.Context``. Raises :class:`ControlTimeout` when no reply comes within
    ``timeout_s``, or, with ``connect_s``, at once when no daemon accepted the connection
    within ``connect_s`` (a command a person types: "no daemon" in 2 s, not 10).
    """
    import zmq

    sock = context.socket(zmq.REQ)
    sock.linger = 0
    try:
        if curve is not None:                  # a keyed daemon: this client's CURVE keys
            from .security import secure

            secure(sock, endpoint, curve, False, server=False)
        if connect_s is not None:
            sock.immediate = True              # writable only once a connection is made
        sock.connect(endpoint)
        if connect_s is not None and not sock.poll(int(connect_s * 1000), zmq.POLLOUT):
            keys = " (or it refused these keys)" if curve is not None else ""
            raise ControlTimeout(f"no daemon accepted a connection at {endpoint} within "
                                 f"{connect_s:g} s{keys}")
        sock.send(raw)
        if not sock.poll(int(timeout_s * 1000)):
            raise ControlTimeout(f"no reply from the daemon at {endpoint} within {timeout_s:g} s")
        return sock.recv()
    finally:
        sock.close()


class DaemonClient:
    """One daemon's control socket, one request at a time, each its own REQ socket (so a
    request that timed out leaves nothing behind). ``context`` is a ``zmq.Context``."""

    def __init__(self, context, endpoint: str, *, curve=None, timeout_s: float = 5.0,
                 connect_s: float | None = None) -> None:
        self.context = context
        self.endpoint = endpoint
        self.curve = curve
        self.timeout_s = timeout_s
        self.connect_s = connect_s

    def call(self, request: Request, timeout_s: float | None = None):
        """The typed reply to ``request`` (:data:`.schema.REPLY_OF`); raises :class:`RequestRefused`
        with the daemon's reason, :class:`ControlTimeout`, or :class:`.BadMessage`."""
        raw = exchange(self.context, self.endpoint, schema.encode_request(request),
                       timeout_s=self.timeout_s if timeout_s is None else timeout_s,
                       curve=self.curve, connect_s=self.connect_s)
        answer = schema.decode_reply(raw, schema.REPLY_OF[type(request)])
        if isinstance(answer, schema.Refusal):
            raise RequestRefused(answer.error)
        return answer

    def status(self, timeout_s: float | None = None) -> Status:
        return self.call(StatusRequest(), timeout_s)

    def start_trial(self, subject: str, trial: str) -> TrialStarted:
        return self.call(StartTrial(subject, trial))

    def stop_trial(self, at_frame: int | None = None) -> TrialStopped:
        return self.call(StopTrial(at_frame))

    def next_trial(self, subject: str, type: str | None = None) -> TrialStarted:
        return self.call(NextTrial(subject, type))

    def session(self, subject: str) -> SessionState:
        return self.call(SessionRequest(subject))

    def digitize(self, subject: str, landmark: str, timeout_s: float = 15.0) -> Digitized:
        """A landmark capture: the daemon answers once the pointer's still window is over."""
        return self.call(Digitize(subject, landmark), timeout_s)

    def events(self, after: int, timeout_s: float | None = None) -> EventsPage:
        return self.call(Events(after), timeout_s)

    def saved(self, subject: str, trial: str, frames: int, kinematics_error: str | None = None,
              timeout_s: float | None = None) -> Done:
        """A recorder's word that the trial is saved (its kinematics, or why there are none)."""
        return self.call(Saved(subject, trial, frames, kinematics_error), timeout_s)

    def shutdown(self) -> Stopping:
        return self.call(schema.Shutdown())

    def events_between(self, after: int, upto: int) -> list[schema.AnyEvent]:
        """The events numbered ``after + 1`` to ``upto`` that the daemon still holds, asked
        for page by page; a refusal, no reply, or a page with nothing new ends it (logged), so
        it cannot loop."""
        found: list[schema.AnyEvent] = []
        while after < upto:
            try:
                page = self.events(after)
            except (RequestRefused, ControlTimeout, BadMessage) as exc:
                log.error("asking the daemon for events after %d: %s", after, exc)
                break
            got = [e for e in page.events if e.seq is not None and after < e.seq <= upto]
            if not got:
                break
            found += got
            after = got[-1].seq  # type: ignore[assignment]
        return found


class Reporter:
    """Tells the daemon, once a ``period_s``, what a subscriber received and lost; it never
    waits: the request goes out on a DEALER socket without blocking (dropped if the daemon is
    not there to take it) and replies are drained as they come."""

    def __init__(self, context, endpoint: str, klass: str, *, period_s: float = 1.0,
                 curve=None) -> None:
        import zmq

        from .security import secure

        self.zmq = zmq
        self.klass = klass
        self.ident = f"{socket.gethostname()}:{os.getpid()}:{id(self):x}"[-64:]
        self.period_s = period_s
        self.sock = context.socket(zmq.DEALER)
        self.sock.linger = 0
        self.sock.sndhwm = 4
        if curve is not None:
            secure(self.sock, endpoint, curve, False, server=False)
        self.sock.connect(endpoint)
        self.last = 0.0
        self.sent = 0

    def tick(self, subscriber) -> None:
        """Report ``subscriber``'s counts if a period has passed since the last report."""
        zmq = self.zmq
        now = time.monotonic()
        try:
            while self.sock.poll(0):
                self.sock.recv_multipart(zmq.DONTWAIT)
            if now - self.last < self.period_s:
                return
            self.last = now
            report = Report(self.klass, self.ident, subscriber.received, subscriber.lost)
            self.sock.send_multipart([b"", schema.encode_request(report)], zmq.DONTWAIT)
            self.sent += 1
        except zmq.Again:
            pass

    def close(self) -> None:
        self.sock.close(linger=0)
