"""CRC-16 of the NDI Combined API: CRC-16/ARC (poly 0x8005 reflected, init 0, no final XOR).

Check value: ``crc16(b"123456789") == 0xBB3D``; ``crc16(b"INIT:") == 0xE3A5``
(docs/combined-api.md section 2.1). The computation is fastcrc's (Rust): a pure-Python
table loop managed only 44,000 CRCs of a 7-tool BX reply per second, which capped the BX parse
rate; :func:`crc16_reference` keeps the bitwise definition for the tests.
"""

from __future__ import annotations

from fastcrc import crc16 as _fast


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/ARC of ``data``."""
    return _fast.arc(bytes(data) if isinstance(data, memoryview) else data)


def crc_hex(data: bytes) -> bytes:
    """The CRC as it is written after ASCII text: four upper-case hex digits."""
    return b"%04X" % _fast.arc(data)


def crc16_reference(data: bytes) -> int:
    """The bitwise definition (shift right, XOR 0xA001), slow; for checking :func:`crc16`."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc
