"""Tracking replies, BX (binary) and TX (ASCII), parsed and encoded
(docs/combined-api.md sections 5.1 to 5.3).

Both give the same :class:`TrackingReply`. The device side (the simulator) encodes with the same
functions, so the two ends cannot drift apart. Every parse error is a
:class:`~.errors.ProtocolError` naming the byte offset in the reply body.

The order of markers inside the out-of-volume bit fields and the marker-information nibbles is
not pinned down by public sources: ``bit_order="first"`` (marker 1 in the first byte's low bits,
the default) or ``"last"`` (marker 1 in the last byte's low bits).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

from mocaplab.shared.errors import ProtocolError

OPT_TRANSFORM = 0x0001
OPT_TOOL_INFO = 0x0002
OPT_SINGLE_STRAY = 0x0004
OPT_MARKERS = 0x0008
OPT_OUT_OF_VOLUME = 0x0800
OPT_STRAYS = 0x1000
OPT_STRAYS_EXT = 0x2000
KNOWN_OPTIONS = (OPT_TRANSFORM | OPT_TOOL_INFO | OPT_SINGLE_STRAY | OPT_MARKERS
                 | OPT_OUT_OF_VOLUME | OPT_STRAYS | OPT_STRAYS_EXT)

HANDLE_VALID = 0x01
HANDLE_MISSING = 0x02
HANDLE_DISABLED = 0x04

STRAY_NONE = 0x00
STRAY_VALID = 0x01
STRAY_MISSING = 0x02
STRAY_OUT_OF_VOLUME = 0x08


_F8 = struct.Struct("<8f")
_II = struct.Struct("<II")
_F3 = struct.Struct("<3f")
Vec3 = tuple[float, float, float]


class ToolData(NamedTuple):
    """One port handle's part of a tracking reply; fields absent from the reply are None.
    (A named tuple: thousands are built per second on the receive path.)"""

    handle: int
    status: int
    quaternion: tuple[float, float, float, float] | None = None   # q0, qx, qy, qz
    translation_mm: Vec3 | None = None
    rms_error_mm: float | None = None
    port_status: int | None = None
    frame_number: int | None = None
    tool_info: int | None = None
    marker_info: tuple[int, ...] | None = None                    # 20 nibbles, markers A-T
    stray_status: int | None = None
    stray_mm: Vec3 | None = None
    markers_mm: tuple[Vec3, ...] | None = None
    markers_out_of_volume: tuple[bool, ...] | None = None


class TrackingReply(NamedTuple):
    tools: tuple[ToolData, ...]
    system_status: int = 0
    strays_mm: tuple[Vec3, ...] | None = None
    strays_out_of_volume: tuple[bool, ...] | None = None
    strays_extended: tuple[int, ...] | None = None


def check_options(options: int) -> None:
    if options & ~KNOWN_OPTIONS:
        raise ProtocolError(f"unknown reply option bits 0x{options & ~KNOWN_OPTIONS:04X}")
    if options & OPT_STRAYS_EXT and not options & OPT_STRAYS:
        raise ProtocolError("option 0x2000 needs 0x1000")


_XYZ = tuple(struct.Struct(f"<{3 * n}f") for n in range(256))  # n points, by count
_BYTE_BITS = tuple(tuple(bool(b >> i & 1) for i in range(8)) for b in range(256))


def _bits(data: bytes, n: int, order: str) -> tuple[bool, ...]:
    if order != "first":
        data = data[::-1]
    if len(data) == 1:
        return _BYTE_BITS[data[0]][:n]
    out: tuple[bool, ...] = ()
    for b in data:
        out += _BYTE_BITS[b]
    return out[:n]


def _pack_bits(flags: tuple[bool, ...], order: str) -> bytes:
    nb = (len(flags) + 7) // 8
    out = bytearray(nb)
    for i, f in enumerate(flags):
        if f:
            out[(i >> 3) if order == "first" else nb - 1 - (i >> 3)] |= 1 << (i & 7)
    return bytes(out)


_BYTE_NIBBLES = tuple((b & 0xF, b >> 4) for b in range(256))


def _nibbles(data: bytes, n: int, order: str) -> tuple[int, ...]:
    out: list[int] = []
    for b in (data if order == "first" else data[::-1]):
        out += _BYTE_NIBBLES[b]
    return tuple(out[:n])


def _pack_nibbles(values: tuple[int, ...], nbytes: int, order: str) -> bytes:
    out = bytearray(nbytes)
    for i, v in enumerate(values):
        j = (i >> 1) if order == "first" else nbytes - 1 - (i >> 1)
        out[j] |= (v & 0xF) << (4 * (i & 1))
    return bytes(out)


def _short(what: str, pos: int, need: int, have: int) -> ProtocolError:
    return ProtocolError(f"reply ends inside {what} ({max(0, have - pos)} of {need} bytes)",
                         offset=pos)


class ToolLayout(NamedTuple):
    """Where one handle's fields stand in a BX body (byte offsets, -1 where absent)."""

    handle: int
    status: int
    transform: int = -1          # 8 float32: q0 qx qy qz, tx ty tz, RMS error
    port_frame: int = -1         # port status and frame number, uint32 each
    tool_info: int = -1          # tool info byte (the 10 marker-information bytes follow)
    marker_info: tuple[int, ...] | None = None    # the 20 nibbles read there
    stray_status: int = -1
    stray: int = -1              # 3 float32
    n_markers: int = 0
    markers_oov: int = -1        # out-of-volume bits of the markers
    markers: int = -1            # 3 float32 per marker; -1 without option 0x0008


class BxLayout(NamedTuple):
    """A BX body's layout: every field's offset, and the bytes that decide it (``structure``:
    the handle count, each handle and status, marker information, stray statuses and counts).
    Bodies of the same length whose structure bytes are equal share the layout, so their
    values can be read for all of them at once (:func:`bx_groups` sorts them)."""

    size: int
    tools: tuple[ToolLayout, ...]
    n_strays: int = 0
    strays_oov: int = -1
    strays: int = -1             # -1 without option 0x1000
    strays_ext: int = -1
    system: int = 0
    structure: tuple[int, ...] = ()


def bx_layout(body: bytes, options: int, *, bit_order: str = "first") -> BxLayout:
    """The layout of a BX reply body (after the 6-byte header, without the body CRC); raises
    :class:`ProtocolError` naming the byte offset where the body cannot be what ``options``
    say."""
    check_options(options)
    data = body
    size = len(data)
    if size < 1:
        raise _short("the handle count", 0, 1, size)
    structure = [0]
    pos = 1
    want_t = options & OPT_TRANSFORM
    want_info = options & OPT_TOOL_INFO
    want_stray = options & OPT_SINGLE_STRAY
    want_markers = options & OPT_MARKERS
    oov_option = options & OPT_OUT_OF_VOLUME
    tools = []
    for _ in range(data[0]):
        if pos + 2 > size:
            raise _short("a handle header", pos, 2, size)
        handle, status = data[pos], data[pos + 1]
        if status not in (HANDLE_VALID, HANDLE_MISSING, HANDLE_DISABLED):
            raise ProtocolError(f"handle {handle:02X} status 0x{status:02X} is not valid (01), "
                                f"missing (02) or disabled (04)", offset=pos + 1)
        structure += (pos, pos + 1)
        pos += 2
        if status == HANDLE_DISABLED:
            tools.append(ToolLayout(handle, status))
            continue
        tr = pf = ti = sst = sp = mo = mp = -1
        minfo = None
        nm = 0
        if want_t:
            if status == HANDLE_VALID:
                if pos + 32 > size:
                    raise _short("a transform", pos, 32, size)
                tr = pos
                pos += 32
            if pos + 8 > size:
                raise _short("port status and frame number", pos, 8, size)
            pf = pos
            pos += 8
        if want_info:
            if pos + 11 > size:
                raise _short("tool and marker information", pos, 11, size)
            ti = pos
            minfo = _nibbles(data[pos + 1:pos + 11], 20, bit_order)
            structure += range(pos + 1, pos + 11)
            pos += 11
        if want_stray:
            if pos + 1 > size:
                raise _short("the single stray status", pos, 1, size)
            sst = pos
            structure.append(pos)
            st = data[pos]
            pos += 1
            if st == STRAY_VALID or (st & STRAY_OUT_OF_VOLUME and oov_option):
                if pos + 12 > size:
                    raise _short("the single stray", pos, 12, size)
                sp = pos
                pos += 12
        if want_markers:
            nm, mo, mp, pos = _point_layout(data, pos, size, "marker")
            structure.append(mo - 1)
        tools.append(ToolLayout(handle, status, tr, pf, ti, minfo, sst, sp, nm, mo, mp))
    ns = 0
    so = sp = se = -1
    if options & OPT_STRAYS:
        ns, so, sp, pos = _point_layout(data, pos, size, "stray")
        structure.append(so - 1)
        if options & OPT_STRAYS_EXT:
            ne = (ns + 1) >> 1
            if pos + ne > size:
                raise _short("extended stray status", pos, ne, size)
            se = pos
            pos += ne
    if pos + 2 > size:
        raise _short("the system status", pos, 2, size)
    system = pos
    pos += 2
    if pos != size:
        raise ProtocolError(f"{size - pos} byte(s) after the system status: the handle "
                            f"count or options do not match the reply", offset=pos)
    return BxLayout(size, tuple(tools), ns, so, sp, se, system, tuple(structure))


def _point_layout(data: bytes, pos: int, size: int, what: str) -> tuple[int, int, int, int]:
    """A count, its out-of-volume bits and that many 3-D points: (count, offset of the bits,
    offset of the points, next offset)."""
    if pos + 1 > size:
        raise _short(f"the {what} count", pos, 1, size)
    n = data[pos]
    nb = (n + 7) >> 3
    pos += 1
    if pos + nb + 12 * n > size:
        raise _short(f"{n} {what}s", pos, nb + 12 * n, size)
    return n, pos, pos + nb, pos + nb + 12 * n


def _points(data: bytes, n: int, oov_at: int, at: int, bit_order: str
            ) -> tuple[tuple[bool, ...], tuple[Vec3, ...]]:
    nb = (n + 7) >> 3
    if nb == 1 and bit_order == "first":
        oov = _BYTE_BITS[data[oov_at]][:n]
    else:
        oov = _bits(data[oov_at:oov_at + nb], n, bit_order)
    flat = _XYZ[n].unpack_from(data, at)
    return oov, tuple([flat[i:i + 3] for i in range(0, 3 * n, 3)])


def parse_bx(body: bytes, options: int, *, bit_order: str = "first") -> TrackingReply:
    """The body of a BX reply (after the 6-byte header, without the body CRC)."""
    lay = bx_layout(body, options, bit_order=bit_order)
    data = body
    f8, ii, f3 = _F8.unpack_from, _II.unpack_from, _F3.unpack_from
    tools = []
    for t in lay.tools:
        if t.status == HANDLE_DISABLED:
            tools.append(ToolData(t.handle, t.status))
            continue
        q = tr = err = ps = fn = info = sst = smm = mm = moov = None
        if t.transform >= 0:
            v = f8(data, t.transform)
            q, tr, err = v[:4], v[4:7], v[7]
        if t.port_frame >= 0:
            ps, fn = ii(data, t.port_frame)
        if t.tool_info >= 0:
            info = data[t.tool_info]
        if t.stray_status >= 0:
            sst = data[t.stray_status]
            if t.stray >= 0:
                smm = f3(data, t.stray)
        if t.markers >= 0:
            moov, mm = _points(data, t.n_markers, t.markers_oov, t.markers, bit_order)
        tools.append(ToolData(t.handle, t.status, q, tr, err, ps, fn, info, t.marker_info, sst,
                              smm, mm, moov))
    strays = strays_oov = strays_ext = None
    if lay.strays >= 0:
        strays_oov, strays = _points(data, lay.n_strays, lay.strays_oov, lay.strays, bit_order)
        if lay.strays_ext >= 0:
            ne = (lay.n_strays + 1) >> 1
            strays_ext = _nibbles(data[lay.strays_ext:lay.strays_ext + ne], lay.n_strays,
                                  bit_order)
    (system,) = struct.unpack_from("<H", data, lay.system)
    return TrackingReply(tuple(tools), system, strays, strays_oov, strays_ext)


# --- many BX bodies at once --------------------------------------------------------------------

class KnownLayouts:
    """The layouts met so far, by body size, each with its structure bytes: a body whose
    structure bytes match a known layout is not walked again."""

    LIMIT = 256

    def __init__(self) -> None:
        self.by_size: dict[int, list[tuple[BxLayout, np.ndarray, np.ndarray]]] = {}
        self.count = 0

    def add(self, lay: BxLayout, body: bytes) -> tuple[BxLayout, np.ndarray, np.ndarray]:
        """``lay``, the body it was walked from, kept: ``(layout, structure offsets, their
        bytes)``."""
        if self.count >= self.LIMIT:
            self.by_size.clear()
            self.count = 0
        at = np.asarray(lay.structure, dtype=np.intp)
        known = (lay, at, np.frombuffer(body, dtype=np.uint8)[at])
        self.by_size.setdefault(lay.size, []).append(known)
        self.count += 1
        return known


def bx_groups(bodies: list[bytes], options: int, *, bit_order: str = "first",
              known: KnownLayouts | None = None
              ) -> list[tuple[BxLayout, np.ndarray, np.ndarray]]:
    """BX bodies sorted into layouts: ``(layout, indices of the bodies, their bytes (k, size)
    uint8)`` each; raises :class:`ProtocolError` (naming the reply) for a body that is not a
    BX body under ``options``. ``known`` keeps the layouts met, for the next call (the options
    and bit order must stay the same)."""
    known = known if known is not None else KnownLayouts()
    out = []
    if len(bodies) == 1:
        sizes = [(len(bodies[0]), np.zeros(1, dtype=np.intp))]
    else:
        lengths = np.fromiter((len(b) for b in bodies), dtype=np.intp, count=len(bodies))
        sizes = [(int(size), np.flatnonzero(lengths == size)) for size in np.unique(lengths)]
    for size, index in sizes:
        rows = np.frombuffer(bodies[index[0]] if len(index) == 1 else
                             b"".join(bodies[i] for i in index), dtype=np.uint8
                             ).reshape(len(index), size)
        left = np.ones(len(index), dtype=bool)
        met_before = iter(list(known.by_size.get(size, ())))
        while left.any():
            met = next(met_before, None)
            if met is None:                 # a layout not met yet: walked once, then known
                first = int(np.argmax(left))
                try:
                    lay = bx_layout(bodies[index[first]], options, bit_order=bit_order)
                except ProtocolError as exc:
                    raise ProtocolError(f"reply {index[first] + 1} of {len(bodies)}: {exc}",
                                        offset=exc.offset) from None
                met = known.add(lay, bodies[index[first]])
            lay, at, values = met
            same = left & (rows[:, at] == values).all(axis=1)
            if same.any():
                out.append((lay, index[same], rows[same]))
                left &= ~same
    return out


def encode_bx(reply: TrackingReply, options: int, *, bit_order: str = "first") -> bytes:
    """The BX body for ``reply`` under ``options`` (what a device sends inside ``C4 A5``)."""
    check_options(options)
    out = bytearray([len(reply.tools)])
    for t in reply.tools:
        out += bytes([t.handle, t.status])
        if t.status == HANDLE_DISABLED:
            continue
        if options & OPT_TRANSFORM:
            if t.status == HANDLE_VALID:
                out += _F8.pack(*(t.quaternion or (1, 0, 0, 0)), *(t.translation_mm or (0, 0, 0)),
                                t.rms_error_mm or 0.0)
            out += _II.pack(t.port_status or 0, t.frame_number or 0)
        if options & OPT_TOOL_INFO:
            out.append(t.tool_info or 0)
            out += _pack_nibbles(t.marker_info or (), 10, bit_order)
        if options & OPT_SINGLE_STRAY:
            st = t.stray_status or STRAY_NONE
            out.append(st)
            if st == STRAY_VALID or (st & STRAY_OUT_OF_VOLUME and options & OPT_OUT_OF_VOLUME):
                out += _F3.pack(*(t.stray_mm or (0, 0, 0)))
        if options & OPT_MARKERS:
            markers = t.markers_mm or ()
            out.append(len(markers))
            oov = t.markers_out_of_volume or (False,) * len(markers)
            out += _pack_bits(tuple(oov), bit_order)
            for m in markers:
                out += _F3.pack(*m)
    if options & OPT_STRAYS:
        strays = reply.strays_mm or ()
        out.append(len(strays))
        out += _pack_bits(tuple(reply.strays_out_of_volume or (False,) * len(strays)), bit_order)
        for s in strays:
            out += _F3.pack(*s)
        if options & OPT_STRAYS_EXT:
            out += _pack_nibbles(tuple(reply.strays_extended or (0,) * len(strays)),
                                 (len(strays) + 1) // 2, bit_order)
    out += struct.pack("<H", reply.system_status)
    return bytes(out)


# --- TX (ASCII) ------------------------------------------------------------------------------

def _sfield(text: str, pos: int, width: int, scale: float, what: str) -> float:
    """A signed fixed-width decimal with an implied decimal point (``+10000`` / 10000 = 1)."""
    f = text[pos:pos + width]
    if len(f) != width or f[0] not in "+-" or not f[1:].isdigit():
        raise ProtocolError(f"{what} {f!r} is not a sign and {width - 1} digits", offset=pos)
    return int(f) / scale


def _hex(text: str, pos: int, width: int, what: str) -> int:
    f = text[pos:pos + width]
    if len(f) != width or any(ch not in "0123456789ABCDEFabcdef" for ch in f):
        raise ProtocolError(f"{what} {f!r} is not {width} hex digits", offset=pos)
    return int(f, 16)


def _fmt(value: float, width: int, scale: float) -> str:
    limit = 10 ** (width - 1) - 1
    v = int(round(value * scale))
    v = max(-limit, min(limit, v))
    return f"{'+' if v >= 0 else '-'}{abs(v):0{width - 1}d}"


def _xyz(text: str, pos: int, what: str) -> Vec3:
    return tuple(_sfield(text, pos + 7 * k, 7, 100.0, what) for k in range(3))  # type: ignore


def parse_tx(payload: str, options: int) -> TrackingReply:
    """The payload of a TX reply (without CRC and CR). Offsets in errors are into the payload."""
    check_options(options)
    n = _hex(payload, 0, 2, "handle count")
    pos = 2
    tools = []
    for _ in range(n):
        handle = _hex(payload, pos, 2, "handle")
        pos += 2
        fields: dict = {}
        status = HANDLE_VALID
        if payload.startswith("UNOCCUPIED", pos):
            pos += len("UNOCCUPIED")
            status = HANDLE_DISABLED
        elif payload.startswith("DISABLED", pos):
            pos += len("DISABLED")
            status = HANDLE_DISABLED
            if payload[pos:pos + 1] not in ("\n", ""):
                fields.update(port_status=_hex(payload, pos, 8, "port status"),
                              frame_number=_hex(payload, pos + 8, 8, "frame number"))
                pos += 16
        else:
            if options & OPT_TRANSFORM:
                if payload.startswith("MISSING", pos):
                    pos += len("MISSING")
                    status = HANDLE_MISSING
                else:
                    q = tuple(_sfield(payload, pos + 6 * k, 6, 10000.0, "quaternion")
                              for k in range(4))
                    t = _xyz(payload, pos + 24, "translation")
                    err = _sfield(payload, pos + 45, 6, 10000.0, "RMS error")
                    fields.update(quaternion=q, translation_mm=t, rms_error_mm=err)
                    pos += 51
                fields.update(port_status=_hex(payload, pos, 8, "port status"),
                              frame_number=_hex(payload, pos + 8, 8, "frame number"))
                pos += 16
            if options & OPT_TOOL_INFO:
                fields["tool_info"] = _hex(payload, pos, 2, "tool info")
                info = payload[pos + 2:pos + 22]
                if len(info) != 20 or any(ch not in "0123456789ABCDEFabcdef" for ch in info):
                    raise ProtocolError(f"marker info {info!r} is not 20 hex digits", offset=pos + 2)
                fields["marker_info"] = tuple(int(ch, 16) for ch in info)
                pos += 22
            if options & OPT_SINGLE_STRAY:
                if payload.startswith("MISSING", pos):
                    fields["stray_status"] = STRAY_MISSING
                    pos += len("MISSING")
                elif payload.startswith("DISABLED", pos):
                    fields["stray_status"] = STRAY_NONE
                    pos += len("DISABLED")
                else:
                    fields.update(stray_status=STRAY_VALID,
                                  stray_mm=_xyz(payload, pos, "stray position"))
                    pos += 21
        if payload[pos:pos + 1] != "\n":
            raise ProtocolError(f"expected a line feed after handle {handle:02X}, found "
                                f"{payload[pos:pos + 1]!r}", offset=pos)
        pos += 1
        tools.append(ToolData(handle, status, **fields))
    extra: dict = {}
    if options & OPT_STRAYS:
        ns = _hex(payload, pos, 2, "stray count")
        nh = (ns + 3) // 4
        bits = _hex(payload, pos + 2, nh, "stray out-of-volume bits") if nh else 0
        pos += 2 + nh
        pad = 4 * nh - ns
        oov = tuple(bool(bits >> (4 * nh - 1 - pad - i) & 1) for i in range(ns))
        strays = tuple(_xyz(payload, pos + 21 * k, "stray position") for k in range(ns))
        pos += 21 * ns
        extra.update(strays_mm=strays, strays_out_of_volume=oov)
    system = _hex(payload, pos, 4, "system status")
    pos += 4
    if pos != len(payload):
        raise ProtocolError(f"{len(payload) - pos} character(s) after the system status",
                            offset=pos)
    return TrackingReply(tuple(tools), system, **extra)


def encode_tx(reply: TrackingReply, options: int) -> str:
    """The TX payload for ``reply`` under ``options`` (before the CRC)."""
    check_options(options)
    parts = [f"{len(reply.tools):02X}"]
    for t in reply.tools:
        parts.append(f"{t.handle:02X}")
        if t.status == HANDLE_DISABLED:
            parts.append("DISABLED\n")
            continue
        if options & OPT_TRANSFORM:
            if t.status == HANDLE_VALID:
                q = t.quaternion or (1.0, 0.0, 0.0, 0.0)
                tr = t.translation_mm or (0.0, 0.0, 0.0)
                parts.append("".join(_fmt(v, 6, 10000.0) for v in q)
                             + "".join(_fmt(v, 7, 100.0) for v in tr)
                             + _fmt(t.rms_error_mm or 0.0, 6, 10000.0))
            else:
                parts.append("MISSING")
            parts.append(f"{t.port_status or 0:08X}{t.frame_number or 0:08X}")
        if options & OPT_TOOL_INFO:
            info = (tuple(t.marker_info or ()) + (0,) * 20)[:20]
            parts.append(f"{t.tool_info or 0:02X}" + "".join(f"{v:X}" for v in info))
        if options & OPT_SINGLE_STRAY:
            if t.stray_status == STRAY_VALID and t.stray_mm is not None:
                parts.append("".join(_fmt(v, 7, 100.0) for v in t.stray_mm))
            else:
                parts.append("MISSING" if t.stray_status == STRAY_MISSING else "DISABLED")
        parts.append("\n")
    if options & OPT_STRAYS:
        strays = reply.strays_mm or ()
        ns = len(strays)
        nh = (ns + 3) // 4
        oov = reply.strays_out_of_volume or (False,) * ns
        bits = 0
        for i, f in enumerate(oov):
            if f:
                bits |= 1 << (4 * nh - 1 - (4 * nh - ns) - i)
        parts.append(f"{ns:02X}" + (f"{bits:0{nh}X}" if nh else ""))
        parts += ["".join(_fmt(v, 7, 100.0) for v in s) for s in strays]
    parts.append(f"{reply.system_status:04X}")
    return "".join(parts)
