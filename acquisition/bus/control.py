"""The daemon's control protocol (request/reply, JSON), its trial state, and the client call.

A request is a JSON object with ``"cmd"``; the reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}`` naming what was wrong. Commands:

- ``status``: the state (link, trial, counters);
- ``start_trial`` with ``subject`` and ``trial``: begins recording a trial; refused while one is
  recording, or while the daemon refuses new trials (a full disk, say);
- ``stop_trial``: ends the trial being recorded; with ``at_frame`` (a device frame number), the
  trial ends with the last frame numbered at most that, however late the request or the
  machine (the reply says ``scheduled``; the ``trial_stop`` event on the bus follows when that
  frame has passed; a frame already past ends it at once, a plain ``stop_trial`` at any time);
- ``digitize`` with ``subject`` and ``landmark``: asks for a landmark capture;
- ``shutdown``: stops the daemon;
- ``report`` with ``class`` (``recorder``, ``monitor``, any short lower-case name), ``id``,
  ``received`` and ``lost``: a subscriber's own count of the bus messages it received and of
  those it never saw (sequence gaps). A PUB socket drops silently for a subscriber that falls
  behind; these reports are how ``status`` can say who lost what (``dropped.subscribers``). A
  :class:`Reporter` sends them without ever waiting for the daemon;
- ``events`` with ``after`` (an event sequence number): the events published after it, as they
  were published (at most 1,000 a reply; ``last`` is the newest event's number, ``first_kept``
  the oldest the daemon still holds). ``status`` carries ``event_seq``, so a subscriber that
  lost an event (a trial's start, say) learns it within a second and asks for it here;
- ``saved`` with ``subject``, ``trial`` and ``frames``: a recorder's word that the trial is in its
  workbooks, kinematics included; the daemon publishes it as a ``trial_saved`` event, which is
  what the dashboard waits for before it reads the trial's kinematics;
- ``session`` with ``subject``: the lab's session protocol for that subject, each trial with
  whether it is done (recorded in the subject's workbooks or in this daemon's run), and the next;
- ``next_trial`` with ``subject`` (and optionally ``type``): starts the protocol's next trial,
  named and numbered by the daemon (with ``type``, the next number of that trial type).

Subject ids and trial names are checked against the workbook rules (docs/workbooks.md, "Names";
one copy in :mod:`mocaplab.common`) before they can reach a path or a cell.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from mocaplab.common import (
    SUBJECT_ID_RULE,
    TRIAL_NAME_RULE,
    MocapError,
    case_clash,
    is_subject_id,
    is_trial_name,
)

from .messages import BusError

COMMANDS = ("status", "start_trial", "stop_trial", "digitize", "shutdown", "report", "events",
            "saved", "session", "next_trial")
CLASS_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")
MAX_REQUEST = 64 * 1024
log = logging.getLogger(__name__)


class RequestError(MocapError, ValueError):
    """A request that cannot be carried out; the message says why."""


class ControlTimeout(BusError, TimeoutError):
    """No reply from the daemon's control socket within the client's timeout."""


@dataclass
class ActiveTrial:
    subject: str
    name: str
    started_wall_ns: int = 0


@dataclass
class TrialState:
    """What the daemon is recording. ``refusing`` holds the reason new trials are refused."""

    current: ActiveTrial | None = None
    done: list[ActiveTrial] = field(default_factory=list)
    refusing: str = ""


def check_subject(value: object) -> str:
    if value is None:
        raise RequestError('the request names no subject ("subject": a subject id)')
    if not is_subject_id(value):
        raise RequestError(f"subject {value!r} is not a valid subject id ({SUBJECT_ID_RULE})")
    return value


def check_trial(value: object) -> str:
    if value is None:
        raise RequestError('the request names no trial ("trial": a trial name such as gait01)')
    if not is_trial_name(value):
        raise RequestError(f"trial {value!r} is not a valid trial name ({TRIAL_NAME_RULE})")
    return value


def check_no_clash(name: str, existing: Iterable[str], subject: str, where: str) -> None:
    """Refuse a trial name that differs only in case from one of the subject's trials (or whose
    trial type does): one workbook sheet, and one population sheet, for spreadsheet programs."""
    other = case_clash(name, existing)
    if other is not None:
        raise RequestError(f"trial {name!r} of subject {subject!r} differs only in case from "
                           f"{other!r} recorded {where}; spreadsheets take them for one name")


def parse_request(raw: bytes) -> dict:
    """The request object; raises :class:`RequestError` for anything malformed."""
    if len(raw) > MAX_REQUEST:
        raise RequestError(f"request of {len(raw)} bytes is larger than {MAX_REQUEST}")
    try:
        req = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RequestError(f"request is not JSON: {exc}") from None
    except RecursionError:
        raise RequestError("request is nested too deeply") from None
    if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
        raise RequestError('request must be a JSON object with a "cmd" string')
    if req["cmd"] not in COMMANDS:
        raise RequestError(f"unknown command {req['cmd']!r}; known: {', '.join(COMMANDS)}")
    return req


def reply(ok: bool = True, **fields) -> bytes:
    return json.dumps({"ok": ok, **fields}, separators=(",", ":")).encode()


def rejection(message: str) -> bytes:
    """The reply refusing a request: ``{"ok": false, "error": message}``."""
    return reply(False, error=message)


def start_trial(state: TrialState, req: dict, *, wall_ns: int) -> ActiveTrial:
    if state.refusing:
        raise RequestError(f"new trials are refused: {state.refusing}")
    subject, name = check_subject(req.get("subject")), check_trial(req.get("trial"))
    if state.current is not None:
        c = state.current
        raise RequestError(f"trial {c.name!r} of subject {c.subject!r} is still recording; "
                           f"stop it first")
    if any(t.subject == subject and t.name == name for t in state.done):
        raise RequestError(f"trial {name!r} of subject {subject!r} was already recorded in this "
                           f"session; choose another name")
    check_no_clash(name, (t.name for t in state.done if t.subject == subject), subject,
                   "in this session")
    state.current = ActiveTrial(subject, name, wall_ns)
    return state.current


def stop_trial(state: TrialState) -> ActiveTrial:
    if state.current is None:
        raise RequestError("no trial is recording")
    trial, state.current = state.current, None
    state.done.append(trial)
    return trial


def check_frame_number(value: object, key: str) -> int:
    """A device frame number (an unsigned 32-bit counter)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise RequestError(f"{key} {value!r} is not a frame number (a whole number from 0 to "
                           f"2**32 - 1)")
    return value


def check_sequence_number(value: object, key: str) -> int:
    """A bus sequence number (a whole number from 0)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**63:
        raise RequestError(f"{key} {value!r} is not a sequence number (a whole number from 0)")
    return value


def check_report(req: dict) -> tuple[str, str, int, int]:
    """``(class, id, received, lost)`` of a ``report`` request."""
    klass, ident = req.get("class"), req.get("id")
    if not isinstance(klass, str) or not CLASS_RE.fullmatch(klass):
        raise RequestError(f"report class {klass!r} is not a short lower-case name")
    if not isinstance(ident, str) or not 0 < len(ident) <= 64:
        raise RequestError(f"report id {ident!r} is not a string of 1 to 64 characters")
    counts = []
    for key in ("received", "lost"):
        v = req.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise RequestError(f"report {key} {v!r} is not a non-negative integer")
        counts.append(v)
    return klass, ident, counts[0], counts[1]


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
            payload = {"cmd": "report", "class": self.klass, "id": self.ident,
                       "received": subscriber.received, "lost": subscriber.lost}
            self.sock.send_multipart([b"", json.dumps(payload).encode()], zmq.DONTWAIT)
            self.sent += 1
        except zmq.Again:
            pass

    def close(self) -> None:
        self.sock.close(linger=0)


def request(context, endpoint: str, payload: dict | bytes, *, timeout_s: float = 5.0,
            curve=None) -> dict:
    """Send one request to a daemon's control socket and return its decoded reply.

    ``context`` is a ``zmq.Context``. Raises :class:`ControlTimeout` when no reply comes within
    ``timeout_s``.
    """
    import zmq

    sock = context.socket(zmq.REQ)
    sock.linger = 0
    try:
        if curve is not None:                  # a keyed daemon: this client's CURVE keys
            from .security import secure

            secure(sock, endpoint, curve, False, server=False)
        sock.connect(endpoint)
        sock.send(payload if isinstance(payload, bytes) else json.dumps(payload).encode())
        if not sock.poll(int(timeout_s * 1000)):
            raise ControlTimeout(f"no reply from the daemon at {endpoint} within {timeout_s:g} s")
        return json.loads(sock.recv())
    finally:
        sock.close()


class ControlClient:
    """A subscriber's questions to the daemon (the recorder's): one request at a time; a refusal
    or no reply within the timeout is None, the timeout logged."""

    def __init__(self, context, endpoint: str, *, curve=None) -> None:
        self.context = context
        self.endpoint = endpoint
        self.curve = curve

    def ask(self, payload: dict, timeout_s: float = 5.0) -> dict | None:
        try:
            answer = request(self.context, self.endpoint, payload, timeout_s=timeout_s,
                             curve=self.curve)
        except ControlTimeout as exc:
            log.error("%s", exc)
            return None
        return answer if answer.get("ok") else None

    def events(self, after: int, upto: int) -> list[dict]:
        """The events numbered ``after + 1`` to ``upto`` that the daemon still holds, asked
        for page by page; a reply with nothing new (or nonsense) ends it, so it cannot loop."""
        found: list[dict] = []
        while after < upto:
            answer = self.ask({"cmd": "events", "after": after})
            got = [e for e in (answer or {}).get("events", []) if isinstance(e, dict)
                   and isinstance(e.get("seq"), int) and after < e["seq"] <= upto]
            if not got:
                break
            found += got
            after = got[-1]["seq"]
        return found
