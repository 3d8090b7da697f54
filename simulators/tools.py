"""Tool definition files (``.rom``) as the simulator understands them.

The layout of NDI's tool definition files is not public beyond what
docs/combined-api.md section 4.4 derives: ``NDI\\0``, a little-endian 16-bit checksum at
bytes 4-5 equal to the byte sum of offsets 8 to the end, bytes 6-7 zero, ``NDI`` at 0x244 and the
part number at 0x250. mocaplab's tool files keep those rules and add, in bytes that real files
use for their own geometry, the body's marker geometry, so the simulator can tell which body a
loaded file describes:

| offset | content |
| --- | --- |
| 0x008 | ``MOCAPLAB`` |
| 0x010 | u8 marker count n (at most 20) |
| 0x014 | n x 3 float32, marker positions in the body frame (mm) |
| 0x244 | ``NDI`` |
| 0x250 | part number: the body name, NUL padded (20 bytes) |
"""

from __future__ import annotations

import struct

import numpy as np

ROM_SIZE = 752
ROM_MAGIC = b"NDI\x00"
MOCAPLAB = b"MOCAPLAB"


def rom_checksum(data: bytes | bytearray) -> int:
    return sum(data[8:]) & 0xFFFF


def make_rom(name: str, geometry_mm: np.ndarray) -> bytes:
    """A tool definition file for a body ``name`` with markers ``(n, 3)`` in its frame."""
    geometry_mm = np.asarray(geometry_mm, dtype=float)
    n = len(geometry_mm)
    if not (3 <= n <= 20 or n == 0):
        raise ValueError(f"a tool needs 3 to 20 markers (or none: a wired sensor), got {n}")
    raw = name.encode("ascii")
    if len(raw) > 20:
        raise ValueError(f"tool name {name!r} is longer than 20 characters")
    rom = bytearray(ROM_SIZE)
    rom[0:4] = ROM_MAGIC
    rom[8:16] = MOCAPLAB
    rom[0x10] = n
    struct.pack_into(f"<{3 * n}f", rom, 0x14, *geometry_mm.ravel().tolist())
    rom[0x244:0x247] = b"NDI"
    rom[0x250:0x250 + len(raw)] = raw
    struct.pack_into("<H", rom, 4, rom_checksum(rom))
    return bytes(rom)


def check_rom(data: bytes) -> str | None:
    """None when ``data`` is a well-formed tool file, else what is wrong with it."""
    if len(data) < 0x264 or data[:4] != ROM_MAGIC:
        return "not an NDI tool definition (no NDI header)"
    (stored,) = struct.unpack_from("<H", data, 4)
    if stored != rom_checksum(data) or data[6:8] != b"\x00\x00":
        return f"checksum {stored:04X} does not match {rom_checksum(data):04X}"
    return None


def rom_name(data: bytes) -> str:
    """The part number field (mocaplab: the body name)."""
    return data[0x250:0x264].split(b"\x00", 1)[0].decode("ascii", errors="replace").strip()


def rom_geometry(data: bytes) -> np.ndarray | None:
    """Marker geometry ``(n, 3)`` of a mocaplab tool file; None for other files."""
    if data[8:16] != MOCAPLAB:
        return None
    n = data[0x10]
    return np.array(struct.unpack_from(f"<{3 * n}f", data, 0x14), dtype=float).reshape(n, 3)
