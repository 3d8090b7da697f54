"""The bus's sockets: ZeroMQ PUB/SUB carrying the messages of :mod:`.messages`.

Publishing never blocks: a subscriber that cannot keep up loses messages at its high-water mark
(a PUB socket drops them silently, for that subscriber only), and sees the loss as a jump in
``seq`` on the next message it gets. Every socket binds to loopback unless told otherwise
(:mod:`.security`).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import zmq

from mocaplab.shared.addresses import BUS_ENDPOINT
from mocaplab.shared.errors import BusError

from ..protocol.frame import Frame, FrameBlock
from .messages import (
    TOPIC_ANGLES,
    TOPIC_FRAME,
    TOPIC_STATUS,
    TOPICS,
    decode_frames,
    encode_frame,
    encode_frames,
    frame_count,
    header_of,
)
from .schema import Status, encode_status
from .security import Curve, secure

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = BUS_ENDPOINT
SEND_HWM = 10_000


class Publisher:
    """Binds a PUB socket; :attr:`endpoint` is the address actually bound (port 0 allowed as
    ``tcp://127.0.0.1:*``)."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, context: zmq.Context | None = None,
                 curve: Curve | None = None, insecure: bool = False, hwm: int = SEND_HWM) -> None:
        self._own = context is None
        self.context = context or zmq.Context()
        self.sock = self.context.socket(zmq.PUB)
        self.sock.sndhwm = hwm
        self.sock.linger = 0
        try:
            secure(self.sock, endpoint, curve, insecure, server=True)
            self.sock.bind(endpoint)
        except (zmq.ZMQError, BusError) as exc:
            self.close()
            raise BusError(f"cannot bind {endpoint}: {exc}") from None
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.seq: dict[bytes, int] = {t: 0 for t in TOPICS}
        self.dropped = 0

    def send(self, parts: list[bytes]) -> bool:
        """Queue a message without blocking; False (and counted) when the queue is full."""
        try:
            self.sock.send_multipart(parts, flags=zmq.NOBLOCK, copy=False)
            return True
        except zmq.Again:
            self.dropped += 1
            return False

    def next_seq(self, topic: bytes, n: int = 1) -> int:
        """The sequence number of the next message on ``topic`` (of its first frame, for a
        message of ``n`` frames: each frame has one)."""
        first = self.seq[topic] + 1
        self.seq[topic] += n
        return first

    def frame(self, frame: Frame) -> bool:
        return self.send(encode_frame(frame, self.next_seq(TOPIC_FRAME)))

    def frames(self, block: FrameBlock) -> bool:
        return self.send(encode_frames(block, self.next_seq(TOPIC_FRAME, len(block))))

    def status(self, status: Status) -> bool:
        """A ``status.`` message of ``status``."""
        return self.send([TOPIC_STATUS, encode_status(status, self.next_seq(TOPIC_STATUS))])

    def close(self) -> None:
        self.sock.close(linger=0)
        if self._own:
            self.context.term()


@dataclass
class Received:
    """One message as a subscriber sees it, with the messages (frames, for ``frame.``) it lost
    before it on that topic. A ``frame.`` message of ``n`` frames holds the sequence numbers
    ``seq`` to ``seq + n - 1``; a subscriber that decodes frames gives them one at a time."""

    topic: bytes
    seq: int
    header: dict
    frame: Frame | None = None
    lost: int = 0
    parts: list[bytes] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Frames in the message (1 for any other topic)."""
        return frame_count(self.header) if self.topic in (TOPIC_FRAME, TOPIC_ANGLES) else 1


class Subscriber:
    """Connects a SUB socket to a publisher; iterate to receive decoded messages.

    ZeroMQ gives no word when a subscription reaches the publisher: what is published before
    that is not delivered. :attr:`joined` is set when the first message arrives, so another
    thread (a test, a launcher) can wait until this subscriber is really receiving.
    """

    def __init__(self, endpoint: str, topics: tuple[bytes, ...] = (TOPIC_FRAME,), *,
                 context: zmq.Context | None = None, curve: Curve | None = None,
                 insecure: bool = False, hwm: int = 1000, decode_frames: bool = True) -> None:
        self._own = context is None
        self.decode_frames = decode_frames   # False: frames stay as their parts (msg.parts)
        self.context = context or zmq.Context()
        self.sock = self.context.socket(zmq.SUB)
        self.sock.rcvhwm = hwm
        self.sock.linger = 0
        secure(self.sock, endpoint, curve, insecure, server=False)
        for t in topics:
            self.sock.setsockopt(zmq.SUBSCRIBE, t)
        self.sock.connect(endpoint)
        self.last: dict[bytes, int] = {}
        self.lost = 0
        self.received = 0
        self.joined = threading.Event()
        self._split: collections.deque[Received] = collections.deque()  # a block's frames

    def receive(self, timeout_s: float | None = None) -> Received | None:
        """The next message (with ``decode_frames``, the next frame), or None after
        ``timeout_s``."""
        if self._split:
            return self._split.popleft()
        if timeout_s is not None and not self.sock.poll(int(timeout_s * 1000)):
            return None
        parts = self.sock.recv_multipart()
        header = header_of(parts)
        topic, seq = parts[0], int(header["seq"])
        msg = Received(topic, seq, header, None, 0, parts)
        self.received += msg.n
        self.joined.set()
        prev = self.last.get(topic)
        if prev is not None and seq > prev + 1:
            msg.lost = seq - prev - 1
            self.lost += msg.lost
        self.last[topic] = seq + msg.n - 1
        if topic == TOPIC_FRAME and self.decode_frames:
            _, block = decode_frames(parts, header)
            for i, frame in enumerate(block.frames()):
                self._split.append(Received(topic, seq + i, header, frame,
                                            msg.lost if i == 0 else 0, parts))
            return self._split.popleft()
        return msg

    def receive_until(self, condition, timeout_s: float) -> Received | None:
        """The first message for which ``condition(msg)`` holds (others are read and passed
        over), or None once ``timeout_s`` has passed: waiting on the stream, not the clock."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.receive(timeout_s=left)
            if msg is not None and condition(msg):
                return msg
        return None

    def __iter__(self) -> Iterator[Received]:
        while True:
            msg = self.receive()
            if msg is not None:
                yield msg

    def close(self) -> None:
        self.sock.close(linger=0)
        if self._own:
            self.context.term()


class PeerWatch:
    """Says, once, that a process this one listens to has not been heard from yet (a recorder
    or a monitor started before its daemon waits for it, and says so), and, once, that it is
    heard from at last. :meth:`tick` in the receiving loop, :meth:`heard` for each message."""

    def __init__(self, what: str, where: str, *, after_s: float = 2.0) -> None:
        self.what, self.where, self.after_s = what, where, after_s
        self.started = time.monotonic()
        self.ever = False
        self.said = False

    def heard(self) -> None:
        if not self.ever:
            self.ever = True
            if self.said:
                log.info("%s at %s: heard from", self.what, self.where)

    def tick(self) -> None:
        if not self.ever and not self.said and time.monotonic() - self.started > self.after_s:
            self.said = True
            log.warning("waiting for %s at %s: no word from it yet", self.what, self.where)
