"""``mocaplab dashboard``: the live session for a browser, as a WebSocket feed (docs/dashboard.md).

It subscribes to the daemon's bus (``status.``, ``event.``) and the monitor's ``angles.``, and
serves ``/ws``:

- ``angles``: the newest frame's joint angles, at most 60 messages a second whatever the
  tracker's rate, frame numbers strictly increasing; a slow browser gets the newest frame when
  it is ready for one, never a backlog;
- ``status``: the daemon's last status with how long the daemon and the monitor have been silent,
  once a second (also when they are silent);
- ``event``: each trial start and stop, landmark and saved trial, as the daemon published it;
- ``reply``: the answer to a ``control`` message the browser sent, which the dashboard checks
  with the daemon's own rules and passes to the daemon's control socket.

Loopback by default. On any other address the dashboard needs a token, printed at start, in
``/ws?token=``, and a WebSocket is accepted only from the dashboard's own origin. Every browser
message is checked; a bad one gets a one-line ``error`` and the connection lives on.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from dataclasses import dataclass, field

import msgspec

from mocaplab.shared.addresses import LOOPBACK
from mocaplab.shared.errors import BadMessage, BusError, MessageError, RequestError

from ...bus.angles import Angles, decode_angles
from ...bus.messages import TOPIC_ANGLES, TOPIC_EVENT, TOPIC_STATUS, header_of
from ...bus.schema import (
    ControlCommand,
    Refusal,
    Request,
    TrialSaved,
    command_of,
    event_of,
    event_payload,
    request_of,
    status_of,
)
from .gate import PageGate
from .saved import cycle_bands_message, finite, saved_curves, saved_cycles

log = logging.getLogger(__name__)

MAX_FEED_HZ = 60.0                   # angles messages a second to one browser, at most
STATUS_PERIOD_S = 1.0
MAX_MESSAGE = 16 * 1024              # a browser's message, at most
# the daemon's commands a browser may send (not shutdown, report, events or saved)
BROWSER_COMMANDS = frozenset({ControlCommand.STATUS, ControlCommand.START_TRIAL, ControlCommand.STOP_TRIAL,
                              ControlCommand.DIGITIZE, ControlCommand.SESSION, ControlCommand.NEXT_TRIAL})
CONTROL_TIMEOUT_S = 5.0



def check_control(message: object) -> Request:
    """The daemon request of a browser's ``control`` message, decoded and checked by the
    daemon's own schema (subject ids, trial names, frame numbers), and one of the commands
    offered to a browser; raises :class:`MessageError`."""
    if not isinstance(message, dict):
        raise MessageError("a message is a JSON object with a \"type\"")
    if not isinstance(message.get("request"), dict):
        raise MessageError('a control message carries a "request" object')
    try:
        request = request_of(message["request"])
    except RequestError as exc:
        raise MessageError(str(exc)) from None
    if command_of(request) not in BROWSER_COMMANDS:
        raise MessageError(f"command {command_of(request).value!r} is not offered to the browser "
                           f"(it offers {', '.join(sorted(BROWSER_COMMANDS))})")
    return request


def page_json(message: object) -> str:
    """``message`` as JSON a browser's ``JSON.parse`` takes: a non-finite number (a saved walk's
    score of 1e308 squared, a NaN) becomes null, never ``Infinity`` or ``NaN``."""
    try:
        return json.dumps(message, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(message), allow_nan=False)


def _finite(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _reply_json(answer) -> dict:
    """A typed reply as the page reads it: ``{"ok": true, ...}`` or ``{"ok": false, "error"}``."""
    if isinstance(answer, Refusal):
        return {"ok": False, "error": answer.error}
    return {"ok": True, **msgspec.to_builtins(answer)}


def message_id(message: dict) -> int | None:
    ident = message.get("id")
    if ident is None:
        return None
    if isinstance(ident, bool) or not isinstance(ident, int) or not 0 <= ident < 2**53:
        raise MessageError(f"id {ident!r} is not a whole number")
    return ident


@dataclass
class Latest:
    """What the subscriptions brought last, shared by every browser."""

    angles: Angles | None = None         # the newest angles (made a feed message when sent)
    # how many angles messages came: what a browser's feed compares, not their frame numbers,
    # which start again when the tracker does (a reboot, a new connection, a new measurement)
    received: int = 0
    status: dict = field(default_factory=dict)
    daemon_at: float | None = None       # monotonic s of the last message from the daemon
    angles_at: float | None = None       # ... from the monitor
    changed: asyncio.Event = field(default_factory=asyncio.Event)


def angles_message(angles: Angles) -> dict:
    """A monitor's ``angles.`` message as the feed's ``angles`` message (degrees): its last
    frame's (the feed is decimated to the browser's rate anyway)."""
    last = angles.values[-1]
    return {"type": "angles", "frame": int(angles.frame[-1]),
            "t_device_s": float(angles.t_device_s[-1]),
            "joints": {j: finite(last[i]) for i, j in enumerate(angles.joints)},
            "reduced": list(angles.reduced)}


class Dashboard:
    """Run with :meth:`serve` in an asyncio loop; :attr:`ready` is set once it listens."""

    def __init__(self, *, bus: str, angles: str, control: str | None, host: str = LOOPBACK,
                 port: int = 8050, token: str | None = None, curve=None, context=None,
                 config=None, recordings=None, results=None, reference=None) -> None:
        import zmq.asyncio

        from mocaplab.processing.config import COMPONENTS, default_config

        lab = config or default_config()
        self.joint_names = [j.name for j in lab.joints]
        self.lab = {"type": "lab", "name": lab.name, "joints": self.joint_names,
                    "components": list(COMPONENTS), "landmarks": list(lab.virtual_markers)}

        self.bus, self.angles_endpoint, self.control = bus, angles, control
        self.host, self.port = host, port
        self.gate = PageGate(host, lambda: self.address[1] if self.address else self.port, token)
        self.loopback, self.token = self.gate.loopback, self.gate.token
        self.curve = curve
        self.context = context or zmq.asyncio.Context()
        self._own_context = context is None
        import zmq

        self.requests = zmq.Context()        # control requests, one REQ socket each
        self.recordings = recordings         # the recorder's --out: saved trials' kinematics
        self.results = results               # a batch's --out: population.xlsx
        self.reference = reference           # a reference population: saved walks scored
        # the walking trials' type, whose cycle band the page draws each last cycle against
        self.gait_type = lab.gait.trial_types[0] if lab.gait is not None else None
        self._bands: dict | None = None
        self.latest = Latest()
        self.clients = 0
        self.ready = asyncio.Event()
        self.address: tuple[str, int] | None = None

    # --- the subscriptions ------------------------------------------------------------------

    def _sub(self, endpoint: str, topics: tuple[bytes, ...]):
        import zmq

        sock = self.context.socket(zmq.SUB)
        sock.linger = 0
        sock.rcvhwm = 1000
        if self.curve is not None:
            from ...bus.security import secure

            secure(sock, endpoint, self.curve, False, server=False)
        for t in topics:
            sock.setsockopt(zmq.SUBSCRIBE, t)
        sock.connect(endpoint)
        return sock

    async def _listen_bus(self, sock) -> None:
        while True:
            parts = await sock.recv_multipart()
            self.latest.daemon_at = time.monotonic()
            try:
                header = header_of(parts)
                if parts[0] == TOPIC_STATUS:
                    self.latest.status = msgspec.to_builtins(status_of(header))
                    continue
                event = event_of(header) if parts[0] == TOPIC_EVENT else None
            except (BusError, BadMessage):
                continue
            if event is not None:
                self._broadcast({"type": "event", **event_payload(event)})
                if isinstance(event, TrialSaved) and self.recordings is not None:
                    self._watch(asyncio.create_task(self._saved_trial(event)))

    async def _listen_angles(self, sock) -> None:
        while True:
            parts = await sock.recv_multipart()
            try:
                angles = decode_angles(parts)
            except BusError:
                continue
            self.latest.angles_at = time.monotonic()
            for side, frame, t in angles.strikes:     # every one, not decimated like the angles
                self._broadcast({"type": "strike", "side": side, "frame": frame, "t_device_s": t})
            self.latest.angles = angles       # one publisher, in order: the newest is the last
            self.latest.received += 1
            self.latest.changed.set()
            self.latest.changed = asyncio.Event()

    def _watch(self, task: asyncio.Task) -> None:
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _saved_trial(self, event: TrialSaved) -> None:
        """The recorder announced a saved trial (``trial_saved``): its curves (and the
        population's bands of its trial type, with ``--results``) to every browser, read once;
        with ``--reference``, a walking trial's mean cycles against the reference, and its
        scores."""
        from mocaplab.shared.names import is_subject_id, is_trial_name

        subject, trial = event.subject, event.trial
        if not (is_subject_id(subject) and is_trial_name(trial)):
            return                            # a name that cannot be a file is never looked up
        message = await asyncio.to_thread(saved_curves, self.recordings, subject, trial,
                                          self.results)
        if message is not None:
            self._broadcast(message)
        if self.reference is not None:
            cycles = await asyncio.to_thread(saved_cycles, self.recordings, subject, trial,
                                             self.reference)
            if cycles is not None:
                self._broadcast(cycles)

    # --- the browsers -----------------------------------------------------------------------

    def cycle_bands(self) -> dict | None:
        """The population's cycle bands of the lab's walking trials (read once), or None."""
        if self.results is None or self.gait_type is None:
            return None
        if self._bands is None:
            self._bands = cycle_bands_message(self.results, self.gait_type,
                                              self.joint_names) or {}
        return self._bands or None

    def _broadcast(self, message: dict) -> None:
        for queue in list(self._queues):
            if queue.full():                  # a browser that does not read: drop its oldest
                queue.get_nowait()
            queue.put_nowait(message)

    def status_message(self) -> dict:
        now = time.monotonic()

        def silent(at: float | None) -> float | None:
            return None if at is None else round(now - at, 2)

        return {"type": "status", "daemon": self.latest.status,
                "daemon_silent_s": silent(self.latest.daemon_at),
                "monitor_silent_s": silent(self.latest.angles_at), "clients": self.clients}

    async def _send_angles(self, ws) -> None:
        sent = 0                                      # the messages received when it last sent
        period = 1.0 / MAX_FEED_HZ
        while True:
            if self.latest.received == sent:
                await self.latest.changed.wait()
            angles = self.latest.angles
            if angles is not None and self.latest.received != sent:
                sent = self.latest.received
                message = angles_message(angles)      # at the browser's rate, not the bus's
                await ws.send(page_json(message))     # waits while a slow browser catches up
            await asyncio.sleep(period)

    async def _send_queue(self, ws, queue: asyncio.Queue) -> None:
        while True:
            await ws.send(page_json(await queue.get()))

    async def _send_status(self, ws) -> None:
        while True:
            await ws.send(page_json(self.status_message()))
            await asyncio.sleep(STATUS_PERIOD_S)

    async def _receive(self, ws) -> None:
        async for raw in ws:
            await ws.send(page_json(await self.answer(raw)))

    async def answer(self, raw) -> dict:
        """The reply to one browser message: ``reply`` with the daemon's answer, or ``error``."""
        ident = None
        try:
            if isinstance(raw, bytes):
                raise MessageError("messages are JSON text, not binary")
            try:
                message = json.loads(raw)
            except (ValueError, RecursionError):
                raise MessageError("a message is a JSON object with a \"type\"") from None
            if not isinstance(message, dict):
                raise MessageError("a message is a JSON object with a \"type\"")
            ident = message_id(message)
            if message.get("type") != "control":
                raise MessageError(f"unknown message type {message.get('type')!r}; the "
                                   f"dashboard takes \"control\"")
            req = check_control(message)
            if self.control is None:
                raise MessageError("this dashboard has no control socket (--control none)")
            from mocaplab.shared.errors import ControlTimeout, RequestRefused

            try:
                answer = await asyncio.to_thread(self._request, req)
            except ControlTimeout as exc:
                raise MessageError(str(exc)) from None
            except RequestRefused as exc:
                answer = Refusal(str(exc))
            except BadMessage as exc:
                raise MessageError(str(exc)) from None
            return {"type": "reply", "id": ident, "request": msgspec.to_builtins(req),
                    "reply": _reply_json(answer)}
        except MessageError as exc:
            return {"type": "error", "id": ident, "error": " ".join(str(exc).split())}

    def _request(self, req: Request):
        """One request to the daemon (in a worker thread: the loop never waits on it)."""
        from ...bus.client import DaemonClient

        assert self.control is not None            # a dashboard without one offers no control
        return DaemonClient(self.requests, self.control, curve=self.curve,
                            timeout_s=CONTROL_TIMEOUT_S).call(req)

    async def _handler(self, ws) -> None:
        queue: asyncio.Queue = asyncio.Queue(maxsize=256)
        queue.put_nowait(self.lab)           # first: which joints and landmarks to show
        bands = self.cycle_bands()
        if bands is not None:
            queue.put_nowait(bands)
        self._queues.add(queue)
        self.clients += 1
        tasks = [asyncio.create_task(c) for c in (self._send_angles(ws), self._send_status(ws),
                                                   self._send_queue(ws, queue), self._receive(ws))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._queues.discard(queue)
            self.clients -= 1

    STOP_S = 0.5    # how long open feeds are given to close before every connection is cut

    async def _close(self, server) -> None:
        """Stop serving at once: the open feeds are told (1001) and given :data:`STOP_S`; a
        connection that never became a feed (a browser's idle keep-alive after the page) is cut
        now, where the server would have waited out its handshake timeout (10 s)."""
        from websockets.protocol import State

        server.close(close_connections=True)
        for conn in list(getattr(server, "all_connections", ())):
            if conn.protocol.state is not State.OPEN:
                conn.transport.abort()
        try:
            await asyncio.wait_for(asyncio.shield(server.wait_closed()), self.STOP_S)
        except TimeoutError:
            # what is left waits for a request that will not come (an idle keep-alive
            # connection's handshake): its handler is ended, its connection cut
            for conn in list(getattr(server, "all_connections", ())):
                conn.transport.abort()
            for task in list(getattr(server, "handler_tasks", ())):
                task.cancel()
            await asyncio.wait_for(server.wait_closed(), self.STOP_S)

    async def serve(self, stop: asyncio.Event) -> None:
        from websockets.asyncio.server import serve

        self._queues: set[asyncio.Queue] = set()
        self._tasks: set[asyncio.Task] = set()
        bus = self._sub(self.bus, (TOPIC_STATUS, TOPIC_EVENT))
        angles = self._sub(self.angles_endpoint, (TOPIC_ANGLES,))
        listeners = [asyncio.create_task(self._listen_bus(bus)),
                     asyncio.create_task(self._listen_angles(angles))]
        try:
            server = await serve(self._handler, self.host, self.port, max_size=MAX_MESSAGE,
                                 process_request=self.gate.allowed, compression=None,
                                 server_header=None)
            try:
                sock = next(iter(server.sockets))
                self.address = sock.getsockname()[:2]
                self.ready.set()
                await stop.wait()
            finally:
                await self._close(server)
        finally:
            for t in [*listeners, *self._tasks]:
                t.cancel()
            await asyncio.gather(*listeners, *self._tasks, return_exceptions=True)
            bus.close()
            angles.close()
            self.requests.term()
            if self._own_context:
                self.context.term()
