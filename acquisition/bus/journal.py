"""The crash-safe frame journal: every bus message the daemon publishes, appended to disk.

File layout: the line ``MOCAPLAB-JOURNAL 1\\n``, then records, each
``u32 length | u32 CRC-32 of the payload | payload`` (little-endian), the payload being one bus
message: ``u8 part count`` then ``u32 length | bytes`` per part. Records are only ever appended;
they are written to the file in chunks (at most ``chunk_records`` records or ``chunk_s`` seconds of
frames held in memory) and each chunk is fsynced, so a crash loses at most the last chunk and never
damages an earlier one. A reader that meets a damaged record (a flipped byte, a bad sector) looks
for the next whole record whose CRC is right and goes on from there, reporting every range it
skipped with its byte offsets; damage that runs to the end of the file with no whole record after
it is the torn tail of a crash.
"""

from __future__ import annotations

import collections
import logging
import os
import re
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mocaplab.shared.errors import BadMessage, BusError

from .messages import header_of
from .schema import AnyEvent, event_of

log = logging.getLogger(__name__)

JOURNAL_MAGIC = b"MOCAPLAB-JOURNAL 1\n"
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
    """Appends bus messages to a journal file, in fsynced chunks.

    With ``background`` the chunks are written and fsynced by a thread of the writer's own, so
    an append never waits for the disk (a live stream's latency stays off the fsync); ``records``
    counts the records on disk either way, and :meth:`flush` returns once everything appended is.
    A failed write (e.g. ENOSPC) keeps what it did not write, in order, for the next attempt, and
    raises ``OSError`` from the call that hands over the next chunk (or from :meth:`flush`)."""

    def __init__(self, path: str | Path, *, chunk_records: int = 200, chunk_s: float = 0.25,
                 clock=time.monotonic, background: bool = False) -> None:
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = open(self.path, "ab", buffering=0)
        if new:
            self._fh.write(JOURNAL_MAGIC)
            os.fsync(self._fh.fileno())
        self.size = self.path.stat().st_size   # where the next record begins (appended, not
        # necessarily on disk yet): events name it, so a reader can start there
        self.chunk_records = chunk_records
        self.chunk_s = chunk_s
        self.clock = clock
        self._pending: list[bytes] = []
        self._since = clock()
        self.records = 0
        # what is handed over and not yet on disk, oldest first: (bytes, records it completes)
        self._chunks: collections.deque[tuple[bytes, int]] = collections.deque()
        self._cond = threading.Condition()
        self._busy = False                     # the flusher is writing a chunk
        self._error: OSError | None = None     # the last failed write, for the caller
        self._closing = False
        self._thread: threading.Thread | None = None
        if background:
            # a daemon thread: a writer that is never closed must not keep its process alive
            self._thread = threading.Thread(target=self._flush_chunks, name="journal-flusher",
                                            daemon=True)
            self._thread.start()

    def append(self, parts: list[bytes]) -> None:
        """Queue one message; writes and fsyncs a chunk when it is full or old enough.
        Raises ``OSError`` (e.g. ENOSPC) from the write; what was queued stays queued."""
        payload = pack_message(parts)
        self._pending.append(_REC.pack(len(payload), zlib.crc32(payload)) + payload)
        self.size += 8 + len(payload)
        if len(self._pending) >= self.chunk_records or self.clock() - self._since >= self.chunk_s:
            if self._thread is None:
                self.flush()
            else:
                self._hand_over()

    def _seal(self) -> None:
        """The pending records become the newest chunk to write."""
        if self._pending:
            self._chunks.append((b"".join(self._pending), len(self._pending)))
            self._pending = []

    def _hand_over(self) -> None:
        """Give the pending records to the flusher; raise what its last failed write raised."""
        with self._cond:
            self._seal()
            error, self._error = self._error, None
            self._cond.notify_all()
        self._since = self.clock()
        if error is not None:
            raise error

    def flush(self) -> None:
        """Everything appended so far to disk, fsynced, before returning."""
        if self._thread is not None:
            self._hand_over()
            with self._cond:
                while (self._chunks or self._busy) and self._error is None:
                    self._cond.wait()
                error, self._error = self._error, None
            if error is not None:
                raise error
            return
        self._seal()
        self._since = self.clock()
        while self._chunks:
            self._write_first()

    def _write_first(self) -> None:
        """Write and fsync the oldest chunk; on failure keep the part not written, in front."""
        data, records = self._chunks.popleft()
        view, done = memoryview(data), 0
        try:
            while done < len(data):
                done += self._fh.write(view[done:])
            os.fsync(self._fh.fileno())
        except OSError:
            self._chunks.appendleft((data[done:], records))
            raise
        self.records += records

    def _flush_chunks(self) -> None:
        """The flusher thread: writes chunks as they come; after a failed write it waits for
        the next hand-over (or close) before trying again."""
        with self._cond:
            while True:
                while not self._chunks and not self._closing:
                    self._cond.wait()
                if not self._chunks:
                    return
                self._busy = True
                self._cond.release()
                failed: OSError | None = None
                try:
                    self._write_first()
                except OSError as exc:
                    failed = exc
                finally:
                    self._cond.acquire()
                    self._busy = False
                if failed is not None:
                    self._error = failed
                    self._cond.notify_all()
                    if self._closing:
                        return                     # close() raises it
                    self._cond.wait()              # the next hand-over tries again
                else:
                    self._cond.notify_all()

    def close(self) -> None:
        """Flush what is held, end the flusher, close the file (raises a last failed write)."""
        try:
            if self._thread is not None:
                with self._cond:
                    self._seal()
                    self._closing = True
                    self._cond.notify_all()
                self._thread.join()
                error, self._error = self._error, None
                if error is not None:
                    raise error
            else:
                self.flush()
        finally:
            self._fh.close()


@dataclass
class JournalTail:
    """What a reader passed over: ``skipped`` byte ranges ``(start, end, reason)`` inside the
    journal (damage with whole records after it) and the torn tail (``bytes_left`` at the end,
    with ``reason``), the usual end of a journal whose writer was killed."""

    bytes_left: int = 0
    reason: str = ""
    skipped: list[tuple[int, int, str]] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        """Whether anything but a torn tail was passed over."""
        return bool(self.skipped)

    def describe(self, since: int = 0) -> str:
        """The skipped ranges from the ``since``-th on, as ``bytes A-B (reason), ...``."""
        return ", ".join(f"bytes {a}-{b} ({why})" for a, b, why in self.skipped[since:])


_TOPICS = (b"frame.", b"status.", b"event.", b"angles.")
_TOPIC_AT = re.compile(b"|".join(re.escape(t) for t in _TOPICS))
_FIRST_TOPIC = 13               # a record's first topic byte: after u32 size, u32 CRC, u8, u32


def _record_at(data: memoryview, pos: int) -> tuple[list[bytes] | None, int, str]:
    """The record at ``pos``: its parts and size, or None with the reason it is not one."""
    if pos + 8 > len(data):
        return None, 0, "incomplete record header"
    size, crc = _REC.unpack_from(data, pos)
    if size > MAX_RECORD or pos + 8 + size > len(data):
        return None, 0, "incomplete record"
    payload = data[pos + 8:pos + 8 + size]
    if zlib.crc32(payload) != crc:
        return None, 0, "record CRC mismatch"
    try:
        return unpack_message(bytes(payload)), size, ""
    except (ValueError, struct.error, IndexError):
        return None, 0, "malformed record"


def _plausible(data: memoryview, pos: int) -> int:
    """A cheap test before a CRC: the size of a record header at ``pos`` whose payload is
    shaped as a bus message (1 to 32 parts, the first a topic, the part lengths adding up to the
    size exactly), else 0. Costs at most 32 reads, whatever the size claims."""
    if pos < 0 or pos + 18 > len(data):
        return 0
    size = _REC.unpack_from(data, pos)[0]
    n = data[pos + 8]
    if not 5 <= size <= MAX_RECORD or pos + 8 + size > len(data) or not 1 <= n <= 32:
        return 0
    at, end = pos + 9, pos + 8 + size
    for k in range(n):
        if at + 4 > end:
            return 0
        length = _LEN.unpack_from(data, at)[0]
        if k == 0 and (length > 7 or bytes(data[at + 4:at + 4 + length]) not in _TOPICS):
            return 0
        at += 4 + length
    return size if at == end else 0


def _resume_at(data: memoryview, pos: int) -> int | None:
    """Where the next whole record after ``pos`` starts, or None: the first position whose
    header is plausible and whose CRC is right. Linear in the bytes searched: candidates are
    found by their topic (a regular-expression scan), and a candidate whose CRC fails takes the
    candidates inside its claimed payload with it, so no byte is checked twice (a real record
    never starts inside another record's payload; a forged header claiming the rest of the file
    costs one CRC, not one per byte)."""
    skip_to = pos + 1
    for m in _TOPIC_AT.finditer(data, pos + 1 + _FIRST_TOPIC):
        q = m.start() - _FIRST_TOPIC
        if q < skip_to:
            continue
        size = _plausible(data, q)
        if not size:
            continue
        if _record_at(data, q)[0] is not None:
            return q
        skip_to = q + 8 + size
    return None


def _records(path: str | Path, tail: JournalTail | None, start: int
             ) -> Iterator[tuple[int, int, list[bytes]]]:
    """``(offset, end, parts)`` of each whole record from byte ``start``, damage passed over."""
    with open(path, "rb") as fh:
        if fh.read(len(JOURNAL_MAGIC)) != JOURNAL_MAGIC:
            raise ValueError(f"{path}: not a mocaplab journal (no {JOURNAL_MAGIC.strip().decode()} "
                             f"header)")
        start = max(start, len(JOURNAL_MAGIC))
        fh.seek(start)
        data = memoryview(fh.read())
    pos = 0
    while pos < len(data):
        parts, size, reason = _record_at(data, pos)
        if parts is None:
            resume = _resume_at(data, pos)
            if resume is None:                   # nothing whole after it: the torn tail
                if tail is not None:
                    tail.bytes_left = len(data) - pos
                    tail.reason = f"byte {start + pos}: {reason}"
                return
            if tail is not None:
                tail.skipped.append((start + pos, start + resume, reason))
            pos = resume
            continue
        yield start + pos, start + pos + 8 + size, parts
        pos += 8 + size


def read_journal(path: str | Path, tail: JournalTail | None = None, *, start: int = 0
                 ) -> Iterator[list[bytes]]:
    """The messages of a journal, in order, from byte ``start`` (a record's offset, as events
    name it; 0 for the whole journal). Damaged records are passed over: the reader goes on from
    the next whole record whose CRC is right; ``tail`` (if given) receives every range it
    skipped and the torn tail (byte offsets in the file)."""
    for _, _, parts in _records(path, tail, start):
        yield parts


def read_messages(path: str | Path, tail: JournalTail | None = None, *, start: int = 0
                  ) -> Iterator[tuple[list[bytes], dict]]:
    """:func:`read_journal`'s messages with their decoded headers; a whole record that is no
    bus message mocaplab could have sent (a header without its sequence number, a clock out of
    range: a forged or buggy writer) is passed over as damage, its byte range and reason in
    ``tail``, like a record whose CRC is wrong."""
    for offset, end, parts in _records(path, tail, start):
        try:
            header = header_of(parts)
        except BusError as exc:
            if tail is not None:
                tail.skipped.append((offset, end, str(exc)))
            continue
        yield parts, header


def journal_event(journal: str | Path, header: dict) -> AnyEvent | None:
    """The event a journal's ``event.`` record states; None for one this reader does not know,
    and for one that is not what it must be (logged, naming the journal: a damaged or forged
    record is passed over, never fatal)."""
    try:
        return event_of(header)
    except BadMessage as exc:
        log.error("%s: %s", journal, exc)
        return None
