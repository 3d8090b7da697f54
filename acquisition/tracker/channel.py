"""The command channel to a tracker: one Combined API command out, its reply back, over any
transport, with the retries a serial line needs (the application layer above the transport and
the framing codec, as pyserial and pymodbus keep them apart).

A garbled reply or a timeout is retried after the input is flushed; ``RESET`` in place of a
reply is the device rebooting; a retried ``TSTART``/``TSTOP`` whose first attempt took effect
(only its reply lost) meets ``ERROR0C`` and counts as done. :meth:`CommandChannel.interrupt`,
from any thread, ends whatever the channel waits for within a slice.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from mocaplab.shared.errors import DeviceReset, ProtocolError, TransportError, TransportTimeout

from ..protocol.codec import AsciiReply, Reply, ReplyDecoder, StreamedReply, encode_command
from ..protocol.errors import Code, error_reply
from ..protocol.replies import check_reply

log = logging.getLogger(__name__)

# A retried command whose first attempt took effect (its reply lost) meets this answer.
ALREADY_DONE = dict.fromkeys(("TSTART", "TSTOP"), error_reply(Code.INVALID_MODE))


@dataclass
class TrackerStats:
    """Counters of what happened on the link."""

    commands: int = 0
    frames: int = 0
    repeated: int = 0
    skipped: int = 0
    crc_errors: int = 0
    timeouts: int = 0
    retries: int = 0
    reconnects: int = 0


class CommandChannel:
    """Commands and replies over one transport (``settings``: ``timeout_s`` and ``retries``).
    Replies pushed by ``STREAM`` that arrive while a command waits are kept apart for the
    caller that reads them."""

    INTERRUPT_SLICE_S = 0.1   # the longest a wait goes on unaware of interrupt()
    DRAIN_READS = 16          # reads, at most, of what has arrived for one block of frames
    CLOSE_TIMEOUT_S = 0.3     # each goodbye command of close() waits no longer

    def __init__(self, transport, settings) -> None:
        self.transport = transport
        self.settings = settings
        self.decoder = ReplyDecoder()
        self.stats = TrackerStats()
        self._cancel = threading.Event()       # interrupt(): give up waiting, now
        self._queue: list[Reply] = []
        self._streamed: list[StreamedReply] = []
        self._closing = False                  # closing: one short try per goodbye command

    def _receive(self, timeout_s: float, *, streamed: bool = False) -> Reply:
        """The next command reply (or, with ``streamed``, the next pushed reply); pushed
        replies that arrive while waiting for a command's are kept for :meth:`read_frame`."""
        queue = self._streamed if streamed else self._queue
        deadline = time.monotonic() + timeout_s
        while not queue:
            if self._cancel.is_set() and not self._closing:
                raise TransportError("interrupted: the tracker is being closed")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TransportTimeout(f"no {'streamed ' if streamed else ''}reply within "
                                       f"{timeout_s:g} s")
            # short slices, so that interrupt() is noticed within one
            error = self._take(self.transport.read(min(remaining, self.INTERRUPT_SLICE_S)))
            if error is not None and not queue:
                raise error
        return queue.pop(0)

    def _take(self, data: bytes) -> ProtocolError | None:
        """Decode ``data`` into the queues; the first garbled reply in it, if any."""
        error = None
        for item in self.decoder.feed(data):
            if isinstance(item, StreamedReply):
                self._streamed.append(item)
            elif isinstance(item, ProtocolError):
                error = error or item
            else:
                self._queue.append(item)
        return error

    def received_streamed(self, limit: int) -> list[StreamedReply]:
        """The pushed replies that have arrived by now (at most ``limit``), without waiting:
        at high rates the frames that came while the last ones were handled, taken together.
        A garbled one among them is passed over (its frame number is seen as skipped)."""
        for _ in range(self.DRAIN_READS):       # bytes that keep trickling in wait their turn
            if len(self._streamed) >= limit:
                break
            data = self.transport.read(0.0)
            if not data:
                break
            if self._take(data) is not None:
                self.stats.crc_errors += 1
        taken, self._streamed = self._streamed[:limit], self._streamed[limit:]
        return taken

    def command(self, name: str, params: str = "", *, timeout_s: float | None = None) -> Reply:
        """Send a command and return its reply; garbled replies and timeouts are retried.

        Raises :class:`DeviceError` for ``ERRORxx``, :class:`DeviceReset` when the device answers
        ``RESET`` (it rebooted), :class:`TransportTimeout` or :class:`ProtocolError` when the
        retries run out.
        """
        wire = encode_command(name, params)
        timeout = self.settings.timeout_s if timeout_s is None else timeout_s
        attempts = self.settings.ndi.retries + 1
        if self._closing:                       # goodbye commands: one short try each
            timeout, attempts = min(timeout, self.CLOSE_TIMEOUT_S), 1
        last: Exception | None = None
        for attempt in range(attempts):
            if attempt:
                self.stats.retries += 1
            self.stats.commands += 1
            self.transport.write(wire)
            try:
                reply = self._receive(timeout)
            except (ProtocolError, TransportTimeout) as exc:
                if isinstance(exc, ProtocolError):
                    self.stats.crc_errors += 1
                else:
                    self.stats.timeouts += 1
                log.warning("%s %s: %s; retrying", name, params, exc)
                last = exc
                self._resync()
                continue
            if isinstance(reply, AsciiReply):
                text = reply.text
                if text == "RESET":
                    raise DeviceReset(f"the tracker answered {name} with RESET: it was reset")
                if attempt and text == ALREADY_DONE.get(name):
                    # The first attempt took effect and only its reply was lost.
                    log.warning("%s: the retry found it already done", name)
                    return AsciiReply(b"OKAY")
                check_reply(text, f"{name} {params}".strip())
            return reply
        assert last is not None
        raise last

    def _resync(self) -> None:
        self.transport.flush_input()
        self.decoder.reset()
        self._queue.clear()
        self._streamed.clear()

    def text(self, name: str, params: str = "", **kw) -> str:
        reply = self.command(name, params, **kw)
        if not isinstance(reply, AsciiReply):
            raise ProtocolError(f"{name}: expected an ASCII reply, got a binary one")
        return reply.text

    def interrupt(self) -> None:
        """From another thread: whatever the tracker's thread is waiting for (a reply, a frame,
        a recovery's back-off) ends within :attr:`INTERRUPT_SLICE_S` with a
        :class:`TransportError`, so that thread can exit; then :meth:`close` from any thread."""
        self._cancel.set()
