"""BX2 replies in NDI's General Binary Format (docs/combined-api.md section 5.5): the
frame, 6D and 3D components, parsed and encoded; other components are passed over by size.

GBF: u16 version, u16 component count, then components with a 12-byte header (u16 type,
u32 size including the header, u16 item format, u32 item count). A frame component holds frame
type, sequence index, status, frame number and time stamp, then a nested GBF.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from .errors import ProtocolError

TYPE_FRAME = 0x0001
TYPE_6D = 0x0002
TYPE_3D = 0x0003
STATUS_6D_MISSING = 0x0100
STRAYS_HANDLE = 0xFFFF

_GBF = struct.Struct("<HH")
_COMP = struct.Struct("<HIHI")
_FRAME = struct.Struct("<BBHIII")
_6D = struct.Struct("<HH")
_8F = struct.Struct("<8f")
_3D_HEAD = struct.Struct("<HH")
_3D_MARKER = struct.Struct("<BBH3f")


@dataclass(frozen=True)
class Tool6D:
    handle: int
    status: int
    quaternion: tuple[float, float, float, float] | None = None
    translation_mm: tuple[float, float, float] | None = None
    rms_error_mm: float | None = None

    @property
    def missing(self) -> bool:
        return bool(self.status & STATUS_6D_MISSING)


@dataclass(frozen=True)
class Marker3D:
    status: int
    index: int
    position_mm: tuple[float, float, float]


@dataclass(frozen=True)
class Frame2:
    """One frame component of a BX2 reply."""

    frame_type: int
    sequence: int
    status: int
    frame_number: int
    seconds: int
    nanoseconds: int
    tools: tuple[Tool6D, ...] = ()
    markers: dict[int, tuple[Marker3D, ...]] = field(default_factory=dict)  # by handle


def _components(data: bytes, start: int, end: int):
    if start + 4 > end:
        raise ProtocolError("reply ends inside a GBF header", offset=start)
    version, count = _GBF.unpack_from(data, start)
    pos = start + 4
    for _ in range(count):
        if pos + 12 > end:
            raise ProtocolError("reply ends inside a component header", offset=pos)
        ctype, size, fmt, items = _COMP.unpack_from(data, pos)
        if size < 12 or pos + size > end:
            raise ProtocolError(f"component size {size} does not fit the reply", offset=pos + 2)
        yield ctype, fmt, items, pos + 12, pos + size
        pos += size
    if pos != end:
        raise ProtocolError(f"{end - pos} byte(s) after the last component", offset=pos)


def parse_bx2(body: bytes) -> list[Frame2]:
    """The frames of a BX2 reply body."""
    frames = []
    for ctype, _fmt, _items, a, b in _components(body, 0, len(body)):
        if ctype != TYPE_FRAME:
            continue
        if a + _FRAME.size > b:
            raise ProtocolError("frame component too short", offset=a)
        ftype, seq, status, number, sec, nsec = _FRAME.unpack_from(body, a)
        tools: list[Tool6D] = []
        markers: dict[int, tuple[Marker3D, ...]] = {}
        for ctype2, _f2, items, c, d in _components(body, a + _FRAME.size, b):
            pos = c
            if ctype2 == TYPE_6D:
                for _ in range(items):
                    if pos + 4 > d:
                        raise ProtocolError("6D item cut short", offset=pos)
                    handle, st = _6D.unpack_from(body, pos)
                    pos += 4
                    if st & STATUS_6D_MISSING:
                        tools.append(Tool6D(handle, st))
                        continue
                    if pos + 32 > d:
                        raise ProtocolError("6D transform cut short", offset=pos)
                    q0, qx, qy, qz, tx, ty, tz, err = _8F.unpack_from(body, pos)
                    pos += 32
                    tools.append(Tool6D(handle, st, (q0, qx, qy, qz), (tx, ty, tz), err))
            elif ctype2 == TYPE_3D:
                for _ in range(items):
                    if pos + 4 > d:
                        raise ProtocolError("3D item cut short", offset=pos)
                    handle, n = _3D_HEAD.unpack_from(body, pos)
                    pos += 4
                    if pos + 16 * n > d:
                        raise ProtocolError(f"3D item of {n} markers cut short", offset=pos)
                    ms = []
                    for _ in range(n):
                        st, _res, idx, x, y, z = _3D_MARKER.unpack_from(body, pos)
                        ms.append(Marker3D(st, idx, (x, y, z)))
                        pos += 16
                    markers[handle] = tuple(ms)
            else:
                continue
            if pos != d:
                raise ProtocolError(f"{d - pos} byte(s) left in a component", offset=pos)
        frames.append(Frame2(ftype, seq, status, number, sec, nsec, tuple(tools), markers))
    return frames


def _component(ctype: int, items: int, payload: bytes, fmt: int = 0) -> bytes:
    return _COMP.pack(ctype, 12 + len(payload), fmt, items) + payload


def encode_bx2(frames: list[Frame2], *, version: int = 1) -> bytes:
    comps = []
    for f in frames:
        inner = []
        if f.tools:
            payload = bytearray()
            for t in f.tools:
                payload += _6D.pack(t.handle, t.status)
                if not t.missing:
                    payload += _8F.pack(*(t.quaternion or (1, 0, 0, 0)),
                                        *(t.translation_mm or (0, 0, 0)), t.rms_error_mm or 0.0)
            inner.append(_component(TYPE_6D, len(f.tools), bytes(payload)))
        if f.markers:
            payload = bytearray()
            for handle, ms in f.markers.items():
                payload += _3D_HEAD.pack(handle, len(ms))
                for m in ms:
                    payload += _3D_MARKER.pack(m.status, 0, m.index, *m.position_mm)
            inner.append(_component(TYPE_3D, len(f.markers), bytes(payload)))
        nested = _GBF.pack(version, len(inner)) + b"".join(inner)
        head = _FRAME.pack(f.frame_type, f.sequence, f.status, f.frame_number, f.seconds,
                           f.nanoseconds)
        comps.append(_component(TYPE_FRAME, 1, head + nested))
    return _GBF.pack(version, len(comps)) + b"".join(comps)
