"""Qualisys QTM behind the tracker interface the acquisition daemon reads (docs/qtm.md), through
Qualisys's own client, ``qtm-rt`` (the ``[qtm]`` extra).

QTM's 6D bodies become the daemon's bodies, named as QTM names them; each body's markers are the
3D labelled markers the lab gives that body (``TrackerSettings.body_markers``, from the lab
file), matched by label. Frames keep QTM's frame numbers; a frame QTM sends twice is dropped, a
frame it skips is counted, and the first frame after QTM went away and came back is marked as a
gap, as for NDI trackers.

``qtm-rt`` is asyncio: it runs in a thread of its own, and its packets are handed to the reader
through a queue.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
import xml.etree.ElementTree as ET
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

from mocaplab.shared.addresses import QTM_PORT
from mocaplab.shared.errors import ConnectError, MocapError, QtmLost

from ..protocol.frame import (
    FRAME_INTS,
    PLATE_VALUES,
    POSE,
    FrameBlock,
    FrameLayout,
    PlateLayout,
    matrix_to_quaternion,
)
from .backend import TrackerIdentity, TrackerSettings
from .channel import TrackerStats
from .frames import Numbering, ToolSlot

log = logging.getLogger(__name__)

QTM_CONNECT_TIMEOUT_S = 5.0
READ_WAIT_S = 1.0
QUEUE_FRAMES = 100_000           # frames the reader may fall behind before the oldest go
MAX_PARAMETERS = 1024 * 1024     # QTM's parameters of a large lab are a few hundred kB
PACKET_CAP = 4 * 1024 * 1024     # a packet claiming more is no QTM's (a frame is kilobytes)
PACKET_HEADER = 8                # u32 size (the header included), u32 type; little-endian


class PacketFraming:
    """Every QTM packet's header checked as the bytes arrive, before Qualisys's client parses
    anything: a size below the header (whose packet would never end: the client's parser
    loops on it for ever) or above :data:`PACKET_CAP` (buffered without bound) is why the link
    is lost, one line."""

    def __init__(self) -> None:
        self.left = 0                # bytes of the current packet still to come
        self.head = b""              # a header split between two reads

    def problem(self, data: bytes) -> str | None:
        at, n = 0, len(data)
        while at < n:
            if self.left:
                take = min(self.left, n - at)
                self.left -= take
                at += take
                continue
            need = PACKET_HEADER - len(self.head)
            self.head += data[at:at + need]
            at += need
            if len(self.head) < PACKET_HEADER:
                break
            size = int.from_bytes(self.head[:4], "little")
            self.head = b""
            if not PACKET_HEADER <= size <= PACKET_CAP:
                return (f"a packet whose header claims {size:,} bytes (QTM's are "
                        f"{PACKET_HEADER} to {PACKET_CAP:,})")
            self.left = size - PACKET_HEADER
        return None


async def framed_connect(host: str, port: int, *, on_disconnect, timeout: float,
                         on_malformed=None, version: str = "1.25"):
    """``qtm_rt.connect`` with :class:`PacketFraming` in front of the client's parser: the
    same connection object, or None when QTM does not answer."""
    from qtm_rt.protocol import QRTCommandException, QTMProtocol
    from qtm_rt.qrt import QRTConnection

    class Framed(QTMProtocol):
        def __init__(self, **kw) -> None:
            super().__init__(**kw)
            self._framing = PacketFraming()
            self._refused: str | None = None

        def send_command(self, *args, **kw):
            if self._refused:                          # the link is being dropped: no reply
                raise QRTCommandException(self._refused)
            return super().send_command(*args, **kw)

        def data_received(self, data: bytes) -> None:
            if self._refused:
                return
            problem = self._framing.problem(data)
            if problem is not None:
                log.error("QTM at %s:%d sent %s; the link is dropped", host, port, problem)
                self._drop(f"QTM at {host}:{port} sent {problem}; the link is dropped")
                return
            try:
                super().data_received(data)
            except Exception as exc:  # noqa: BLE001 - a packet Qualisys's client cannot parse
                if on_malformed is not None:
                    on_malformed(exc)          # counted, and said once and every thousandth time
                self._drop(f"QTM at {host}:{port} sent a packet its client cannot parse")

        def _drop(self, reason: str) -> None:
            """The link dropped for ``reason``: what waits for a reply is told (none comes),
            and the stream, whose framing is lost, closed."""
            self._refused = reason
            for waiting in self.request_queue:
                if not waiting.done():
                    waiting.set_exception(QRTCommandException(reason))
            self.transport.close()

    loop = asyncio.get_running_loop()
    try:
        _, protocol = await loop.create_connection(
            lambda: Framed(loop=loop, on_event=None, on_disconnect=on_disconnect), host, port)
    except OSError:
        return None
    try:
        await asyncio.wait_for(protocol.set_version(version), timeout)
    except (QRTCommandException, TypeError, asyncio.TimeoutError):
        if protocol.transport is not None:
            protocol.transport.close()
        if protocol._refused:
            raise QtmLost(protocol._refused) from None
        return None
    return QRTConnection(protocol, timeout=timeout)



def qtm_address(url: str) -> tuple[str, int]:
    """``qtm://HOST[:PORT]`` as a host and port (22223 by default)."""
    rest = url.removeprefix("qtm://")
    host, _, port = rest.partition(":")
    if not host or (port and not port.isdigit()) or "/" in rest:
        raise MocapError(f"{url!r} is not a QTM address (qtm://HOST[:PORT])")
    return host, int(port) if port else QTM_PORT


def qtm_plates(root: ET.Element, rate_hz: float) -> tuple[PlateLayout, ...]:
    """The force plates of QTM's parameters (``The_Force/Plate``): index, analog rate and
    corners; each plate's samples per frame its rate over the frame rate."""
    out = []
    for plate in root.findall("The_Force/Plate"):
        number = int(plate.findtext("Force_Plate_Index") or "0")
        rate = float(plate.findtext("Frequency") or "nan")
        corners = tuple(float(plate.findtext(f"Location/Corner{c}/{a}") or "nan")
                        for c in range(1, 5) for a in "XYZ")
        per_frame = int(round(rate / rate_hz)) if rate_hz > 0 and np.isfinite(rate) else 0
        if not 1 <= number <= 255 or not 1 <= per_frame <= 1000 or \
                not np.isfinite(corners).all():
            raise ValueError(f"force plate {number}: index, rate {rate:g} Hz or corners are "
                             f"not a plate's")
        out.append(PlateLayout(number, per_frame, rate, corners))
    return tuple(out)


class QtmTracker:
    """The tracker interface over QTM (see the module's doc): ``connect``, ``load_tools``,
    ``start``, ``read_blocks``, ``interrupt``, ``close``, ``set_landmarks``."""

    def __init__(self, url: str, settings: TrackerSettings | None = None) -> None:
        self.url = url
        self.host, self.port = qtm_address(url)
        self.settings = settings or TrackerSettings()
        self.slots: dict[int, ToolSlot] = {}
        self.stats = TrackerStats()
        self.rate_hz = 0.0
        self.version = ""
        self.waiting = True                  # no link was ever made
        self.recovering = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._conn = None
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_FRAMES)
        self._ready = threading.Condition()
        self._lost: str | None = None
        self._interrupted = threading.Event()
        self.numbering = Numbering(self.stats)   # the frame numbers delivered so far
        self._gap = False
        self._labels: list[str] = []
        self._bodies: list[str] = []
        self.plates: tuple[PlateLayout, ...] = ()     # QTM's force plates, streamed if any
        self.short_plates = 0                         # frames a plate sent too few samples in
        self._marker_index: list[np.ndarray] = []
        self._points: list[tuple[str, int]] = []      # (lab point, QTM label index)
        self._generation = 0

    @classmethod
    def open(cls, url: str, settings: TrackerSettings | None = None, *, wait: bool = False,
             **_) -> "QtmTracker":
        return cls(url, settings)

    def identity(self) -> TrackerIdentity:
        """QTM names its parameters' version, not a camera system's serial number."""
        return TrackerIdentity("Qualisys", self.version or "QTM", f"qtm-{self.host}:{self.port}")

    # --- the asyncio side --------------------------------------------------------------------

    def _run(self, coro, timeout_s: float = QTM_CONNECT_TIMEOUT_S):
        """Run ``coro`` on the client's loop and wait for it, in slices, so that
        :meth:`interrupt` ends the wait at once."""
        import concurrent.futures

        if self._loop is None:
            self._loop = asyncio.new_event_loop()
            self._thread = threading.Thread(target=self._loop.run_forever, name="qtm-client",
                                            daemon=True)
            self._thread.start()
        future = asyncio.run_coroutine_threadsafe(coro, self._loop)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return future.result(0.1)
            except concurrent.futures.TimeoutError:
                if self._interrupted.is_set() or time.monotonic() > deadline:
                    future.cancel()
                    raise ConnectError(f"QTM at {self.host}:{self.port}: "
                                       + ("interrupted" if self._interrupted.is_set()
                                          else "no answer")) from None

    def _on_packet(self, packet) -> None:
        try:
            _, markers = packet.get_3d_markers()
            _, bodies = packet.get_6d()
            forces = packet.get_force()[1] if self.plates else []
            number, stamp = int(packet.framenumber), int(packet.timestamp)
        except Exception as exc:  # noqa: BLE001  (any malformed packet: qtm-rt parses lazily)
            self.stats.crc_errors += 1
            if self.stats.crc_errors == 1 or self.stats.crc_errors % 1000 == 0:
                log.error("QTM at %s:%d: a data packet that is not QTM's (%s: %s); left out "
                          "(%d so far)", self.host, self.port, type(exc).__name__, exc,
                          self.stats.crc_errors)
            return
        with self._ready:
            self._queue.append((number, stamp, time.monotonic_ns(), time.time_ns(), markers,
                                bodies, forces))
            self._ready.notify()

    def _malformed(self, exc: Exception) -> None:
        """A packet Qualisys's client could not parse (the link is dropped with it): counted
        with the corrupted packets, logged the first time and every thousandth."""
        self.stats.crc_errors += 1
        if self.stats.crc_errors == 1 or self.stats.crc_errors % 1000 == 0:
            log.error("QTM at %s:%d: a packet its client cannot parse (%s: %s); the link is "
                      "dropped (%d so far)", self.host, self.port, type(exc).__name__, exc,
                      self.stats.crc_errors)

    def _on_disconnect(self, generation: int) -> None:
        with self._ready:
            if generation == self._generation:      # not an old connection's late word
                self._lost = f"QTM at {self.host}:{self.port} closed the connection"
                self._ready.notify()

    async def _connect(self):
        self._generation += 1
        gen = self._generation
        conn = await framed_connect(self.host, self.port,
                                    on_disconnect=lambda _exc: self._on_disconnect(gen),
                                    on_malformed=self._malformed,
                                    timeout=QTM_CONNECT_TIMEOUT_S)
        if conn is None:
            raise ConnectError(f"QTM at {self.host}:{self.port} does not answer")
        xml = await conn.get_parameters(["general", "3d", "6d", "force"])
        return conn, xml

    # --- the tracking sequence ----------------------------------------------------------------

    def connect(self) -> None:
        """Connect to QTM and read its parameters (frequency, 3D labels, 6D bodies)."""
        self.close_link()
        try:
            self._conn, xml = self._run(self._connect())
        except ConnectError:
            raise
        except (OSError, TimeoutError, asyncio.TimeoutError, asyncio.CancelledError) as exc:
            raise ConnectError(f"QTM at {self.host}:{self.port}: {exc or 'no answer'}") from None
        except ImportError:
            raise MocapError("QTM trackers need Qualisys's client: pip install "
                             "'mocaplab[qtm]'") from None
        if not self.waiting:
            self.stats.reconnects += 1
            self._gap = True
        self.waiting = False
        self._lost = None
        if len(xml) > MAX_PARAMETERS:
            self.close_link()
            raise QtmLost(f"QTM at {self.host}:{self.port}: its parameters are {len(xml):,} "
                          f"bytes, more than QTM's ever are ({MAX_PARAMETERS:,})")
        try:
            root = ET.fromstring(xml)
            self.rate_hz = float(root.findtext("General/Frequency") or "nan")
            self._labels = [e.text or "" for e in root.findall("The_3D/Label/Name")]
            self._bodies = [e.text or "" for e in root.findall("The_6D/Body/Name")]
            self.plates = qtm_plates(root, self.rate_hz)
        except (ET.ParseError, ValueError, TypeError) as exc:
            raise QtmLost(f"QTM at {self.host}:{self.port}: its parameters are not QTM's "
                          f"({exc})") from None
        self.version = f"QTM {root.tag.removeprefix('QTM_Parameters_Ver_')}"

    def load_tools(self) -> None:
        """Each 6D body a tool, its markers the lab's markers of that body found among the 3D
        labels."""
        label = {n: i for i, n in enumerate(self._labels)}
        marks = self.settings.body_markers
        self.slots = {}
        self._marker_index = []
        for k, name in enumerate(self._bodies):
            wanted = marks.get(name, ())
            self._marker_index.append(np.array([label.get(m, -1) for m in wanted], dtype=int))
            self.slots[k + 1] = ToolSlot(k + 1, name, len(wanted))
        # the lab's points off the bodies that QTM labels, carried as named points
        self._points = [(p, label[p]) for p in self.settings.qtm.points if p in label]
        log.info("qtm bodies: %s", ", ".join(self._bodies))

    def start(self) -> None:
        components = ["3d", "6d"] + (["force"] if self.plates else [])

        async def stream():
            await self._conn.stream_frames(components=components, on_packet=self._on_packet)

        self._run(stream())

    def read_blocks(self, *, timeout_s: float | None = None) -> list[FrameBlock]:
        """The frames received since the last call, as one block; waits for at least one.
        Raises :class:`QtmLost` when QTM went away (the daemon reconnects)."""
        deadline = time.monotonic() + (timeout_s or READ_WAIT_S * 5)
        with self._ready:
            while not self._queue:
                if self._lost:
                    raise QtmLost(self._lost)
                if self._interrupted.is_set():
                    raise MocapError("interrupted")
                left = deadline - time.monotonic()
                if left <= 0:
                    self.stats.timeouts += 1
                    raise QtmLost(f"QTM at {self.host}:{self.port} sends no frames")
                self._ready.wait(min(left, READ_WAIT_S))
            packets = list(self._queue)
            self._queue.clear()
        block = self._block(packets)
        return [block] if block is not None else []

    def _block(self, packets) -> FrameBlock | None:
        # the rule of every tracker (frames.Numbering): the same number again is a repeat; one
        # below the last is a new count (a new measurement, a relay renumbering, a new link),
        # delivered, its first frame flagged as a gap
        fresh = self.numbering.new(np.array([p[0] for p in packets], dtype=np.int64))
        restarts = [int(fresh[:i].sum()) for i in self.numbering.restarts]
        keep = [p for p, new in zip(packets, fresh) if new]
        if not keep:
            return None
        names = tuple(s.name for s in self.slots.values())
        counts = tuple(s.n_markers or 0 for s in self.slots.values())
        marks = self.settings.landmarks
        points = [(p, i) for p, i in self._points if p not in marks]   # a landmark wins
        virtual = tuple(marks) + tuple(p for p, _ in points)
        layout = FrameLayout(names, tuple(self.slots), counts, virtual, self.plates)
        n, b = len(keep), len(names)
        ints = np.zeros((n, layout.n_ints), dtype=np.int64)
        floats = np.full((n, layout.n_floats), np.nan)
        for r, (number, stamp, host_ns, wall_ns, markers, bodies, forces) in enumerate(keep):
            ints[r, :FRAME_INTS] = (number, host_ns, wall_ns, 0, 0, 0)
            floats[r, 0] = stamp / 1e6
            xyz = np.array([tuple(m) for m in markers], dtype=float).reshape(-1, 3)
            at = 1 + POSE * b
            poses = {}
            for k in range(b):
                visible = False
                if k < len(bodies):                  # a body the packet lacks is missing
                    position, rotation = bodies[k]
                    t = np.array(tuple(position), dtype=float)
                    rot = np.array(rotation.matrix, dtype=float).reshape(3, 3, order="F")
                    visible = bool(np.isfinite(t).all() and np.isfinite(rot).all())
                ints[r, FRAME_INTS + k] = 0 if visible else 1
                if visible:
                    q = matrix_to_quaternion(rot[None])[0]
                    floats[r, 1 + POSE * k:1 + POSE * (k + 1)] = (*q, *t, 0.0)
                    poses[names[k]] = (rot, t)
                idx = self._marker_index[k] if k < len(self._marker_index) else np.empty(0, int)
                pts = np.full((len(idx), 3), np.nan)
                ok = (idx >= 0) & (idx < len(xyz))
                pts[ok] = xyz[idx[ok]]
                floats[r, at:at + 3 * len(idx)] = pts.ravel()
                at += 3 * len(idx)
            for v in virtual[:len(marks)]:
                body, local = marks[v]
                if body in poses:
                    rot, t = poses[body]
                    floats[r, at:at + 3] = t + rot @ np.asarray(local, dtype=float)
                at += 3
            for _, i in points:
                if i < len(xyz):                     # a packet short of the label: unseen
                    floats[r, at:at + 3] = xyz[i]
                at += 3
            self._plate_samples(floats[r, at:], forces)
        if self._gap:
            ints[0, 4] = 1
            self._gap = False
        ints[restarts, 4] = 1
        return FrameBlock(layout, ints, floats, np.empty((0, 3)))

    def _plate_samples(self, out: np.ndarray, forces) -> None:
        """A packet's force component into a frame's plate floats: each plate's force (N) and
        moment (QTM's N m, as N mm); NaN for samples the packet lacks."""
        got = {int(plate.id): samples for plate, samples in forces}
        at = 0
        for p in self.plates:
            samples = got.get(p.number, [])
            k = min(len(samples), p.samples_per_frame)
            if len(samples) != p.samples_per_frame:
                self.short_plates += 1
                if self.short_plates == 1 or self.short_plates % 1000 == 0:
                    log.warning("QTM at %s:%d: plate %d sent %d samples in a frame, not %d; "
                                "the others are missing (%d so far)", self.host, self.port,
                                p.number, len(samples), p.samples_per_frame, self.short_plates)
            if k:
                v = np.array([tuple(x)[:6] for x in samples[:k]], dtype=float)
                v[:, 3:6] *= 1000.0
                out[at:at + PLATE_VALUES * k] = v.ravel()
            at += p.n_floats

    def set_landmarks(self, marks: Mapping[str, tuple[str, Sequence[float]]]) -> None:
        self.settings.landmarks = MappingProxyType(dict(marks))

    def interrupt(self) -> None:
        self._interrupted.set()
        with self._ready:
            self._ready.notify_all()

    def close_link(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None and self._loop is not None:
            def disconnect() -> None:
                if conn._protocol.transport is not None:      # not already lost
                    conn.disconnect()

            self._loop.call_soon_threadsafe(disconnect)

    def close(self) -> None:
        self.close_link()
        loop, self._loop = self._loop, None
        if loop is not None:
            loop.call_soon_threadsafe(loop.stop)
            if self._thread is not None:
                self._thread.join(5)
            loop.close()
