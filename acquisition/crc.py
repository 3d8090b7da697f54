"""CRC-16 of the NDI Combined API: CRC-16/ARC (poly 0x8005 reflected, init 0, no final XOR).

Check value: ``crc16(b"123456789") == 0xBB3D``; ``crc16(b"INIT:") == 0xE3A5``
(../shared/docs/ndi-protocol.md section 2.1).
"""

from __future__ import annotations


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        out.append(crc)
    return tuple(out)


_TABLE = _table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/ARC of ``data``, continuing from ``crc``."""
    table = _TABLE
    for b in bytes(data):
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def crc_hex(data: bytes) -> bytes:
    """The CRC as it is written after ASCII text: four upper-case hex digits."""
    return b"%04X" % crc16(data)
