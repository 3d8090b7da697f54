"""The ``angles.`` message: the live monitor's joint angles of one or more consecutive frames
(schema in docs/bus.md).

``[b"angles.", header, stamps, values]``: the header carries ``v`` (the bus schema), ``seq`` (the
first frame's: each frame has one), ``n`` (frames), the first frame's ``frame``,
``t_device_s`` and ``t_host_ns``, ``joints``, ``components``, ``reduced`` (the bodies posed from
fewer markers than they have, their missing ones rebuilt by rigid fit, in any of the frames) and
``strikes`` (the foot strikes confirmed at these frames, each ``{"side", "frame", "t_device_s"}``
of the heel's furthest lead). ``stamps`` is int64 little-endian ``(n, 2)``: each frame's number
and ``t_host_ns``; ``values`` float64 ``(n, 1 + joints x components)``: each frame's
``t_device_s`` then its angles in degrees, NaN where a joint cannot be computed. A schema-1
message (one frame, ``[topic, header, values]``) is still read. The monitor writes it with
:func:`encode_angles`, the dashboard (and anyone) reads it with :func:`decode_angles`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from mocaplab.shared.errors import BusError

from .messages import BUS_SCHEMA, TOPIC_ANGLES, buffer_array, header_of

_F8 = np.dtype("<f8")
_I8 = np.dtype("<i8")


@dataclass(frozen=True)
class Angles:
    """Consecutive frames' joint angles as the monitor published them."""

    seq: int                    # the first frame's
    frame: np.ndarray           # (n,) device frame numbers
    t_device_s: np.ndarray      # (n,)
    t_host_ns: np.ndarray       # (n,)
    joints: tuple[str, ...]
    components: tuple[str, ...]
    values: np.ndarray          # (n, joints, components) degrees, NaN where not computed
    reduced: tuple[str, ...] = ()   # bodies posed from fewer markers than they have
    strikes: tuple[tuple[str, int, float], ...] = ()   # (side, frame, t_device_s) confirmed now


def encode_angles(seq: int, frame, t_device_s, t_host_ns,
                  joints: list[str] | tuple[str, ...], components: list[str] | tuple[str, ...],
                  values: np.ndarray, reduced: tuple[str, ...] = (),
                  strikes: tuple[tuple[str, int, float], ...] = ()) -> list[bytes]:
    """The message parts of the angles ``values`` ``(n, joints, components)`` of ``n`` frames
    (``frame``, ``t_device_s``, ``t_host_ns``: one each, or a number for a single frame)."""
    frames = np.atleast_1d(np.asarray(frame, dtype=np.int64))
    n = len(frames)
    stamps = np.empty((n, 2), dtype=_I8)
    stamps[:, 0], stamps[:, 1] = frames, t_host_ns
    floats = np.empty((n, 1 + len(joints) * len(components)), dtype=_F8)
    floats[:, 0] = t_device_s
    floats[:, 1:] = np.asarray(values, dtype=_F8).reshape(n, -1)
    header = {"v": BUS_SCHEMA, "seq": seq, "n": n, "frame": int(frames[0]),
              "t_device_s": float(floats[0, 0]), "t_host_ns": int(stamps[0, 1]),
              "joints": list(joints), "components": list(components), "reduced": list(reduced),
              "strikes": [{"side": a, "frame": b, "t_device_s": c} for a, b, c in strikes]}
    return [TOPIC_ANGLES, json.dumps(header, separators=(",", ":")).encode(), stamps.tobytes(),
            floats.tobytes()]


def decode_angles(parts: list[bytes]) -> Angles:
    """An ``angles.`` message; raises :class:`BusError` for anything else or anything
    malformed (topic, schema, header fields, the buffers' sizes)."""
    header = header_of(parts)
    v1 = header["v"] == 1
    if parts[0] != TOPIC_ANGLES or len(parts) != (3 if v1 else 4):
        raise BusError(f"an angles message has {3 if v1 else 4} parts, got {len(parts)} on "
                       f"{parts[0]!r}")
    try:
        joints = tuple(str(j) for j in header["joints"])
        comps = tuple(str(c) for c in header["components"])
        reduced = header.get("reduced", [])
        if not isinstance(reduced, list):
            raise TypeError(f"reduced is {type(reduced).__name__}, not a list")
        reduced = tuple(str(b) for b in reduced)
        strikes = tuple((str(k["side"]), int(k["frame"]), float(k["t_device_s"]))
                        for k in header.get("strikes", []))
    except (KeyError, TypeError, ValueError) as exc:
        raise BusError(f"angles header is malformed ({type(exc).__name__}: {exc})") from None
    width = len(joints) * len(comps)
    if v1:
        stamps = np.array([[header["frame"], header["t_host_ns"]]], dtype=np.int64)
        floats = np.concatenate([[header["t_device_s"]],
                                 buffer_array(parts[2], 1, width, "angles")[0]])[None]
    else:
        stamps = buffer_array(parts[2], header["n"], 2, "angles stamps", _I8)
        floats = buffer_array(parts[3], header["n"], 1 + width, "angles")
    return Angles(int(header["seq"]), stamps[:, 0], floats[:, 0], stamps[:, 1], joints, comps,
                  floats[:, 1:].reshape(len(stamps), len(joints), len(comps)), reduced, strikes)

