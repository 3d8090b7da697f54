"""The daemon's control protocol (request/reply, JSON), its trial state, and the client call.

A request is a JSON object with ``"cmd"``; the reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}`` naming what was wrong. Commands:

- ``status``: the state (link, trial, counters);
- ``start_trial`` with ``subject`` and ``trial``: begins recording a trial; refused while one is
  recording, or while the daemon refuses new trials (a full disk, say);
- ``stop_trial``: ends the trial being recorded;
- ``digitize`` with ``subject`` and ``landmark``: asks for a landmark capture;
- ``shutdown``: stops the daemon.

Subject ids and trial names are checked against the workbook rules (docs in
../shared/docs/workbooks.md) before they can reach a path or a cell.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from processing.workbook import RESERVED_SHEETS, SUBJECT_ID_RE, TRIAL_NAME_RE

COMMANDS = ("status", "start_trial", "stop_trial", "digitize", "shutdown")
MAX_REQUEST = 64 * 1024


class RequestError(ValueError):
    """A request that cannot be carried out; the message says why."""


@dataclass
class Trial:
    subject: str
    name: str
    first_frame: int | None = None
    started_wall_ns: int = 0


@dataclass
class TrialState:
    """What the daemon is recording. ``refusing`` holds the reason new trials are refused."""

    current: Trial | None = None
    done: list[Trial] = field(default_factory=list)
    refusing: str = ""


def check_subject(value: object) -> str:
    if not isinstance(value, str) or not SUBJECT_ID_RE.match(value):
        raise RequestError(f"subject {value!r} is not a valid subject id (1 to 64 letters, digits, "
                           f"_ or -, starting with a letter or digit)")
    return value


def check_trial(value: object) -> str:
    if not isinstance(value, str) or not TRIAL_NAME_RE.match(value) or value in RESERVED_SHEETS:
        raise RequestError(f"trial {value!r} is not a valid trial name (a letter, then letters, "
                           f"digits, _ or -, at most 31 characters; not subject, meta or "
                           f"landmarks)")
    return value


def parse_request(raw: bytes) -> dict:
    """The request object; raises :class:`RequestError` for anything malformed."""
    if len(raw) > MAX_REQUEST:
        raise RequestError(f"request of {len(raw)} bytes is larger than {MAX_REQUEST}")
    try:
        req = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RequestError(f"request is not JSON: {exc}") from None
    if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
        raise RequestError('request must be a JSON object with a "cmd" string')
    if req["cmd"] not in COMMANDS:
        raise RequestError(f"unknown command {req['cmd']!r}; known: {', '.join(COMMANDS)}")
    return req


def reply(ok: bool = True, **fields) -> bytes:
    return json.dumps({"ok": ok, **fields}, separators=(",", ":")).encode()


def error_reply(message: str) -> bytes:
    return reply(False, error=message)


def start_trial(state: TrialState, req: dict, *, wall_ns: int) -> Trial:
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
    state.current = Trial(subject, name, None, wall_ns)
    return state.current


def stop_trial(state: TrialState) -> Trial:
    if state.current is None:
        raise RequestError("no trial is recording")
    trial, state.current = state.current, None
    state.done.append(trial)
    return trial


def request(context, endpoint: str, payload: dict | bytes, *, timeout_s: float = 5.0) -> dict:
    """Send one request to a daemon's control socket and return its decoded reply.

    ``context`` is a ``zmq.Context``. Raises :class:`~acquisition.errors.TransportTimeout` when
    no reply comes within ``timeout_s``.
    """
    import zmq

    from acquisition.errors import TransportTimeout

    sock = context.socket(zmq.REQ)
    sock.linger = 0
    try:
        sock.connect(endpoint)
        sock.send(payload if isinstance(payload, bytes) else json.dumps(payload).encode())
        if not sock.poll(int(timeout_s * 1000)):
            raise TransportTimeout(f"no reply from the daemon at {endpoint} within "
                                   f"{timeout_s:g} s")
        return json.loads(sock.recv())
    finally:
        sock.close()
