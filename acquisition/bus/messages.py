"""The frame bus's messages, one codec for each (schema in docs/bus.md).

A message is ``[topic, header, *buffers]``: the topic with its terminating dot (``frame.``,
``status.``, ``angles.``, ``event.``), a small versioned JSON header, then raw little-endian
float64 arrays described by the header. This module writes and reads the ``frame.`` message and
the JSON-only ``status.`` and ``event.`` messages, and checks every header's topic and schema
(:func:`header_of`); :mod:`.angles` does the same for ``angles.``. Nothing else parses a header.
"""

from __future__ import annotations

import json
import math

import numpy as np

from mocaplab.common import MocapError

from ..protocol.frame import BodyState, Frame

SCHEMA = 1
TOPIC_FRAME = b"frame."
TOPIC_STATUS = b"status."
TOPIC_ANGLES = b"angles."
TOPIC_EVENT = b"event."
TOPICS = (TOPIC_FRAME, TOPIC_STATUS, TOPIC_ANGLES, TOPIC_EVENT)
_F8 = np.dtype("<f8")


class BusError(MocapError):
    """A frame-bus message that cannot be sent or decoded, or a bus socket that cannot be set up."""


def encode_frame(frame: Frame, seq: int) -> list[bytes]:
    """``frame.`` message parts for ``frame`` with sequence number ``seq``."""
    bodies = frame.bodies
    pose = np.empty((len(bodies), 7), dtype=_F8)
    for i, b in enumerate(bodies):
        pose[i, :4] = b.quaternion
        pose[i, 4:] = b.translation_mm
    markers = np.concatenate([b.markers_mm for b in bodies]).astype(_F8) if bodies \
        else np.empty((0, 3), dtype=_F8)
    virtual_names = list(frame.virtual_mm)
    virtual = np.array([frame.virtual_mm[n] for n in virtual_names], dtype=_F8).reshape(-1, 3)
    strays = np.asarray(frame.strays_mm, dtype=_F8).reshape(-1, 3)
    header = {
        "v": SCHEMA, "seq": seq, "frame": frame.frame_number, "t_device_s": frame.t_device_s,
        "t_host_ns": frame.t_host_ns, "t_wall_ns": frame.t_wall_ns, "gap": frame.gap,
        "system_status": frame.system_status,
        "bodies": [{"name": b.name, "handle": b.handle, "status": b.status,
                    "port_status": b.port_status, "error_mm": _json_float(b.fit_error_mm),
                    "n_markers": len(b.markers_mm), "out_of_volume": b.out_of_volume}
                   for b in bodies],
        "virtual": virtual_names, "n_strays": len(strays),
    }
    return [TOPIC_FRAME, json.dumps(header, separators=(",", ":")).encode(),
            pose.tobytes(), markers.tobytes(), virtual.tobytes(), strays.tobytes()]


def _json_float(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def _array(buf: bytes, rows: int, cols: int, what: str) -> np.ndarray:
    if len(buf) != rows * cols * 8:
        raise BusError(f"{what} buffer holds {len(buf)} bytes, the header says "
                       f"{rows} x {cols} float64")
    return np.frombuffer(buf, dtype=_F8).reshape(rows, cols)


MAX_WHOLE = 2**63 - 1      # sequence numbers, frame numbers and clocks in ns fit an int64
_STAMPS = {TOPIC_FRAME: ("frame", "t_host_ns", "t_wall_ns"), TOPIC_ANGLES: ("frame", "t_host_ns")}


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
    if version != SCHEMA:
        raise BusError(f"{parts[0].decode()} header schema {version!r} is not {SCHEMA}")
    event_int(header, "seq")
    stamps = _STAMPS.get(parts[0])
    if stamps is not None:
        for key in stamps:
            event_int(header, key)
        t = header.get("t_device_s")
        if type(t) not in (int, float) or not math.isfinite(t):
            raise BusError(f"message {header['seq']}: t_device_s {t!r} is not a finite number")
    return header


def decode_frame(parts: list[bytes], header: dict | None = None) -> tuple[int, Frame]:
    """``(seq, Frame)`` from ``frame.`` message parts (``header``: theirs, already decoded)."""
    if header is None:
        header = header_of(parts)
    if parts[0] != TOPIC_FRAME or len(parts) != 6:
        raise BusError(f"a frame message has 6 parts, got {len(parts)} on {parts[0]!r}")
    specs = header["bodies"]
    # one writable copy per buffer; bodies and virtual markers are views into it
    pose = _array(parts[2], len(specs), 7, "pose").copy()
    total = sum(int(s["n_markers"]) for s in specs)
    markers = _array(parts[3], total, 3, "markers").copy()
    virtual = _array(parts[4], len(header["virtual"]), 3, "virtual marker").copy()
    strays = _array(parts[5], int(header["n_strays"]), 3, "stray").copy()
    bodies = []
    at = 0
    for i, s in enumerate(specs):
        n = int(s["n_markers"])
        err = s["error_mm"]
        bodies.append(BodyState(s["name"], int(s["handle"]), s["status"], pose[i, :4],
                                pose[i, 4:], float("nan") if err is None else float(err),
                                int(s["port_status"]), markers[at:at + n],
                                bool(s["out_of_volume"])))
        at += n
    frame = Frame(int(header["frame"]), float(header["t_device_s"]), int(header["t_host_ns"]),
                  int(header["t_wall_ns"]), tuple(bodies), strays,
                  int(header["system_status"]), bool(header["gap"]),
                  dict(zip(header["virtual"], virtual)))
    return int(header["seq"]), frame


def frame_marker_values(parts: list[bytes], header: dict
                        ) -> tuple[tuple[tuple[str, int], ...], tuple[str, ...], np.ndarray]:
    """A ``frame.`` message's markers without building a :class:`Frame` (the recorder's rows):
    the bodies as ``(name, n_markers)``, the virtual markers' names, and every marker's x y z
    as one flat float64 array, the bodies' markers first, then the virtual ones. Raises
    :class:`BusError` for a malformed message."""
    try:
        bodies = tuple((str(s["name"]), int(s["n_markers"])) for s in header["bodies"])
        virtual = tuple(str(v) for v in header["virtual"])
        flat = np.frombuffer(parts[3] + parts[4], dtype=_F8)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise BusError(f"frame message {header.get('seq')!r} is malformed "
                       f"({type(exc).__name__}: {exc})") from None
    size = 3 * (sum(n for _, n in bodies) + len(virtual))
    if len(flat) != size:
        raise BusError(f"frame message {header.get('seq')!r}: {len(flat)} marker values, "
                       f"its header says {size}")
    return bodies, virtual, flat


def encode_json(topic: bytes, seq: int, payload: dict) -> list[bytes]:
    """A ``status.`` or ``event.`` message: the header carries the payload."""
    return [topic, json.dumps({"v": SCHEMA, "seq": seq, **payload},
                              separators=(",", ":")).encode()]
