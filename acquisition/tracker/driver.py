"""The tracker driver: the Combined API tracking sequence over any transport, yielding frames.

Sequence (docs/combined-api.md section 4): reset (a serial break, or nothing over TCP),
INIT, COMM (serial only), VER, APIREV, frame rate; free stale handles (PHSR 01, PHF); load tool
files (PHRQ, PVWR in 64-byte chunks); PINIT what needs it (PHSR 02), PENA what is initialised
(PHSR 03); TSTART; poll BX (TX where firmware needs it); TSTOP; COMM back to 9600 on close.

The command exchange is :mod:`.channel`'s, the making of frames :mod:`.frames`'.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

from mocaplab.shared.errors import DeviceError, DeviceReset, ProtocolError, TransportError, TransportTimeout

from ..protocol.codec import AsciiReply, BinaryReply, StreamedReply
from ..protocol.errors import Code
from ..protocol.frame import Frame, FrameBlock
from ..protocol.replies import (
    ApiRevision,
    parse_apirev,
    parse_get,
    parse_phinf,
    parse_phrq,
    parse_phsr,
    parse_ver,
)
from ..protocol.tracking import encode_bx, parse_tx
from .backend import Backoff, TrackerIdentity, TrackerSettings
from .channel import CommandChannel
from .frames import FrameMaker, Numbering, Stamps, ToolSlot
from .pacing import PollPacing
from .sensors import SensorGroups

log = logging.getLogger(__name__)

TX_OPTIONS = 0x0801
BAUD_CODES = {9600: "0", 14400: "1", 19200: "2", 38400: "3", 57600: "4", 115200: "5",
              921600: "6", 1228739: "7"}
# Firmware whose BX misbehaves with several tools; public clients poll TX there
# (docs/combined-api.md section 5.4).
TX_FIRMWARE = (" AURORA Rev 007", " AURORA Rev 008", " Polaris Vega 008",
               " Polaris Spectra Rev 006", " Polaris Spectra Rev 007")
ROM_CHUNK = 64
STREAM_ID = "mocaplab"


def one_command(url: str, name: str, params: str = "", *, timeout_s: float = 5.0) -> str:
    """``name params`` over a fresh connection to ``url`` (a Vega's monitor connection: it may
    read, and set the simulator's ``Sim.*`` parameters), and its ASCII reply; raises
    :class:`DeviceError` for ``ERRORxx``."""
    from .transport import open_transport

    transport = open_transport(url)
    try:
        return Tracker(transport, TrackerSettings(timeout_s=timeout_s)).text(name, params)
    finally:
        transport.close()


def tool_slots(enabled: list[int], loaded: Mapping[int, str], settings: TrackerSettings,
               text: Callable[..., str]) -> dict[int, ToolSlot]:
    """The enabled handles as the bodies they are. Tools already in ports are named by order
    (``names``), by serial number (``serials``) or by their part number (asked with ``text``:
    PHINF); loaded tool files by their position in ``tools`` (``loaded``)."""
    slots = {}
    unnamed = [n for n in settings.names if n not in loaded.values()]
    for handle in enabled:
        name = loaded.get(handle)
        if name is None and unnamed and not settings.ndi.serials:
            name = unnamed.pop(0)                      # by order
        if name is None:
            info = parse_phinf(text("PHINF", f"{handle:02X}0005"), 0x0005)
            if info and settings.ndi.serials:
                name = settings.ndi.serials.get(info.serial_number)
            if name is None and info and info.part_number and not settings.ndi.serials:
                name = info.part_number                # the tool's own part number
        if name is None:
            name = f"tool{handle:02X}"
        slots[handle] = ToolSlot(handle, name, settings.marker_counts.get(name))
    return slots


class Tracker(CommandChannel):
    """One tracker over one transport: the tracking sequence, frames, recovery. Not
    thread-safe: one thread owns it, except that :meth:`interrupt` and :meth:`set_landmarks`
    may be called from any thread."""

    def __init__(self, transport, settings: TrackerSettings | None = None, *,
                 opener: Callable[[], object] | None = None,
                 monotonic_ns: Callable[[], int] = time.monotonic_ns,
                 wall_ns: Callable[[], int] = time.time_ns,
                 sleep: Callable[[float], None] | None = None) -> None:
        super().__init__(transport, settings or TrackerSettings())
        self.opener = opener
        self.monotonic_ns = monotonic_ns
        self.wall_ns = wall_ns
        # Every pause the tracker takes (after INIT, between polls, a recovery's back-off) ends
        # at once on interrupt(); tests inject a fake clock's sleep instead.
        self.sleep = sleep or self._cancel.wait
        self.slots: dict[int, ToolSlot] = {}
        self.rate_hz = 60.0
        self.api: ApiRevision | None = None
        self.version: dict[str, str] = {}
        self.tracking = False
        self.use_tx = bool(self.settings.ndi.use_tx)
        self.streaming = False
        self.recovering = False                # inside recover(): the link is being rebuilt
        self._linked = False                   # a link was made once (connect succeeded)
        self.numbering = Numbering(self.stats)  # the frame numbers delivered so far
        self.pacing = PollPacing()             # when the next BX poll goes (polling only)
        self._gap = False
        self._pending: collections.deque[Frame] = collections.deque()  # read, not yet given
        self._bx = FrameMaker(self.settings.ndi.reply_options)     # BX bodies to frames
        self._tx = FrameMaker(TX_OPTIONS)                       # TX replies, as BX bodies
        self.sensors: SensorGroups | None = None   # wired sensors standing for markers (Aurora)

    @classmethod
    def open(cls, url: str, settings: TrackerSettings | None = None, *, wait: bool = False,
             **kw) -> "Tracker":
        """A tracker on the transport ``url`` names, able to reopen it after a lost link; with
        ``wait``, one that does not answer yet is opened by the first :meth:`connect`."""
        from mocaplab.shared.errors import ConnectError

        from .transport import open_transport

        try:
            transport = open_transport(url)
        except ConnectError:
            if not wait:
                raise
            transport = None
        return cls(transport, settings, opener=lambda: open_transport(url), **kw)

    waiting = property(lambda self: self.transport is None, doc="no link was ever made")
    aurora = property(lambda self: "AURORA" in self.version.get("Freeze Tag", "").upper(),
                      doc="the device is an NDI Aurora (its freeze tag says so)")

    one_command = staticmethod(one_command)

    def identity(self) -> TrackerIdentity:
        v = self.version
        return TrackerIdentity(
            "NDI", v.get("type", "").replace(" Control Firmware", "").strip() or "NDI tracker",
            v.get("NDI S/N") or v.get("Serial Number") or "unknown", v.get("Freeze Tag", ""))

    # --- the tracking sequence --------------------------------------------------------------

    def connect(self) -> None:
        """Reset, initialise and identify the tracker (first opening its transport, if it was
        not there yet: :meth:`open` with ``wait``)."""
        # taken up again by its caller (a daemon whose tracker was away past the recovery
        # window): a reconnect like a recovery's, on a transport opened anew
        again = self._linked and not self.recovering
        if self.opener is not None and (self.transport is None or again):
            if self.transport is not None:
                self.transport.close()
            self.transport = self.opener()     # never reached yet, or lost for good
        t = self.transport
        if t.is_serial:
            t.set_baudrate(9600)
            self._resync()
            t.send_break(0.3)
            try:
                reply = self._receive(self.settings.ndi.break_reply_s)
                if not (isinstance(reply, AsciiReply) and reply.text == "RESET"):
                    log.warning("no RESET after the serial break, got %r", reply)
            except (TransportTimeout, ProtocolError):
                log.warning("no RESET after the serial break; trying INIT anyway")
            self._resync()
        self.text("INIT", timeout_s=self.settings.ndi.init_timeout_s)
        if t.is_serial and self.settings.ndi.baudrate != 9600:
            code = BAUD_CODES.get(self.settings.ndi.baudrate)
            if code is None:
                raise ValueError(f"baud rate {self.settings.ndi.baudrate} is not one the Combined "
                                 f"API offers: {sorted(BAUD_CODES)}")
            self.text("COMM", f"{code}0000")
            self.sleep(0.1)
            t.set_baudrate(self.settings.ndi.baudrate)
        self.version = parse_ver(self.text("VER", "4"))
        try:
            self.api = parse_apirev(self.text("APIREV"))
        except DeviceError:
            self.api = None
        try:
            values = parse_get(self.text("GET", "Param.Tracking.Frame Frequency"))
            self.rate_hz = float(values["Param.Tracking.Frame Frequency"])
        except (DeviceError, KeyError, ValueError):
            # the frame counter's documented rate: a Polaris's 60 Hz, an Aurora's 40 Hz
            self.rate_hz = 40.0 if self.aurora else 60.0
        if self.settings.ndi.use_tx is None:
            tag = self.version.get("Freeze Tag", "")
            self.use_tx = any(tag.startswith(p.strip()) for p in TX_FIRMWARE)
        if again:
            self.tracking = self.streaming = False     # INIT above stopped it
            self._reconnected("answering again")
        self._linked = True

    def _reconnected(self, how: str) -> None:
        """A link made again (by a recovery, or by the caller): counted, the next frame a gap."""
        self.stats.reconnects += 1
        self._gap = True
        self.numbering.recovered = True
        log.warning("tracker %s (%d reconnects so far)", how, self.stats.reconnects)

    def _handles(self, which: str) -> list[tuple[int, int]]:
        return parse_phsr(self.text("PHSR", which))

    def load_tools(self) -> None:
        """Free stale handles, upload the tool files, initialise and enable every tool."""
        for handle, _ in self._handles("01"):
            self.text("PHF", f"{handle:02X}")
        names = list(self.settings.names)
        loaded: dict[int, str] = {}
        for i, path in enumerate(self.settings.ndi.tools):
            rom = Path(path).read_bytes()
            handle = parse_phrq(self.text("PHRQ", "*********1****"))
            padded = rom + b"\x00" * (-len(rom) % ROM_CHUNK)
            for addr in range(0, len(padded), ROM_CHUNK):
                self.text("PVWR", f"{handle:02X}{addr:04X}"
                                  f"{padded[addr:addr + ROM_CHUNK].hex().upper()}")
            loaded[handle] = names[i] if i < len(names) else Path(path).stem
        for _ in range(4):  # some tools appear only after others are initialised
            pending = self._handles("02")
            if not pending:
                break
            for handle, _ in pending:
                self.text("PINIT", f"{handle:02X}")
        for handle, _ in self._handles("03"):
            self.text("PENA", f"{handle:02X}{self.settings.ndi.priority}")
        self.slots = tool_slots([h for h, _ in self._handles("04")], loaded, self.settings,
                                self.text)
        log.info("tools: %s", ", ".join(f"{s.handle:02X}={s.name}" for s in self.slots.values()))
        self.sensors = SensorGroups.needed([s.name for s in self.slots.values()],
                                           self.settings.body_markers)

    def start(self) -> None:
        """TSTART, then ask for pushed replies where the device offers STREAM."""
        self.text("TSTART")
        self.tracking = True
        want = self.settings.ndi.stream
        if want is None:
            want = bool(self.api and self.api.supports_stream) and not self.use_tx
        if want:
            self.text("STREAM", f"--id={STREAM_ID} BX {self.settings.ndi.reply_options:04X}")
            self.streaming = True

    def stop(self) -> None:
        if self.streaming:
            self.streaming = False
            self.text("USTREAM", f"--id={STREAM_ID}")
        if self.tracking:
            self.tracking = False
            self.text("TSTOP")

    def close(self) -> None:
        """Stop tracking, return a serial link to 9600 baud, close the transport. Each goodbye
        command gets one try of at most :attr:`CLOSE_TIMEOUT_S`, so a dead link closes fast."""
        if self.transport is None:              # never reached: nothing to say goodbye to
            return
        self._closing = True
        try:
            if self._cancel.is_set():
                self._resync()      # an interrupted wait may have left a reply half read
            self.stop()
            if self.transport.is_serial and self.settings.ndi.baudrate != 9600:
                self.text("COMM", "00000")
        except (DeviceError, TransportError, ProtocolError, DeviceReset) as exc:
            log.warning("closing: %s", exc)
        finally:
            self.transport.close()
            self._closing = False

    # --- frames -----------------------------------------------------------------------------

    MAX_BLOCK = 1024      # replies made into frames at once, at most

    def poll(self) -> tuple[FrameMaker, list[bytes]]:
        """The replies to make frames of now, as BX bodies, and what makes frames of them:
        while streaming, every pushed reply received so far (waiting for the first); otherwise
        one BX poll, or one TX poll written as the BX body it would be (one way to frames)."""
        if self.streaming:
            first = self._receive(self.settings.timeout_s, streamed=True)
            if not isinstance(first, StreamedReply):
                raise ProtocolError("a pushed reply was not a streamed one")
            pushed = [first, *self.received_streamed(self.MAX_BLOCK - 1)]
            bodies = []
            for p in pushed:
                if not isinstance(p.reply, BinaryReply):
                    raise ProtocolError("a streamed BX reply was ASCII")
                bodies.append(p.reply.body)
            return self._bx, bodies
        if self.use_tx:
            tx = parse_tx(self.text("TX", f"{TX_OPTIONS:04X}"), TX_OPTIONS)
            return self._tx, [encode_bx(tx, TX_OPTIONS)]
        options = self.settings.ndi.reply_options
        reply = self.command("BX", f"{options:04X}")
        if not isinstance(reply, BinaryReply):
            raise ProtocolError("BX answered with an ASCII reply")
        return self._bx, [reply.body]

    def recover(self, reason: str) -> None:
        """Rebuild the link and the tracking sequence after a lost link or a device reset:
        reopen the transport with back-off, reconnect, reload the tools, restart tracking. The
        next frame carries the gap flag. Raises :class:`TransportError` when it keeps failing
        for ``reconnect_s``."""
        log.warning("tracker lost (%s); recovering", reason)
        self.recovering = True
        self.pacing.reset()
        try:
            self._recover(reason)
        finally:
            self.recovering = False

    def _recover(self, reason: str) -> None:
        deadline = time.monotonic() + self.settings.reconnect_s
        backoff = Backoff(*self.settings.backoff_s)
        while True:
            if self._cancel.is_set():
                raise TransportError(f"recovery interrupted ({reason})")
            try:
                if self.opener is not None:
                    self.transport.close()
                    self.transport = self.opener()
                self._resync()
                self.tracking = self.streaming = False
                self.connect()
                self.load_tools()
                self.start()
                break
            except (TransportError, DeviceError, DeviceReset, ProtocolError) as exc:
                wait = backoff.failed()
                if time.monotonic() + wait > deadline:
                    raise TransportError(f"tracker not recovered within "
                                         f"{self.settings.reconnect_s:g} s: {exc}") from exc
                log.warning("recovery attempt failed (%s); next in %.1f s", exc, wait)
                self.sleep(wait)
        self._reconnected("recovered")

    def read_frame(self, *, timeout_s: float | None = None) -> Frame:
        """The next new frame (:meth:`read_blocks`, a frame at a time)."""
        while not self._pending:
            for block in self.read_blocks(timeout_s=timeout_s):
                self._pending.extend(block.frames())
        return self._pending.popleft()

    def read_blocks(self, *, timeout_s: float | None = None) -> list[FrameBlock]:
        """The next new frames, as many as have come (at least one; usually one block, a new
        one where the bodies change): polls paced by the frames (:mod:`.pacing`), drops
        repeated frame numbers and counts skipped ones; a lost link or a reset device is
        recovered on the way."""
        while True:
            try:
                return self._read_blocks(timeout_s)
            except DeviceReset as exc:
                self.recover(str(exc))
            except DeviceError as exc:
                if exc.code != Code.SYSTEM_NOT_INITIALIZED:  # while tracking: a reboot
                    raise
                self.recover(str(exc))
            except (TransportError, ProtocolError) as exc:
                if self._cancel.is_set():
                    raise
                self.recover(str(exc))

    def _read_blocks(self, timeout_s: float | None) -> list[FrameBlock]:
        """Frames never delivered before (:class:`.frames.Numbering` decides which)."""
        deadline = time.monotonic() + (self.settings.timeout_s if timeout_s is None else timeout_s)
        pacing = self.pacing
        while True:
            if not self.streaming:
                wait = pacing.wait_s(self.monotonic_ns())
                if wait > 0:
                    self.sleep(wait)
            sent_ns = self.monotonic_ns()
            maker, bodies = self.poll()
            groups = maker.groups(bodies)
            # the landmarks read once: a set swapped meanwhile applies from the next frames on
            marks = self.settings.landmarks
            skipped = self.stats.skipped
            keep = self.numbering.new(maker.numbers(groups, len(bodies), self.slots,
                                                    tuple(marks)))
            if keep.any():
                if not self.streaming:
                    pacing.found(sent_ns, self.rate_hz, self.stats.skipped > skipped)
                break
            if time.monotonic() > deadline:
                raise TransportTimeout(f"frame {self.numbering.last} repeated for longer than the "
                                       f"timeout")
            if not self.streaming:
                pacing.too_early(self.monotonic_ns(), self.rate_hz)
        gap, self._gap = self._gap, False
        stamps = Stamps(self.monotonic_ns(), self.wall_ns(), self.rate_hz, gap)
        blocks = maker.blocks(groups, len(bodies), self.slots, marks, stamps,
                              None if keep.all() else keep)
        return blocks if self.sensors is None else [self.sensors.block(b) for b in blocks]

    def frames(self, count: int | None = None) -> Iterator[Frame]:
        n = 0
        while count is None or n < count:
            yield self.read_frame()
            n += 1

    def set_landmarks(self, marks: Mapping[str, tuple[str, Sequence[float]]]) -> None:
        """The landmarks every frame carries from now on; from any thread (the daemon's control
        thread hands them over while the reader makes frames): a read-only copy, swapped whole."""
        self.settings.landmarks = MappingProxyType(dict(marks))
