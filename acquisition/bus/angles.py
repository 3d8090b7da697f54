"""The ``angles.`` message: the live monitor's joint angles of one frame (schema in docs/bus.md).

``[b"angles.", header, values]``: the header carries ``v`` (the bus schema), ``seq``, ``frame``,
``t_device_s``, ``t_host_ns``, ``joints``, ``components``, ``reduced`` (the bodies posed from
fewer markers than they have, their missing ones rebuilt by rigid fit) and ``strikes`` (the foot
strikes confirmed at this frame, each ``{"side", "frame", "t_device_s"}`` of the heel's furthest
lead); the last two are absent in messages of earlier versions (read as none). ``values`` is
float64 little-endian ``(joints, components)`` degrees, NaN where a joint cannot be computed.
The monitor writes it with :func:`encode_angles`, the dashboard (and anyone) reads it with
:func:`decode_angles`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .messages import SCHEMA, TOPIC_ANGLES, BusError, header_of

_F8 = np.dtype("<f8")


@dataclass(frozen=True)
class Angles:
    """One frame's joint angles as the monitor published them."""

    seq: int
    frame: int
    t_device_s: float
    t_host_ns: int
    joints: tuple[str, ...]
    components: tuple[str, ...]
    values: np.ndarray          # (joints, components) degrees, NaN where not computed
    reduced: tuple[str, ...] = ()   # bodies posed from fewer markers than they have
    strikes: tuple[tuple[str, int, float], ...] = ()   # (side, frame, t_device_s) confirmed now


def encode_angles(seq: int, frame: int, t_device_s: float, t_host_ns: int,
                  joints: list[str] | tuple[str, ...], components: list[str] | tuple[str, ...],
                  values: np.ndarray, reduced: tuple[str, ...] = (),
                  strikes: tuple[tuple[str, int, float], ...] = ()) -> list[bytes]:
    """The message parts of one frame's angles ``values`` ``(joints, components)``."""
    header = {"v": SCHEMA, "seq": seq, "frame": frame, "t_device_s": t_device_s,
              "t_host_ns": t_host_ns, "joints": list(joints), "components": list(components),
              "reduced": list(reduced),
              "strikes": [{"side": a, "frame": b, "t_device_s": c} for a, b, c in strikes]}
    return [TOPIC_ANGLES, json.dumps(header, separators=(",", ":")).encode(),
            np.ascontiguousarray(values, dtype=_F8).tobytes()]


def decode_angles(parts: list[bytes]) -> Angles:
    """An ``angles.`` message; raises :class:`BusError` for anything else or anything
    malformed (topic, schema, header fields, the buffer's size)."""
    header = header_of(parts)
    if parts[0] != TOPIC_ANGLES or len(parts) != 3:
        raise BusError(f"an angles message has 3 parts, got {len(parts)} on {parts[0]!r}")
    try:
        joints = tuple(str(j) for j in header["joints"])
        comps = tuple(str(c) for c in header["components"])
        reduced = header.get("reduced", [])
        if not isinstance(reduced, list):
            raise TypeError(f"reduced is {type(reduced).__name__}, not a list")
        reduced = tuple(str(b) for b in reduced)
        strikes = tuple((str(k["side"]), int(k["frame"]), float(k["t_device_s"]))
                        for k in header.get("strikes", []))
        angles = Angles(int(header["seq"]), int(header["frame"]), float(header["t_device_s"]),
                        int(header["t_host_ns"]), joints, comps, np.empty(0))
    except (KeyError, TypeError, ValueError) as exc:
        raise BusError(f"angles header is malformed ({type(exc).__name__}: {exc})") from None
    if len(parts[2]) != 8 * len(joints) * len(comps):
        raise BusError(f"angles buffer holds {len(parts[2])} bytes, the header says "
                       f"{len(joints)} x {len(comps)} float64")
    values = np.frombuffer(parts[2], dtype=_F8).reshape(len(joints), len(comps))
    return Angles(angles.seq, angles.frame, angles.t_device_s, angles.t_host_ns, joints, comps,
                  values, reduced, strikes)
