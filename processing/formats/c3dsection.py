"""A C3D file's parameter section read by mocaplab itself, so that the counts and rates the rest
of the file is laid out by are checked before ezc3d sees them (docs/formats.md, "Refusals").

ezc3d trusts ``POINT:USED``, ``ANALOG:USED`` and ``ANALOG:RATE`` to size what it allocates: a
negative channel count, 32,767 channels in a frame of ten words, or a NaN rate make it fail
with its own internals as the message (``vector::_M_default_append``) and the trial is lost.
This reader is bounded by the section's bytes (every record is checked against the section's
end), never allocates more than the section holds, and returns the parameters in ezc3d's
shape: a group, a name, ``{"type", "value"}``, the value an array of the parameter's
dimensions (first index fastest, as stored) or a list of text.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocaplab.shared.rates import rate_problem

BLOCK = 512
INTEL, DEC, MIPS = 1, 2, 3
TYPE_BYTES = {-1: 1, 1: 1, 2: 2, 4: 4}


class SectionProblem(ValueError):
    """The parameter section cannot be read; the message says where in a line."""


def processor(section: bytes) -> int:
    """The processor type the parameter section's fourth byte names (83 + 1, 2 or 3)."""
    kind = section[3] - 83 if len(section) >= 4 else INTEL
    return kind if kind in (INTEL, DEC, MIPS) else INTEL


def floats(raw: bytes, kind: int) -> np.ndarray:
    """IEEE or DEC (VAX F) single floats as float64."""
    if kind == MIPS:
        return np.frombuffer(raw, ">f4").astype(float)
    if kind == DEC:                # the two 16-bit halves swapped, an exponent bias of 2 more
        b = np.frombuffer(raw, np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
        return np.ascontiguousarray(b).view("<f4").ravel().astype(float) / 4.0
    return np.frombuffer(raw, "<f4").astype(float)


def words(raw: bytes, kind: int) -> np.ndarray:
    return np.frombuffer(raw, ">i2" if kind == MIPS else "<i2")


def _value(kind: int, code: int, dims: list[int], raw: bytes) -> Any:
    if code == -1:
        text = raw.decode("latin-1")
        if len(dims) <= 1:
            return [text]
        width = dims[0]
        count = int(np.prod(dims[1:], dtype=np.int64))
        return [text[i * width:(i + 1) * width] for i in range(count)] if width else [""] * count
    if code == 1:
        flat = np.frombuffer(raw, np.int8).astype(float)
    elif code == 2:
        flat = words(raw, kind).astype(float)
    else:
        flat = floats(raw, kind)
    return flat.reshape(dims or [1], order="F") if flat.size else flat


def read_parameters(data: bytes, start: int, kind: int | None = None) -> dict[str, dict[str, Any]]:
    """The parameters of the section at byte ``start`` of ``data`` (a file's bytes),
    ``{group: {name: {"type": code, "value": value, "offset": the value's first byte}}}``;
    raises :class:`SectionProblem` naming the byte at fault."""
    head = data[start:start + 4]
    if len(head) < 4:
        raise SectionProblem(f"the parameter section at byte {start:,} is past the file's end")
    kind = processor(head) if kind is None else kind
    end = len(data)           # not the block count byte 2 claims: writers get it wrong, and
    # ezc3d follows the records' offsets to the last one, as mocaplab does
    groups: dict[int, str] = {}
    found: list[tuple[int, str, dict[str, Any]]] = []
    at = start + 4
    unpack_h = ">h" if kind == MIPS else "<h"
    while at + 2 <= end:
        n, ident = struct.unpack_from("bb", data, at)
        if n == 0:
            break
        name_end = at + 2 + abs(n)
        if name_end + 2 > end:
            raise SectionProblem(f"the parameter record at byte {at:,} runs past the section")
        name = data[at + 2:name_end].decode("latin-1")
        (offset,) = struct.unpack_from(unpack_h, data, name_end)
        body = name_end + 2
        if ident < 0:
            groups[-ident] = name
        else:
            if body + 2 > end:
                raise SectionProblem(f"parameter {name} at byte {at:,} runs past the section")
            code, ndims = struct.unpack_from("bB", data, body)
            if code not in TYPE_BYTES:
                raise SectionProblem(f"parameter {name} at byte {at:,} has type {code} "
                                     f"(-1, 1, 2 or 4)")
            dims = list(data[body + 2:body + 2 + ndims])
            size = TYPE_BYTES[code] * int(np.prod(dims, dtype=np.int64)) if dims else \
                TYPE_BYTES[code]
            first = body + 2 + ndims
            if first + size > end:
                raise SectionProblem(f"parameter {name} at byte {at:,} claims {size:,} bytes "
                                     f"past the section's end")
            found.append((ident, name, {"type": code, "offset": first,
                                        "value": _value(kind, code, dims, data[first:first + size])}))
        if offset <= 0:
            break
        at = name_end + offset
    out: dict[str, dict[str, Any]] = {g: {} for g in groups.values()}
    for ident, name, p in found:
        out.setdefault(groups.get(ident, f"GROUP{ident}"), {})[name] = p
    return out


@dataclass(frozen=True)
class Screen:
    """What a file's parameter section says before ezc3d reads the file.

    ``trial`` refuses the file (its points cannot be laid out); ``analog`` refuses only its
    analog channels, and so its plates: the points are then read from the data section by the
    header's layout, and ezc3d is handed the file with ``patches`` applied (``(byte, bytes)``:
    ``ANALOG:USED`` 0 and a finite ``ANALOG:RATE``), so that it reads the parameters without
    choking on the claims it would trust."""

    trial: str | None = None
    analog: str | None = None
    patches: tuple[tuple[int, bytes], ...] = ()


def _number(params: dict, group: str, name: str) -> tuple[float | None, dict | None]:
    p = params.get(group, {}).get(name)
    v = p["value"] if p else None
    if not isinstance(v, np.ndarray) or v.size == 0:
        return None, None
    return float(v.ravel(order="F")[0]), p


def _zero(p: dict) -> tuple[int, bytes]:
    return p["offset"], bytes(TYPE_BYTES[p["type"]])


def screen(params: dict, *, points: int, analog_words: int, rate_bytes: bytes) -> Screen:
    """Check the counts and rates ezc3d lays a file out by: ``POINT:USED`` against the header's
    ``points`` a frame, ``ANALOG:USED`` against its ``analog_words`` a frame, ``POINT:RATE``
    and ``ANALOG:RATE``; ``rate_bytes`` is a finite rate as the file stores a float (the
    header's), put in place of an ``ANALOG:RATE`` that is none."""
    used, _ = _number(params, "POINT", "USED")
    if used is not None and used < 0 and used + 65536 == points:
        used = points                    # past 32,767 points, a writer's unsigned word
    if points and used is not None and not (np.isfinite(used) and used == int(used)
                                            and 0 <= used <= points):
        return Screen(trial=f"POINT:USED {used:g} is not a count of the points the header's "
                            f"frames hold ({points})")
    rate, _ = _number(params, "POINT", "RATE")
    if rate is not None and rate_problem(rate):
        return Screen(trial=f"point rate (POINT:RATE): {rate_problem(rate)}")
    channels, used_p = _number(params, "ANALOG", "USED")
    analog_rate, rate_p = _number(params, "ANALOG", "RATE")
    problem = None
    if channels is not None and not (np.isfinite(channels) and channels == int(channels)
                                     and channels >= 0):
        problem = f"ANALOG:USED {channels:g} is not a count of channels"
    elif channels and (analog_words % int(channels) or analog_words < channels):
        problem = (f"ANALOG:USED {channels:g} channels do not fit the header's {analog_words} "
                   f"analog samples a frame")
    elif analog_rate is not None and not (np.isfinite(analog_rate) and analog_rate > 0):
        problem = f"ANALOG:RATE {analog_rate:g} is not a rate"
    if problem is None:
        return Screen()
    patches = [_zero(used_p)] if used_p is not None else []
    if rate_p is not None and rate_p["type"] == 4:
        patches.append((rate_p["offset"], rate_bytes))
    return Screen(analog=problem, patches=tuple(patches))
