"""The crash-safe frame journal: every bus message the daemon publishes, appended to disk.

File layout: the line ``MOCAPLAB-JOURNAL 1\\n``, then records, each
``u32 length | u32 CRC-32 of the payload | payload`` (little-endian), the payload being one bus
message: ``u8 part count`` then ``u32 length | bytes`` per part. Records are only ever appended;
they are written to the file in chunks (at most ``chunk_records`` records or ``chunk_s`` seconds of
frames held in memory) and each chunk is fsynced, so a crash loses at most the last chunk and never
damages an earlier one. A reader stops at the first incomplete or damaged record (the torn tail of a
crash) and says how many bytes it left.
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"MOCAPLAB-JOURNAL 1\n"
_REC = struct.Struct("<II")
_LEN = struct.Struct("<I")
MAX_RECORD = 64 * 1024 * 1024


def pack_message(parts: list[bytes]) -> bytes:
    if len(parts) > 255:
        raise ValueError("a journal record holds at most 255 message parts")
    out = bytearray([len(parts)])
    for p in parts:
        out += _LEN.pack(len(p))
        out += p
    return bytes(out)


def unpack_message(payload: bytes) -> list[bytes]:
    n = payload[0]
    pos, parts = 1, []
    for _ in range(n):
        (size,) = _LEN.unpack_from(payload, pos)
        pos += 4
        parts.append(payload[pos:pos + size])
        pos += size
    if pos != len(payload):
        raise ValueError("record payload does not match its part lengths")
    return parts


class JournalWriter:
    """Appends bus messages to a journal file, in fsynced chunks."""

    def __init__(self, path: str | Path, *, chunk_records: int = 200, chunk_s: float = 0.25,
                 clock=time.monotonic) -> None:
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = open(self.path, "ab", buffering=0)
        if new:
            self._fh.write(MAGIC)
            os.fsync(self._fh.fileno())
        self.chunk_records = chunk_records
        self.chunk_s = chunk_s
        self.clock = clock
        self._pending: list[bytes] = []
        self._since = clock()
        self.records = 0

    def append(self, parts: list[bytes]) -> None:
        """Queue one message; writes and fsyncs a chunk when it is full or old enough.
        Raises ``OSError`` (e.g. ENOSPC) from the write; what was queued stays queued."""
        payload = pack_message(parts)
        self._pending.append(_REC.pack(len(payload), zlib.crc32(payload)) + payload)
        if len(self._pending) >= self.chunk_records or self.clock() - self._since >= self.chunk_s:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            self._since = self.clock()
            return
        data = b"".join(self._pending)
        self._fh.write(data)
        os.fsync(self._fh.fileno())
        self.records += len(self._pending)
        self._pending.clear()
        self._since = self.clock()

    def close(self) -> None:
        try:
            self.flush()
        finally:
            self._fh.close()


@dataclass
class JournalTail:
    """What a reader left: bytes after the last whole record, and why."""

    bytes_left: int = 0
    reason: str = ""


def read_journal(path: str | Path, tail: JournalTail | None = None) -> Iterator[list[bytes]]:
    """The messages of a journal, in order, up to the first incomplete or damaged record."""
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f"{path}: not a mocaplab journal (no {MAGIC.strip().decode()} header)")
    pos = len(MAGIC)
    while pos < len(data):
        reason = ""
        if pos + 8 > len(data):
            reason = "incomplete record header"
        else:
            size, crc = _REC.unpack_from(data, pos)
            if size > MAX_RECORD or pos + 8 + size > len(data):
                reason = "incomplete record"
            else:
                payload = data[pos + 8:pos + 8 + size]
                if zlib.crc32(payload) != crc:
                    reason = "record CRC mismatch"
                else:
                    try:
                        parts = unpack_message(payload)
                    except (ValueError, struct.error, IndexError):
                        reason = "malformed record"
        if reason:
            if tail is not None:
                tail.bytes_left, tail.reason = len(data) - pos, f"byte {pos}: {reason}"
            return
        yield parts
        pos += 8 + size
