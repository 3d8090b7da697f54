"""Framing of the NDI Combined API (docs/combined-api.md sections 2 and 3), both ways.

Pure and incremental: no I/O and no clock. :class:`ReplyDecoder` (host side) and
:class:`CommandDecoder` (device side) take bytes in any chunks and hand back complete messages;
a malformed message comes back as a :class:`~.errors.ProtocolError` value in the same
list (naming the offending byte's offset in the stream), after which the decoder resynchronises on
its own. Nothing is buffered beyond the largest legal message.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from mocaplab.shared.errors import ProtocolError

from .crc import crc16, crc_hex

CR = 0x0D
SHORT_START = b"\xc4\xa5"   # 0xA5C4: u16 length, header CRC, body, body CRC
LONG_START = b"\xc8\xa5"    # 0xA5C8: u32 length, body (no CRCs documented)
STREAM_START = b"\xd4\xb5"  # 0xB5D4: u16 id length, id, CRC, then an ordinary reply
BINARY_STARTS = (SHORT_START, LONG_START, STREAM_START)

# The largest legal messages (see docs/protocol.md): a BX reply with 32 handles of 20 markers
# each, every option, and 240 strays stays well under 16 KiB; ASCII replies (GET of every
# parameter) under 64 KiB; commands (PVWR, SET of a long name) under 1 KiB.
MAX_SHORT_BODY = 16 * 1024
MAX_LONG_BODY = 1024 * 1024
MAX_ASCII_REPLY = 64 * 1024
MAX_COMMAND = 1024
MAX_STREAM_ID = 256

_NAME_RE = re.compile(rb"^[A-Z][A-Z0-9]*$")
_NOT_ASCII_TEXT = re.compile(rb"[^\x20-\x7e\n]")


# --- commands --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    """A command as the device receives it; ``crc`` says whether one was sent (``:`` form)."""

    name: str
    params: str = ""
    crc: bool = True

    def encode(self) -> bytes:
        return encode_command(self.name, self.params, crc=self.crc)


def encode_command(name: str, params: str = "", *, crc: bool = True) -> bytes:
    """``NAME:params`` + CRC + CR, or ``NAME params`` + CR without a CRC.

    Raises ``ValueError`` for a name that is not upper-case letters and digits, or parameters with
    control or non-ASCII characters.
    """
    raw = name.encode("ascii", errors="replace")
    if not _NAME_RE.match(raw):
        raise ValueError(f"command name {name!r} must be upper-case letters and digits")
    if any(not (0x20 <= ord(ch) < 0x7F) for ch in params):
        raise ValueError(f"command parameters {params!r} must be printable ASCII")
    if crc:
        body = raw + b":" + params.encode("ascii")
        return body + crc_hex(body) + b"\r"
    return raw + (b" " + params.encode("ascii") if params else b"") + b"\r"


def parse_command(line: bytes, *, offset: int = 0) -> Command:
    """A command line without its CR. Raises :class:`ProtocolError` (offset into the stream)."""
    if not line:
        raise ProtocolError("empty command", offset=offset)
    for i, b in enumerate(line):
        if not 0x20 <= b < 0x7F:
            raise ProtocolError(f"byte 0x{b:02X} is not printable ASCII", offset=offset + i)
    m = re.match(rb"[A-Z][A-Z0-9]*", line)
    if not m:
        raise ProtocolError("command does not start with an upper-case name", offset=offset)
    name = m.group(0).decode()
    rest = line[m.end():]
    if not rest:
        return Command(name, "", crc=False)
    sep = rest[:1]
    if sep == b" ":
        return Command(name, rest[1:].decode(), crc=False)
    if sep != b":":
        raise ProtocolError(f"{rest[:1]!r} after the command name; expected ':' or ' '",
                            offset=offset + m.end())
    if len(rest) < 5:
        raise ProtocolError("command with ':' but no 4-digit CRC", offset=offset + len(line))
    body, crc_text = line[:-4], line[-4:]
    try:
        sent = int(crc_text, 16)
    except ValueError:
        raise ProtocolError(f"CRC {crc_text!r} is not 4 hex digits",
                            offset=offset + len(line) - 4) from None
    if sent != crc16(body):
        raise ProtocolError(f"command CRC {crc_text.decode()} does not match {crc16(body):04X}",
                            offset=offset + len(line) - 4)
    return Command(name, body[m.end() + 1:].decode(), crc=True)


class CommandDecoder:
    """Device side: bytes in, :class:`Command` or :class:`ProtocolError` out, one per CR."""

    def __init__(self, *, max_length: int = MAX_COMMAND) -> None:
        self._buf = bytearray()
        self._offset = 0           # stream offset of _buf[0]
        self._skipping = False     # discarding an over-long line up to its CR
        self.max_length = max_length

    def feed(self, data: bytes) -> list[Command | ProtocolError]:
        out: list[Command | ProtocolError] = []
        self._buf += data
        while True:
            end = self._buf.find(b"\r")
            if end < 0:
                if len(self._buf) > self.max_length:
                    if not self._skipping:
                        out.append(ProtocolError(f"command longer than {self.max_length} bytes",
                                                 offset=self._offset + self.max_length))
                    self._skipping = True
                    self._offset += len(self._buf)
                    self._buf.clear()
                return out
            line = bytes(self._buf[:end])
            start = self._offset
            del self._buf[:end + 1]
            self._offset += end + 1
            if self._skipping:
                self._skipping = False
                continue
            if len(line) > self.max_length:
                out.append(ProtocolError(f"command longer than {self.max_length} bytes",
                                         offset=start + self.max_length))
                continue
            line = line.lstrip(b"\n")  # a stray LF from a terminal is no command
            try:
                out.append(parse_command(line, offset=start + end - len(line)))
            except ProtocolError as exc:
                out.append(exc)

    def reset(self) -> None:
        """Forget partial input (after a serial break)."""
        self._offset += len(self._buf)
        self._buf.clear()
        self._skipping = False


# --- replies ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class AsciiReply:
    """An ASCII reply whose CRC was right; ``payload`` excludes the CRC and the CR."""

    payload: bytes

    @property
    def text(self) -> str:
        return self.payload.decode("ascii")


@dataclass(frozen=True)
class BinaryReply:
    """A binary reply (``C4 A5`` or ``C8 A5``) whose CRCs were right."""

    body: bytes
    long: bool = False


@dataclass(frozen=True)
class StreamedReply:
    """A reply pushed by ``STREAM --id=<stream_id>``."""

    stream_id: str
    reply: AsciiReply | BinaryReply


Reply = AsciiReply | BinaryReply | StreamedReply


def encode_ascii_reply(payload: bytes | str) -> bytes:
    """``payload`` + CRC (4 hex digits) + CR."""
    raw = payload.encode("ascii") if isinstance(payload, str) else bytes(payload)
    return raw + crc_hex(raw) + b"\r"


def encode_binary_reply(body: bytes) -> bytes:
    """``C4 A5``, length, header CRC, body, body CRC (all little-endian)."""
    if len(body) > MAX_SHORT_BODY:
        raise ValueError(f"binary reply body of {len(body)} bytes exceeds {MAX_SHORT_BODY}")
    head = SHORT_START + struct.pack("<H", len(body))
    return head + struct.pack("<H", crc16(head)) + body + struct.pack("<H", crc16(body))


def encode_stream(stream_id: str, packet: bytes) -> bytes:
    """Wrap an encoded reply as a streamed packet of ``stream_id``."""
    ident = stream_id.encode("ascii")
    head = STREAM_START + struct.pack("<H", len(ident)) + ident
    return head + struct.pack("<H", crc16(head)) + packet


class ReplyDecoder:
    """Host side: bytes in, replies out (:class:`AsciiReply`, :class:`BinaryReply`,
    :class:`StreamedReply`) or :class:`ProtocolError` values, in stream order."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._offset = 0
        self._stream: tuple[str, int] | None = None  # id of the wrapper whose packet comes next

    @property
    def pending(self) -> int:
        """Bytes held for an incomplete message."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget partial input (after a timeout or a reconnect)."""
        self._offset += len(self._buf)
        self._buf.clear()
        self._stream = None

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self._offset += n

    def feed(self, data: bytes) -> list[Reply | ProtocolError]:
        out: list[Reply | ProtocolError] = []
        if not self._buf and self._stream is None:
            whole = self._whole_binary(data)
            if whole is not None:
                return [whole]
            used = self._whole_streamed(data, out)
            if used:
                self._offset += used
                data = data[used:]
        self._buf += data
        while self._buf:
            item = self._next()
            if item is None:
                break
            if isinstance(item, ProtocolError):
                self._stream = None
                out.append(item)
            elif self._stream is not None and not isinstance(item, StreamedReply):
                out.append(StreamedReply(self._stream[0], item))
                self._stream = None
            else:
                out.append(item)
        return out

    def _whole_binary(self, data: bytes) -> BinaryReply | None:
        """The common case on the hot path: one read holding exactly one good BX reply, decoded
        without copying it through the buffer. Anything else takes the general path."""
        if len(data) < 8 or data[:2] != SHORT_START:
            return None
        length, head_crc = struct.unpack_from("<HH", data, 2)
        if len(data) != 8 + length or length > MAX_SHORT_BODY or head_crc != crc16(data[:4]):
            return None
        body = data[6:6 + length]
        if struct.unpack_from("<H", data, 6 + length)[0] != crc16(body):
            return None
        self._offset += len(data)
        return BinaryReply(bytes(body))

    def _whole_streamed(self, data: bytes, out: list) -> int:
        """The other common case: a read holding streamed BX replies, decoded straight from it
        into ``out`` as far as they are whole and good (at high rates several per read); how
        many bytes they took. Anything else is left to the general path, which says what is
        wrong with it."""
        at, end = 0, len(data)
        unpack = struct.unpack_from
        ident, known = "", b""
        while at + 14 <= end and data[at:at + 2] == STREAM_START:
            (n,) = unpack("<H", data, at + 2)
            head = at + 4 + n
            if n > MAX_STREAM_ID or head + 10 > end or \
                    unpack("<H", data, head)[0] != crc16(data[at:head]):
                break
            p = head + 2
            if data[p:p + 2] != SHORT_START:
                break
            length, head_crc = unpack("<HH", data, p + 2)
            stop = p + 8 + length
            if length > MAX_SHORT_BODY or stop > end or head_crc != crc16(data[p:p + 4]):
                break
            body = data[p + 6:stop - 2]
            if unpack("<H", data, stop - 2)[0] != crc16(body):
                break
            raw = data[at + 4:head]
            if raw != known:
                try:
                    ident, known = raw.decode("ascii"), raw
                except UnicodeDecodeError:
                    break
            out.append(StreamedReply(ident, BinaryReply(body)))
            at = stop
        return at

    def _error(self, message: str, at: int, skip: int) -> ProtocolError:
        """A protocol error at buffer position ``at``; drop ``skip`` bytes to resynchronise."""
        err = ProtocolError(message, offset=self._offset + at)
        self._drop(skip)
        return err

    def _resync(self, after: int) -> int:
        """How many bytes to drop so the buffer starts at the next plausible message: just after
        the next CR, or at the next binary start marker, whichever comes first."""
        buf = self._buf
        cr = buf.find(b"\r", after)
        best = len(buf) if cr < 0 else cr + 1
        for marker in BINARY_STARTS:
            m = buf.find(marker, after + 1)
            if 0 <= m < best:
                best = m
        return best

    def _next(self) -> Reply | ProtocolError | None:
        buf = self._buf
        if len(buf) < 2:
            return None if buf[:1] in (b"", b"\xc4", b"\xc8", b"\xd4") else self._ascii()
        start = bytes(buf[:2])
        if start == SHORT_START:
            return self._short()
        if start == LONG_START:
            return self._long()
        if start == STREAM_START:
            return self._stream_header()
        return self._ascii()

    def _ascii(self) -> Reply | ProtocolError | None:
        buf = self._buf
        end = buf.find(b"\r")
        limit = len(buf) if end < 0 else end
        bad = _NOT_ASCII_TEXT.search(buf, 0, min(limit, MAX_ASCII_REPLY + 4))
        if bad:
            i = bad.start()
            return self._error(f"byte 0x{buf[i]:02X} cannot appear in an ASCII reply", i,
                               self._resync(i))
        if end < 0:
            if len(buf) > MAX_ASCII_REPLY + 4:
                return self._error(f"ASCII reply longer than {MAX_ASCII_REPLY} bytes",
                                   MAX_ASCII_REPLY, len(buf))
            return None
        line = bytes(buf[:end])
        if len(line) < 4:
            return self._error("ASCII reply shorter than its 4-digit CRC", end, end + 1)
        payload, crc_text = line[:-4], line[-4:]
        try:
            sent = int(crc_text, 16)
        except ValueError:
            return self._error(f"CRC {crc_text!r} is not 4 hex digits", end - 4, end + 1)
        if sent != crc16(payload):
            return self._error(f"reply CRC {crc_text.decode()} does not match "
                               f"{crc16(payload):04X}", end - 4, end + 1)
        self._drop(end + 1)
        return AsciiReply(payload)

    def _short(self) -> Reply | ProtocolError | None:
        buf = self._buf
        if len(buf) < 6:
            return None
        length, head_crc = struct.unpack_from("<HH", buf, 2)
        if head_crc != crc16(buf[:4]):
            return self._error(f"binary header CRC {head_crc:04X} does not match "
                               f"{crc16(buf[:4]):04X}", 4, self._resync(0))
        if length > MAX_SHORT_BODY:
            return self._error(f"binary reply length {length} exceeds the largest legal reply "
                               f"({MAX_SHORT_BODY})", 2, 6)
        if len(buf) < 8 + length:
            return None
        body = bytes(buf[6:6 + length])
        (body_crc,) = struct.unpack_from("<H", buf, 6 + length)
        if body_crc != crc16(body):
            return self._error(f"binary body CRC {body_crc:04X} does not match "
                               f"{crc16(body):04X}", 6 + length, 8 + length)
        self._drop(8 + length)
        return BinaryReply(body)

    def _long(self) -> Reply | ProtocolError | None:
        buf = self._buf
        if len(buf) < 6:
            return None
        (length,) = struct.unpack_from("<I", buf, 2)
        if length > MAX_LONG_BODY:
            return self._error(f"long binary reply length {length} exceeds {MAX_LONG_BODY}", 2, 6)
        if len(buf) < 6 + length:
            return None
        body = bytes(buf[6:6 + length])
        self._drop(6 + length)
        return BinaryReply(body, long=True)

    def _stream_header(self) -> Reply | ProtocolError | None:
        buf = self._buf
        if len(buf) < 4:
            return None
        (n,) = struct.unpack_from("<H", buf, 2)
        if n > MAX_STREAM_ID:
            return self._error(f"stream id length {n} exceeds {MAX_STREAM_ID}", 2,
                               self._resync(0))
        if len(buf) < 6 + n:
            return None
        (sent,) = struct.unpack_from("<H", buf, 4 + n)
        if sent != crc16(buf[:4 + n]):
            return self._error(f"stream header CRC {sent:04X} does not match "
                               f"{crc16(buf[:4 + n]):04X}", 4 + n, self._resync(0))
        try:
            ident = bytes(buf[4:4 + n]).decode("ascii")
        except UnicodeDecodeError:
            return self._error("stream id is not ASCII", 4, 6 + n)
        self._stream = (ident, self._offset)
        self._drop(6 + n)
        return self._next_wrapped()

    def _next_wrapped(self) -> Reply | ProtocolError | None:
        if not self._buf:
            return None
        item = self._next()
        if item is None or isinstance(item, ProtocolError):
            return item
        if isinstance(item, StreamedReply):
            return self._error("a stream packet inside a stream packet", 0, 0)
        assert self._stream is not None
        wrapped = StreamedReply(self._stream[0], item)
        self._stream = None
        return wrapped
