"""Every message of the daemon that is not a frame, declared once: the control socket's requests
and replies, the bus's events and its status (docs/bus.md describes what they mean; this module
is what they are).

Each message is a frozen ``msgspec.Struct``: its fields and their types are the declaration, and
encoding, decoding and validation all come from it (:func:`decode_request`,
:func:`encode_reply`, :func:`decode_reply`, :func:`event_of`, :func:`status_of`). Command and
event names are one enum each (:class:`ControlCommand`, :class:`EventName`), so a misspelt name fails
where it is written, not as a silent ``None`` three processes away. Rules a type cannot state
(a subject id, a trial name, a frame number's range) are checked as the message is decoded, with
the same one-line reasons everywhere (the daemon, the dashboard's relay, the client).

Requests are strict: a field the command does not take, or a value of the wrong type, is
refused, naming the field. Replies, events and the status are read leniently (a field a newer
daemon adds is passed over) but every field they declare is checked.
"""

from __future__ import annotations

import enum
import json
from typing import Annotated, Any, TypeVar

import msgspec

from mocaplab.shared.errors import BadMessage, RequestError
from mocaplab.shared.names import (
    SUBJECT_ID_RULE,
    TRIAL_NAME_RULE,
    is_subject_id,
    is_trial_name,
    is_trial_type,
)

from .messages import BUS_SCHEMA, MAX_WHOLE

MAX_REQUEST = 64 * 1024        # bytes of one request, at most
MAX_REASON = 2_000             # characters of a recorder's reason a trial has no kinematics
EVENTS_VERSION = BUS_SCHEMA        # the ``v`` of status. and event. headers: the bus's (docs/bus.md)


class ControlCommand(enum.StrEnum):
    """The control socket's commands (docs/bus.md, "Control")."""

    STATUS = "status"
    START_TRIAL = "start_trial"
    STOP_TRIAL = "stop_trial"
    DIGITIZE = "digitize"
    SHUTDOWN = "shutdown"
    REPORT = "report"
    EVENTS = "events"
    SAVED = "saved"
    SESSION = "session"
    NEXT_TRIAL = "next_trial"


class EventName(enum.StrEnum):
    """The bus's events (``event.`` messages), in the daemon's stream order."""

    TRIAL_START = "trial_start"
    TRIAL_STOP = "trial_stop"
    TRIAL_SAVED = "trial_saved"
    TRIAL_FAILED = "trial_failed"
    LANDMARK = "landmark"



# --- the rules a type cannot state --------------------------------------------------------

def check_subject(value: object) -> str:
    if value is None:
        raise RequestError('the request names no subject ("subject": a subject id)')
    if not is_subject_id(value):
        raise RequestError(f"subject {value!r} is not a valid subject id ({SUBJECT_ID_RULE})")
    return value  # type: ignore[return-value]


def check_trial(value: object) -> str:
    if value is None:
        raise RequestError('the request names no trial ("trial": a trial name such as gait01)')
    if not is_trial_name(value):
        raise RequestError(f"trial {value!r} is not a valid trial name ({TRIAL_NAME_RULE})")
    return value  # type: ignore[return-value]


def check_frame_number(value: object, key: str) -> int:
    """A device frame number (an unsigned 32-bit counter)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise RequestError(f"{key} {value!r} is not a frame number (a whole number from 0 to "
                           f"2**32 - 1)")
    return value


def check_sequence_number(value: object, key: str) -> int:
    """A bus sequence number (a whole number from 0)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_WHOLE:
        raise RequestError(f"{key} {value!r} is not a sequence number (a whole number from 0)")
    return value


def _check_landmark(value: str) -> None:
    if not 0 < len(value) <= 64 or not value.isidentifier():
        raise RequestError(f"landmark {value!r} is not a landmark name")


def _check_class(value: str) -> None:
    if not (0 < len(value) <= 32 and value[0].isascii() and value[0].islower()
            and all(c.isascii() and (c.islower() or c.isdigit() or c in "_-") for c in value)):
        raise RequestError(f"report class {value!r} is not a short lower-case name")


# --- requests -----------------------------------------------------------------------------

class Request(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True,
              tag_field="cmd"):
    """A control request: ``{"cmd": <ControlCommand>, ...its fields}``."""


class StatusRequest(Request, frozen=True, tag=ControlCommand.STATUS.value):
    """The daemon's :class:`Status`."""


class StartTrial(Request, frozen=True, tag=ControlCommand.START_TRIAL.value):
    """Begin recording trial ``trial`` of ``subject``."""

    subject: str
    trial: str

    def __post_init__(self) -> None:
        check_subject(self.subject)
        check_trial(self.trial)


class StopTrial(Request, frozen=True, tag=ControlCommand.STOP_TRIAL.value):
    """End the trial being recorded; with ``at_frame``, with the last frame numbered at most
    that (device numbers), however late the request."""

    at_frame: int | None = None

    def __post_init__(self) -> None:
        if self.at_frame is not None:
            check_frame_number(self.at_frame, "at_frame")


class NextTrial(Request, frozen=True, tag=ControlCommand.NEXT_TRIAL.value):
    """Start the subject's next trial of the session protocol, or the next number of ``type``."""

    subject: str
    type: str | None = None

    def __post_init__(self) -> None:
        check_subject(self.subject)
        if self.type is not None and not is_trial_type(self.type):
            raise RequestError(f"type {self.type!r} is not a trial type (a trial name without "
                               f"its number, such as gait)")


class SessionRequest(Request, frozen=True, tag=ControlCommand.SESSION.value):
    """The session protocol of ``subject``: each trial, done or not, and the next."""

    subject: str

    def __post_init__(self) -> None:
        check_subject(self.subject)


class Digitize(Request, frozen=True, tag=ControlCommand.DIGITIZE.value):
    """Capture landmark ``landmark`` of ``subject`` with the pointer."""

    subject: str
    landmark: str

    def __post_init__(self) -> None:
        check_subject(self.subject)
        _check_landmark(self.landmark)


class Shutdown(Request, frozen=True, tag=ControlCommand.SHUTDOWN.value):
    """Stop the daemon."""


class Report(Request, frozen=True, tag=ControlCommand.REPORT.value):
    """A subscriber's own count of the bus messages it received and lost."""

    klass: str = msgspec.field(name="class")
    id: str
    received: int
    lost: int

    def __post_init__(self) -> None:
        _check_class(self.klass)
        if not 0 < len(self.id) <= 64:
            raise RequestError(f"report id {self.id!r} is not a string of 1 to 64 characters")
        for key in ("received", "lost"):
            if not 0 <= getattr(self, key) <= MAX_WHOLE:
                raise RequestError(f"report {key} {getattr(self, key)!r} is not a non-negative "
                                   f"integer")


class Events(Request, frozen=True, tag=ControlCommand.EVENTS.value):
    """The events published after event ``after``."""

    after: int = 0

    def __post_init__(self) -> None:
        check_sequence_number(self.after, "after")


class Saved(Request, frozen=True, tag=ControlCommand.SAVED.value):
    """A recorder's word that trial ``trial`` of ``subject`` is in its workbooks, its
    ``frames`` with it; ``kinematics_error`` says why its kinematics could not be had (or, with
    ``frames`` 0, why nothing was written)."""

    subject: str
    trial: str
    frames: int
    kinematics_error: str | None = None

    def __post_init__(self) -> None:
        check_subject(self.subject)
        check_trial(self.trial)
        check_sequence_number(self.frames, "frames")
        e = self.kinematics_error
        if e is not None and (not e.strip() or len(e) > MAX_REASON or not e.isprintable()):
            raise RequestError(f"kinematics_error is not one printable line of 1 to "
                               f"{MAX_REASON} characters")


REQUEST_TYPES: tuple[type[Request], ...] = (
    StatusRequest, StartTrial, StopTrial, Digitize, Shutdown, Report, Events, Saved, SessionRequest,
    NextTrial)
AnyRequest = (StatusRequest | StartTrial | StopTrial | Digitize | Shutdown | Report | Events
              | Saved | SessionRequest | NextTrial)
_REQUESTS = msgspec.json.Decoder(AnyRequest)
_FIELD_HINTS = {"subject": "a subject id", "trial": "a trial name such as gait01",
                "landmark": "a landmark of the lab", "frames": "a number of frames"}


def command_of(request: Request) -> ControlCommand:
    return ControlCommand(str(type(request).__struct_config__.tag))


def decode_request(raw: bytes) -> Request:
    """The request a control message holds; raises :class:`RequestError` naming what is wrong
    (not JSON, an unknown command, a field missing, unknown or of the wrong type)."""
    if len(raw) > MAX_REQUEST:
        raise RequestError(f"request of {len(raw)} bytes is larger than {MAX_REQUEST}")
    try:
        return _REQUESTS.decode(raw)
    except msgspec.ValidationError as exc:
        raise RequestError(_why(raw, exc)) from None
    except msgspec.DecodeError as exc:
        text = str(exc)
        if "depth" in text or "recursion" in text.lower():
            raise RequestError("request is nested too deeply") from None
        raise RequestError(f"request is not JSON: {text}") from None


def request_of(value: object) -> Request:
    """The request a decoded JSON value states (a browser's ``request`` object); raises
    :class:`RequestError` as :func:`decode_request` does."""
    try:
        raw = json.dumps(value).encode()
    except (TypeError, ValueError, RecursionError):
        raise RequestError("request is not a JSON object") from None
    return decode_request(raw)


def _why(raw: bytes, exc: msgspec.ValidationError) -> str:
    """A refusal worded for people: the known commands for an unknown one, the value expected
    for a missing field (the slow path: only refused requests come here)."""
    text = str(exc)
    try:
        value = json.loads(raw)
    except RecursionError:
        return "request is nested too deeply"
    except ValueError:
        value = None
    if not isinstance(value, dict) or not isinstance(value.get("cmd"), str):
        return 'request must be a JSON object with a "cmd" string'
    cmd = value["cmd"]
    if cmd not in set(ControlCommand):
        return f"unknown command {cmd!r}; known: {', '.join(ControlCommand)}"
    if text.startswith("Object missing required field `"):
        field = text.split("`")[1]
        hint = _FIELD_HINTS.get(field, "")
        return f"the request names no {field}" + (f' ("{field}": {hint})' if hint else "")
    return f"{cmd}: {text}"


def encode_request(request: Request) -> bytes:
    return msgspec.json.encode(request)


# --- replies ------------------------------------------------------------------------------

class ControlReply(msgspec.Struct, frozen=True, kw_only=True):
    """A request carried out: on the wire ``{"ok": true, ...its fields}``."""


class Refusal(msgspec.Struct, frozen=True):
    """A request refused: ``{"ok": false, "error": "..."}``, one line."""

    error: str
    ok: bool = False


class _Answer(msgspec.Struct):
    ok: bool


class Done(ControlReply, frozen=True):
    """A request carried out that says nothing more (``report``, ``saved``)."""


class TrialRef(msgspec.Struct, frozen=True):
    subject: str
    trial: str


class CarriedLandmarks(msgspec.Struct, frozen=True):
    """Whose landmarks the frames carry, and which."""

    subject: str
    names: list[str]


class SubscriberCounts(msgspec.Struct, frozen=True):
    subscribers: int
    received: int
    lost: int


class Dropped(msgspec.Struct, frozen=True):
    """Bus messages lost: by the publisher, and by each class of reporting subscriber."""

    publisher: int
    subscribers: dict[str, SubscriberCounts]


class Status(ControlReply, frozen=True):
    """The daemon's state: the reply to ``status``, and the ``status.`` message once a
    period. ``link`` is ``up``, ``connecting``, ``waiting`` (for a tracker not there at start),
    ``down`` or ``recovering``; ``refusing`` why new trials are refused (empty when they are
    not); ``event_seq`` the newest event's number."""

    link: str
    rate_hz: float | None
    frames: int
    last_frame: int | None
    skipped: int
    repeated: int
    crc_errors: int
    timeouts: int
    reconnects: int
    dropped: Dropped
    journal: str
    refusing: str
    event_seq: int
    trial: TrialRef | None
    landmarks: CarriedLandmarks | None


class TrialStarted(ControlReply, frozen=True):
    """``start_trial`` and ``next_trial``: the trial now recording, the landmarks its frames
    carry, and those of the lab's virtual markers the subject has not had digitised (its
    kinematics need them: said, not refused, since a trial recorded before them is processed
    once they are digitised)."""

    subject: str
    trial: str
    landmarks: list[str]
    missing: list[str] = []


class TrialStopped(ControlReply, frozen=True):
    """``stop_trial``: the trial that ended with its first and last frames (None when it held
    none), or, ``scheduled``, the frame it will end with."""

    subject: str
    trial: str
    scheduled: bool = False
    at_frame: int | None = None
    first_frame: int | None = None
    last_frame: int | None = None


class Digitized(ControlReply, frozen=True):
    """``digitize``: the landmark in its carrying body's frame, from how many frames and how far
    the tip strayed (mm)."""

    landmark: str
    body: str
    xyz_mm: list[float]
    frames: int
    spread_mm: float


class Stopping(ControlReply, frozen=True):
    stopping: bool = True


class SessionTrial(msgspec.Struct, frozen=True):
    name: str
    done: bool


class SessionState(ControlReply, frozen=True):
    """``session``: the subject's protocol, each trial done or not, and the next."""

    subject: str
    lab: str
    trials: list[SessionTrial]
    next: str | None


# --- events -------------------------------------------------------------------------------

# a sequence number, frame count, byte offset or clock in ns: it fits an int64 (a forged
# ``t_wall_ns = 2**70`` is refused as the event is read, never met by a clock conversion)
Whole = Annotated[int, msgspec.Meta(ge=0, le=MAX_WHOLE)]


class BusEvent(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, tag_field="event"):
    """An ``event.`` message. The daemon sets, as it publishes one, ``v`` and ``seq`` (its own
    sequence), ``frame_seq`` and ``after_frame`` (the last frame published before it, its bus
    sequence and device number), and the journal holding the frames with the byte of it where
    the event's record starts."""

    v: int | None = None
    seq: Whole | None = None
    frame_seq: Whole | None = None
    after_frame: Whole | None = None
    journal: str | None = None
    journal_offset: Whole | None = None
    subject: str


class TrialStart(BusEvent, frozen=True, tag=EventName.TRIAL_START.value):
    trial: str
    t_wall_ns: Whole


class TrialStop(BusEvent, frozen=True, tag=EventName.TRIAL_STOP.value):
    """A trial ended: by a stop request, or with why (``reason``); its first and last frames
    (None when it held none). ``at_frame``: the stop asked for the last frame numbered at most
    that and came when it had passed; the trial ends there, and ``frame_seq`` and
    ``after_frame`` name its last frame, not the last one published before the event."""

    trial: str
    t_wall_ns: Whole
    reason: str | None = None
    at_frame: Whole | None = None
    first_frame: int | None = None
    last_frame: int | None = None


class TrialSaved(BusEvent, frozen=True, tag=EventName.TRIAL_SAVED.value):
    """A recorder has the trial in its workbooks, its kinematics included."""

    trial: str
    frames: int


class TrialFailed(BusEvent, frozen=True, tag=EventName.TRIAL_FAILED.value):
    """A recorder has the trial's frames in its workbooks but no kinematics, and why; or, with
    ``frames`` 0, the trial held no frame and nothing was written."""

    trial: str
    frames: int
    reason: str


class LandmarkCaptured(BusEvent, frozen=True, tag=EventName.LANDMARK.value):
    """A landmark digitised: in its carrying body's frame (mm)."""

    landmark: str
    body: str
    xyz_mm: list[float]
    frames: int
    spread_mm: float


AnyEvent = TrialStart | TrialStop | TrialSaved | TrialFailed | LandmarkCaptured


class EventsPage(ControlReply, frozen=True):
    """``events``: the events after the one asked for, as published (a page of them); the
    oldest the daemon still holds, and the newest's number."""

    events: list[AnyEvent]
    first_kept: int | None
    last: int


# Which reply each request gets.
REPLY_OF: dict[type[Request], type[ControlReply]] = {
    StatusRequest: Status, StartTrial: TrialStarted, NextTrial: TrialStarted,
    StopTrial: TrialStopped, Digitize: Digitized, Shutdown: Stopping, Report: Done,
    Events: EventsPage, Saved: Done, SessionRequest: SessionState,
}



def encode_reply(reply: ControlReply) -> bytes:
    body = msgspec.json.encode(reply)
    return b'{"ok":true' + (b"," + body[1:] if len(body) > 2 else b"}")


def encode_refusal(message: str) -> bytes:
    """The reply refusing a request, one line."""
    return msgspec.json.encode(Refusal(" ".join(str(message).split())))


def decode_reply(raw: bytes, kind: type[ControlReply]) -> ControlReply | Refusal:
    """A reply as ``kind`` (the :data:`REPLY_OF` its request), or the :class:`Refusal` it is;
    raises :class:`BadMessage` for anything else."""
    try:
        if not msgspec.json.decode(raw, type=_Answer).ok:
            return msgspec.json.decode(raw, type=Refusal)
        return msgspec.json.decode(raw, type=kind)
    except msgspec.MsgspecError as exc:
        raise BadMessage(f"a {kind.__name__} reply that is not one: {exc}") from None


def is_refusal(raw: bytes) -> bool:
    """Whether a control reply refuses its request; raises :class:`BadMessage` for bytes that
    are no reply at all."""
    try:
        return not msgspec.json.decode(raw, type=_Answer).ok
    except msgspec.MsgspecError as exc:
        raise BadMessage(f"a reply that is not one: {exc}") from None


def event_of(header: dict) -> AnyEvent | None:
    """The event a decoded ``event.`` header (or journal record, or ``events`` reply entry)
    states; None for an event this reader does not know (a newer daemon's). Raises
    :class:`BadMessage` for a known event whose fields are not what they must be."""
    name = header.get("event") if isinstance(header, dict) else None
    if name not in set(EventName):
        return None
    try:
        return msgspec.convert(header, AnyEvent)
    except msgspec.ValidationError as exc:
        raise BadMessage(f"a {name} event that is not one (message {header.get('seq')!r}): "
                         f"{exc}") from None


def status_of(header: dict) -> Status:
    """The status a decoded ``status.`` header (or ``status`` reply) states; raises
    :class:`BadMessage`."""
    try:
        return msgspec.convert(header, Status)
    except msgspec.ValidationError as exc:
        raise BadMessage(f"a status that is not one: {exc}") from None


def event_payload(event: BusEvent) -> dict:
    """An event as the plain JSON object it is on the bus (a browser's feed)."""
    return msgspec.to_builtins(event)


_E = TypeVar("_E", bound=BusEvent)


def published(event: _E, **stamps: Any) -> _E:
    """``event`` with the daemon's stamps (:class:`BusEvent`) set."""
    return msgspec.structs.replace(event, **stamps)


def encode_event(event: BusEvent) -> bytes:
    return msgspec.json.encode(event)


def encode_status(status: Status, seq: int) -> bytes:
    """A ``status.`` message's header: ``v`` and ``seq``, then the status."""
    body = msgspec.json.encode(status)
    return b'{"v":%d,"seq":%d,' % (EVENTS_VERSION, seq) + body[1:]
