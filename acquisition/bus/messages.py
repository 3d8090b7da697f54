"""The frame bus's messages, one codec for each (schema in docs/bus.md).

A message is ``[topic, header, *buffers]``: the topic with its terminating dot (``frame.``,
``status.``, ``angles.``, ``event.``), a small versioned JSON header, then raw little-endian
arrays described by the header. A ``frame.`` message carries one or more consecutive frames
(a :class:`~..protocol.frame.FrameBlock`): at high rates the daemon publishes the frames it read
together as one message, each frame keeping its own sequence number, frame number and time
stamps. This module writes and reads the ``frame.`` message and
the JSON-only ``status.`` and ``event.`` messages, and checks every header's topic and schema
(:func:`header_of`); :mod:`.angles` does the same for ``angles.``. Nothing else parses a header.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np

from mocaplab.shared.errors import BusError

from ..protocol.frame import (
    FRAME_INTS,
    STATUSES,
    BodyState,
    Frame,
    FrameBlock,
    FrameLayout,
    PlateLayout,
)

BUS_SCHEMA = 2                 # written; schema-1 messages (one frame each) are still read
READABLE = (1, 2)
TOPIC_FRAME = b"frame."
TOPIC_STATUS = b"status."
TOPIC_ANGLES = b"angles."
TOPIC_EVENT = b"event."
TOPICS = (TOPIC_FRAME, TOPIC_STATUS, TOPIC_ANGLES, TOPIC_EVENT)
_F8 = np.dtype("<f8")
_I8 = np.dtype("<i8")



def encode_frames(block: FrameBlock, seq: int) -> list[bytes]:
    """``frame.`` message parts for the frames of ``block``, the first with sequence number
    ``seq``, the others ``seq + 1``, ``seq + 2``... (schema 2, docs/bus.md)."""
    ints = block.ints
    head = (f'{{"v":{BUS_SCHEMA},"seq":{int(seq)},"n":{len(block)},"frame":{int(ints[0, 0])},'
            f'"t_device_s":{_json_number(block.floats[0, 0])},"t_host_ns":{int(ints[0, 1])},'
            f'"t_wall_ns":{int(ints[0, 2])},{_layout_json(block.layout)}}}')
    return [TOPIC_FRAME, head.encode(), np.ascontiguousarray(ints, dtype=_I8).tobytes(),
            np.ascontiguousarray(block.floats, dtype=_F8).tobytes(),
            np.ascontiguousarray(block.strays_mm, dtype=_F8).tobytes()]


def encode_frame(frame: Frame, seq: int) -> list[bytes]:
    """``frame.`` message parts for one frame with sequence number ``seq``."""
    (block,) = FrameBlock.of([frame])
    return encode_frames(block, seq)


def _json_number(v: float) -> str:
    return json.dumps(float(v)) if math.isfinite(v) else "0.0"


@functools.lru_cache(maxsize=64)
def _layout_json(lay: FrameLayout) -> str:
    bodies = [{"name": n, "handle": h, "n_markers": k}
              for n, h, k in zip(lay.names, lay.handles, lay.n_markers)]
    plates = "".join(
        f',"plates":{json.dumps([_plate_json(p) for p in lay.plates], separators=(",", ":"))}'
        for _ in lay.plates[:1])
    return (f'"bodies":{json.dumps(bodies, separators=(",", ":"))},'
            f'"virtual":{json.dumps(list(lay.virtual), separators=(",", ":"))}{plates}')


def _plate_json(p: PlateLayout) -> dict:
    return {"number": p.number, "samples": p.samples_per_frame, "rate_hz": p.rate_hz,
            "corners_mm": list(p.corners_mm)}


MAX_PLATE_SAMPLES = 1000   # a plate's analog samples in one frame, at most


def _plates_of(specs: object) -> tuple[PlateLayout, ...]:
    """The plates a frame header lists (none when it lists none); raises ``ValueError`` or
    ``TypeError`` naming what is wrong."""
    if not isinstance(specs, list):
        raise TypeError("plates must be a list")
    out = []
    for s in specs:
        number, samples, rate, corners = s["number"], s["samples"], s["rate_hz"], s["corners_mm"]
        if type(number) is not int or not 1 <= number <= 255:
            raise ValueError(f"plate number {number!r} is not from 1 to 255")
        if type(samples) is not int or not 1 <= samples <= MAX_PLATE_SAMPLES:
            raise ValueError(f"plate {number}: samples {samples!r} is not from 1 to "
                             f"{MAX_PLATE_SAMPLES}")
        if type(rate) not in (int, float) or not math.isfinite(rate) or rate <= 0:
            raise ValueError(f"plate {number}: rate_hz {rate!r} is not a positive number")
        if not isinstance(corners, list) or len(corners) != 12 or not all(
                type(c) in (int, float) and math.isfinite(c) for c in corners):
            raise ValueError(f"plate {number}: corners_mm is not 12 finite numbers")
        out.append(PlateLayout(number, samples, float(rate), tuple(float(c) for c in corners)))
    return tuple(out)


def buffer_array(buf: bytes, rows: int, cols: int, what: str, dtype: np.dtype = _F8
                 ) -> np.ndarray:
    """A message buffer as its ``(rows, cols)`` array (a read-only view); raises
    :class:`BusError` when its size is not what the header says."""
    if rows < 0 or len(buf) != rows * cols * 8:
        raise BusError(f"{what} buffer holds {len(buf)} bytes, the header says "
                       f"{rows} x {cols} {dtype.name}")
    return np.frombuffer(buf, dtype=dtype).reshape(rows, cols)


MAX_WHOLE = 2**63 - 1      # sequence numbers, frame numbers and clocks in ns fit an int64
MAX_BLOCK = 100_000        # frames in one message, at most
_STAMPS = {TOPIC_FRAME: ("frame", "t_host_ns", "t_wall_ns"), TOPIC_ANGLES: ("frame", "t_host_ns")}


def frame_count(header: dict) -> int:
    """How many frames a message holds (a ``frame.`` or ``angles.`` message of schema 2 says,
    its header checked by :func:`header_of`; any other, one)."""
    n = header.get("n", 1)
    return n if type(n) is int else 1


def event_int(header: dict, key: str, default: int | None = None) -> int:
    """A whole number of a message's header (``default`` when the key is absent, if given);
    raises :class:`BusError` naming the message and key for anything but 0 to 2**63 - 1 (a
    forged ``t_wall_ns = 1e30`` never reaches a clock conversion)."""
    value = header.get(key, default)
    if type(value) is not int or not 0 <= value <= MAX_WHOLE:
        raise BusError(f"message {header.get('seq')!r}: {key} {value!r} is not a whole number "
                       f"from 0 to 2**63-1")
    return value


def header_of(parts: list[bytes]) -> dict:
    """The decoded header of a message; raises :class:`BusError` for a wrong topic or schema,
    or a sequence number, frame number or time stamp that is missing or out of range."""
    if len(parts) < 2 or parts[0] not in TOPICS:
        raise BusError(f"not a mocaplab bus message (topic {parts[0][:16] if parts else b''!r})")
    try:
        header = json.loads(parts[1])
    except (ValueError, UnicodeDecodeError) as exc:
        raise BusError(f"{parts[0].decode()} header is not JSON: {exc}") from None
    version = header.get("v") if isinstance(header, dict) else None
    if type(version) is not int or version not in READABLE:
        raise BusError(f"{parts[0].decode()} header schema {version!r} is not one of "
                       f"{', '.join(map(str, READABLE))}")
    event_int(header, "seq")
    if version >= 2 and parts[0] in (TOPIC_FRAME, TOPIC_ANGLES):
        n = header.get("n")
        if type(n) is not int or not 1 <= n <= MAX_BLOCK or header["seq"] + n - 1 > MAX_WHOLE:
            raise BusError(f"message {header['seq']}: n {n!r} is not a number of frames from 1 "
                           f"to {MAX_BLOCK}")
    stamps = _STAMPS.get(parts[0])
    if stamps is not None:
        for key in stamps:
            event_int(header, key)
        t = header.get("t_device_s")
        if type(t) not in (int, float) or not math.isfinite(t):
            raise BusError(f"message {header['seq']}: t_device_s {t!r} is not a finite number")
    return header


def _layout_of(header: dict) -> FrameLayout:
    """The layout a frame header describes; raises :class:`BusError` naming what is wrong."""
    try:
        bodies = header["bodies"]
        virtual = header["virtual"]
        if not isinstance(bodies, list) or not isinstance(virtual, list):
            raise TypeError("bodies and virtual must be lists")
        names = tuple(b["name"] for b in bodies)
        handles = tuple(b["handle"] for b in bodies)
        counts = tuple(b["n_markers"] for b in bodies)
        if not all(isinstance(x, str) for x in names + tuple(virtual)):
            raise TypeError("body and virtual marker names must be strings")
        if not all(type(x) is int and 0 <= x <= 255 for x in handles + counts):
            raise ValueError("handles and marker counts must be whole numbers from 0 to 255")
        plates = _plates_of(header.get("plates", []))
    except (KeyError, TypeError, ValueError) as exc:
        raise BusError(f"frame message {header.get('seq')!r} is malformed "
                       f"({type(exc).__name__}: {exc})") from None
    return FrameLayout(names, handles, counts, tuple(virtual), plates)


def decode_frames(parts: list[bytes], header: dict | None = None) -> tuple[int, FrameBlock]:
    """``(seq of the first frame, FrameBlock)`` from ``frame.`` message parts (``header``:
    theirs, already decoded). The block's arrays are read-only views of the message. A
    schema-1 message (one frame, written before schema 2) is read as a block of one."""
    if header is None:
        header = header_of(parts)
    if parts[0] != TOPIC_FRAME:
        raise BusError(f"not a frame message ({parts[0]!r})")
    if header["v"] == 1:
        return _decode_frame_v1(parts, header)
    if len(parts) != 5:
        raise BusError(f"a frame message has 5 parts, got {len(parts)}")
    lay = _layout_of(header)
    n = header["n"]
    ints = buffer_array(parts[2], n, lay.n_ints, "frame integer", _I8)
    floats = buffer_array(parts[3], n, lay.n_floats, "frame value")
    counts = ints[:, 5]
    strays = buffer_array(parts[4], int(counts.sum()) if (counts >= 0).all() else -1, 3, "stray")
    codes = ints[:, FRAME_INTS:FRAME_INTS + len(lay.names)]
    if codes.size and (codes.min() < 0 or codes.max() >= len(STATUSES)):
        raise BusError(f"frame message {header['seq']}: a body status code is not 0, 1 or 2")
    return int(header["seq"]), FrameBlock(lay, ints, floats, strays)


def _decode_frame_v1(parts: list[bytes], header: dict) -> tuple[int, FrameBlock]:
    """A schema-1 ``frame.`` message (one frame, its bodies' states in the header)."""
    if len(parts) != 6:
        raise BusError(f"a schema-1 frame message has 6 parts, got {len(parts)}")
    try:
        specs = header["bodies"]
        pose = buffer_array(parts[2], len(specs), 7, "pose")
        total = sum(int(s["n_markers"]) for s in specs)
        markers = buffer_array(parts[3], total, 3, "markers")
        virtual = buffer_array(parts[4], len(header["virtual"]), 3, "virtual marker")
        strays = buffer_array(parts[5], int(header["n_strays"]), 3, "stray")
        bodies = []
        at = 0
        for i, s in enumerate(specs):
            n = int(s["n_markers"])
            err = s["error_mm"]
            if s["status"] not in STATUSES:
                raise ValueError(f"body status {s['status']!r} is not one of {STATUSES}")
            bodies.append(BodyState(str(s["name"]), int(s["handle"]), s["status"],
                                    pose[i, :4], pose[i, 4:],
                float("nan") if err is None else float(err), int(s["port_status"]),
                markers[at:at + n], bool(s["out_of_volume"])))
            at += n
        frame = Frame(int(header["frame"]), float(header["t_device_s"]),
                      int(header["t_host_ns"]), int(header["t_wall_ns"]), tuple(bodies), strays,
                      int(header["system_status"]), bool(header["gap"]),
                      dict(zip((str(v) for v in header["virtual"]), virtual)))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise BusError(f"frame message {header.get('seq')!r} is malformed "
                       f"({type(exc).__name__}: {exc})") from None
    (block,) = FrameBlock.of([frame])
    return int(header["seq"]), block
