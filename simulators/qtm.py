"""A simulated Qualisys Track Manager: a recorded trial served over QTM's real-time protocol
(docs/qtm.md), so that a QTM client, Qualisys's own ``qtm-rt`` among them, can be tested with
no QTM.

The protocol as served here: TCP, little endian (QTM's port 22223 is little endian from
protocol 1.8 on); every packet ``<II`` (its size, header included, and its type) and a body.
On connection the server says ``QTM RT Interface connected``. Commands, case-insensitive:

- ``Version 1.n`` (1.8 to 1.25): ``Version set to 1.n``; the version named in the parameters'
  root element;
- ``QTMVersion``, ``ByteOrder``, ``GetState`` (an event packet: connected, or streaming);
- ``GetParameters`` ``All``, ``General``, ``3D``, ``6D``, ``Force`` (any of them): one XML
  packet;
- ``GetCurrentFrame`` and ``StreamFrames AllFrames|Frequency:n|FrequencyDivisor:n`` of the
  components ``3D``, ``6D`` and ``Force``: data packets (``<qII`` timestamp in microseconds,
  frame number, component count; each component ``<II`` size and type): 3D, every labelled
  marker's ``x y z`` float32 mm, NaN where unseen; 6D, every body's ``x y z`` float32 mm and its
  rotation matrix as nine float32 read down its columns, NaN where the body is missing; Force,
  each plate of the trial with the frame's analog samples (:func:`plate_samples`), numbered on
  from the stream's first sample;
- ``StreamFrames Stop``.

Anything else is an error packet saying why, in one line; a packet larger than
:data:`MAX_PACKET` or of another type than a command closes that client, with an error packet
first. The frame counter runs on from client to client, as QTM's does.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from xml.sax.saxutils import escape

import numpy as np

from mocaplab.acquisition.protocol.frame import quaternion_to_matrix
from mocaplab.shared.addresses import LOOPBACK, QTM_PORT

from .scene import Scene

log = logging.getLogger(__name__)

HEADER = struct.Struct("<II")
DATA_HEAD = struct.Struct("<qII")
COMPONENT = struct.Struct("<II")
MAX_PACKET = 64 * 1024            # no command a client needs is longer
ERROR, COMMAND, XML, DATA, NO_MORE_DATA, EVENT = 0, 1, 2, 3, 4, 6
COMPONENT_3D, COMPONENT_FORCE, COMPONENT_6D = 1, 4, 5
QTM_COMPONENTS = {"3d": COMPONENT_3D, "6d": COMPONENT_6D, "force": COMPONENT_FORCE}
COP_THRESHOLD_N = 20.0            # below it a plate's application point is NaN
EVENT_CONNECTED, EVENT_RT_FROM_FILE_STARTED = 1, 8
VERSIONS = (8, 25)                # 1.8 to 1.25
QTM_VERSION = "QTM Version is 2024.2 (build 0): mocaplab simulator"


def packet(kind: int, body: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(body), kind) + body


def text_packet(kind: int, text: str) -> bytes:
    return packet(kind, text.encode() + b"\0")


class QtmScene:
    """A scene's frames as QTM's 3D, 6D and Force components, encoded once a frame when
    asked."""

    def __init__(self, scene: Scene, marker_names: list[str]) -> None:
        self.scene = scene
        # the bodies' markers, then the trial's other markers by their names (a gait lab's
        # heels and toes)
        named = scene.strays_mm.shape[1] == len(scene.stray_names) and scene.stray_names
        self.marker_names = list(marker_names) + (list(scene.stray_names) if named else [])
        n = scene.n_frames
        self.markers = np.concatenate(list(scene.markers_mm) + (
            [scene.strays_mm] if named else []), axis=1).astype("<f4")          # (n, M, 3)
        rot = np.full((n, len(scene.names), 3, 3), np.nan)
        ok = np.isfinite(scene.quaternion[..., 0])
        rot[ok] = quaternion_to_matrix(scene.quaternion[ok])
        # a body's nine rotation values read down the matrix's columns
        self.bodies = np.concatenate([scene.translation_mm, np.swapaxes(rot, 2, 3).reshape(
            n, len(scene.names), 9)], axis=2).astype("<f4")                        # (n, B, 12)
        self.forces = [plate_samples(p, n) for p in scene.plates]      # each (n, k, 9)

    def component(self, kind: int, i: int, number: int = 1) -> bytes:
        if kind == COMPONENT_3D:
            body = struct.pack("<Ihh", self.markers.shape[1], 0, 0) + self.markers[i].tobytes()
        elif kind == COMPONENT_FORCE:
            # each plate's samples of the frame, numbered on from the stream's first sample
            parts = [struct.pack("<i", len(self.forces))]
            for k, f in enumerate(self.forces):
                count = f.shape[1]
                parts.append(struct.pack("<iii", k + 1, count, (number - 1) * count + 1)
                             + f[i].tobytes())
            body = b"".join(parts)
        else:
            body = struct.pack("<ihh", self.bodies.shape[1], 0, 0) + self.bodies[i].tobytes()
        return COMPONENT.pack(COMPONENT.size + len(body), kind) + body

    def data(self, i: int, frame_number: int, kinds: list[int], timestamp_us: int) -> bytes:
        parts = b"".join(self.component(k, i, frame_number) for k in kinds)
        return packet(DATA, DATA_HEAD.pack(timestamp_us, frame_number, len(kinds)) + parts)

    def parameters(self, groups: set[str], version: str) -> str:
        s = self.scene
        root = f"QTM_Parameters_Ver_{version}"
        out = [f'<?xml version="1.0" encoding="UTF-8"?><{root}>']
        if groups & {"all", "general"}:
            out.append(f"<General><Frequency>{s.rate_hz:g}</Frequency><Capture_Time>"
                       f"{s.n_frames / s.rate_hz:g}</Capture_Time><Start_On_External_Trigger>"
                       f"False</Start_On_External_Trigger></General>")
        if groups & {"all", "3d"}:
            labels = "".join(f"<Label><Name>{escape(m)}</Name><RGBColor>0</RGBColor></Label>"
                             for m in self.marker_names)
            out.append(f"<The_3D><AxisUpwards>+Z</AxisUpwards><Labels>"
                       f"{len(self.marker_names)}</Labels>{labels}</The_3D>")
        if groups & {"all", "force"}:
            out.append(self._force_parameters())
        if groups & {"all", "6d"}:
            bodies = []
            for name, geom in zip(s.names, s.geometry):
                points = "".join(f'<Point X="{x:.6f}" Y="{y:.6f}" Z="{z:.6f}" Virtual="0" '
                                 f'PhysicalId="0"/>' for x, y, z in geom)
                bodies.append(f"<Body><Name>{escape(name)}</Name><Enabled>true</Enabled>"
                              f"<Color R=\"0\" G=\"0\" B=\"255\"/><Points>{points}</Points></Body>")
            out.append(f"<The_6D><Bodies>{len(s.names)}</Bodies>{''.join(bodies)}</The_6D>")
        out.append(f"</{root}>")
        return "".join(out)

    def _force_parameters(self) -> str:
        """The plates as QTM describes them: index, rate, corners (lab mm) and origin."""
        plates = []
        for k, p in enumerate(self.scene.plates):
            corners = "".join(f"<Corner{c + 1}><X>{x:.6f}</X><Y>{y:.6f}</Y><Z>{z:.6f}</Z>"
                              f"</Corner{c + 1}>" for c, (x, y, z) in
                              enumerate(p.geometry.corners.tolist()))
            ox, oy, oz = np.asarray(p.geometry.origin, dtype=float).tolist()
            plates.append(f"<Plate><Force_Plate_Index>{k + 1}</Force_Plate_Index>"
                          f"<Name>Force-plate {p.number}</Name><Type>C3D type "
                          f"{p.geometry.kind}</Type><Frequency>{p.rate_hz:g}</Frequency>"
                          f"<Location>{corners}</Location><Origin><X>{ox:.6f}</X><Y>{oy:.6f}"
                          f"</Y><Z>{oz:.6f}</Z></Origin></Plate>")
        return (f"<The_Force><Unit_Length>mm</Unit_Length><Unit_Force>N</Unit_Force>"
                f"{''.join(plates)}</The_Force>")


def plate_samples(plate, n_frames: int) -> np.ndarray:
    """A plate's load as QTM streams it, ``(n_frames, samples per frame, 9)`` float32: the
    force on the plate (N), its moment about the plate's surface centre (N m) and the point of
    application (mm, NaN below :data:`COP_THRESHOLD_N`), in lab axes."""
    from mocaplab.processing.numerics.plates import centre_of_pressure

    k = plate.samples_per_frame
    force, moment = plate.force[:n_frames * k], plate.moment[:n_frames * k]
    cop, _ = centre_of_pressure(plate.geometry, force, moment, threshold_n=COP_THRESHOLD_N)
    values = np.concatenate([force, moment / 1000.0, cop], axis=1)
    return values.reshape(n_frames, k, 9).astype("<f4")


class _Client:
    """One connection: its commands, and its stream when asked for."""

    def __init__(self, server: "QtmServer", conn: socket.socket) -> None:
        self.server, self.conn = server, conn
        self.version = f"1.{VERSIONS[1]}"
        self.buffer = b""
        self.stream: tuple[list[int], int] | None = None      # components, frame divisor
        self.next_due = 0.0

    def send(self, data: bytes) -> None:
        self.conn.sendall(data)

    def run(self) -> None:
        self.send(text_packet(COMMAND, "QTM RT Interface connected"))
        self.conn.settimeout(0.0)
        try:
            while not self.server.stopping.is_set():
                self._read()
                if self.stream is not None:
                    self._push()
                else:
                    self.server.stopping.wait(0.002)
        except (ConnectionError, OSError) as exc:
            log.info("qtm client gone: %s", exc)
        finally:
            self.conn.close()

    def _read(self) -> None:
        try:
            chunk = self.conn.recv(65536)
        except (BlockingIOError, socket.timeout):
            return
        if not chunk:
            raise ConnectionResetError("closed by the client")
        self.buffer += chunk
        while len(self.buffer) >= HEADER.size:
            size, kind = HEADER.unpack_from(self.buffer)
            if size < HEADER.size or size > MAX_PACKET:
                self.send(text_packet(ERROR, f"Packet size {size} is not from {HEADER.size} to "
                                             f"{MAX_PACKET} bytes"))
                raise ConnectionAbortedError(f"packet size {size}")
            if len(self.buffer) < size:
                return
            body, self.buffer = self.buffer[HEADER.size:size], self.buffer[size:]
            if kind != COMMAND:
                self.send(text_packet(ERROR, f"Packet type {kind} is not a command"))
                raise ConnectionAbortedError(f"packet type {kind}")
            self._command(body.rstrip(b"\0").decode("ascii", "replace").strip())

    def _command(self, text: str) -> None:
        words = text.split()
        verb = words[0].lower() if words else ""
        args = [w.lower() for w in words[1:]]
        scene = self.server.qtm
        if verb == "version" and len(args) == 1:
            minor = args[0][2:] if args[0].startswith("1.") else ""
            if minor.isdigit() and VERSIONS[0] <= int(minor) <= VERSIONS[1]:
                self.version = f"1.{int(minor)}"
                self.send(text_packet(COMMAND, f"Version set to {self.version}"))
            else:
                self.send(text_packet(ERROR, f"Version NOT supported: {words[1]} (1.8 to 1.25)"))
        elif verb == "qtmversion":
            self.send(text_packet(COMMAND, QTM_VERSION))
        elif verb == "byteorder":
            self.send(text_packet(COMMAND, "Byte order is little endian"))
        elif verb == "getstate":
            state = EVENT_RT_FROM_FILE_STARTED if self.stream else EVENT_CONNECTED
            self.send(packet(EVENT, bytes([state])))
        elif verb == "getparameters":
            groups = set(args) or {"all"}
            unknown = groups - {"all", "general", "3d", "6d", "force"}
            if unknown:
                self.send(text_packet(ERROR, f"Parse error: no parameters {sorted(unknown)[0]} "
                                             f"in this simulator (All, General, 3D, 6D, "
                                             f"Force)"))
            else:
                self.send(text_packet(XML, scene.parameters(groups, self.version)))
        elif verb == "getcurrentframe":
            kinds = self._components(args)
            if kinds is not None:
                self.send(self.server.frame_packet(kinds))
        elif verb == "streamframes":
            if args == ["stop"]:
                self.stream = None
                return
            divisor = self._divisor(args[:1])
            kinds = self._components(args[1:])
            if divisor is not None and kinds is not None:
                self.stream = (kinds, divisor)
                self.next_due = time.monotonic()
        else:
            self.send(text_packet(ERROR, f"Parse error: {text[:60]!r} is not a command this "
                                         f"simulator knows"))

    def _components(self, args: list[str]) -> list[int] | None:
        if not args or any(a not in QTM_COMPONENTS for a in args):
            bad = next((a for a in args if a not in QTM_COMPONENTS), "none")
            self.send(text_packet(ERROR, f"Parse error: component {bad!r} (this simulator "
                                         f"serves 3D, 6D and Force)"))
            return None
        return [QTM_COMPONENTS[a] for a in args]

    def _divisor(self, args: list[str]) -> int | None:
        rate = self.server.qtm.scene.rate_hz
        spec = args[0] if args else ""
        try:
            if spec == "allframes":
                return 1
            if spec.startswith("frequencydivisor:"):
                divisor = int(spec.split(":", 1)[1])
                if divisor >= 1:
                    return divisor
            elif spec.startswith("frequency:"):
                hz = float(spec.split(":", 1)[1])
                if math.isfinite(hz) and 0 < hz <= rate:
                    return max(1, int(round(rate / hz)))
        except ValueError:
            pass
        self.send(text_packet(ERROR, f"Parse error: {spec!r} is not AllFrames, Frequency:n (above "
                                     f"0, at most the {rate:g} Hz of the capture) or "
                                     f"FrequencyDivisor:n (n at least 1)"))
        return None

    def _push(self) -> None:
        if self.stream is None:
            return
        kinds, divisor = self.stream
        period = divisor / self.server.qtm.scene.rate_hz
        now = time.monotonic()
        if now < self.next_due:
            self.server.stopping.wait(min(self.next_due - now, 0.005))
            return
        out: list[bytes] = []
        while self.next_due <= now and len(out) < 64:        # those due, written together
            out.append(self.server.frame_packet(kinds, advance=divisor))
            self.next_due += period
        self.send(b"".join(out))


class QtmServer:
    """The simulated QTM on ``host:port`` (0: an ephemeral port), one thread a client."""

    client_class = _Client       # what serves a connection (a test's faulty one replaces it)

    def __init__(self, scene: Scene, marker_names: list[str], host: str = LOOPBACK,
                 port: int = QTM_PORT, *, announce: Callable[[str], None] = log.info,
                 first_frame: int = 1) -> None:
        self.qtm = QtmScene(scene, marker_names)
        self.sock = socket.create_server((host, port))
        self.address = self.sock.getsockname()[:2]
        self.stopping = threading.Event()
        self.announce = announce
        self.lock = threading.Lock()
        self.frame_number = first_frame       # runs on from client to client
        self.t0 = time.monotonic()
        self.threads: list[threading.Thread] = []

    def frame_packet(self, kinds: list[int], advance: int = 1) -> bytes:
        """The data packet of the next frame (the trial replayed in a loop)."""
        with self.lock:
            number = self.frame_number
            self.frame_number += advance
        i = (number - 1) % self.qtm.scene.n_frames
        stamp = int(round((number - 1) / self.qtm.scene.rate_hz * 1e6))
        return self.qtm.data(i, number, kinds, stamp)

    def start(self) -> "QtmServer":
        t = threading.Thread(target=self._accept, name="qtm-accept", daemon=True)
        t.start()
        self.threads.append(t)
        self.announce(f"qtm simulator listening on {self.address[0]}:{self.address[1]}")
        return self

    def _accept(self) -> None:
        self.sock.settimeout(0.1)
        while not self.stopping.is_set():
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            t = threading.Thread(target=self.client_class(self, conn).run, name="qtm-client",
                                 daemon=True)
            t.start()
            # the clients gone are let go: a client that reconnects all day keeps no list
            self.threads = [x for x in self.threads if x.is_alive()] + [t]

    def stop(self) -> None:
        self.stopping.set()
        self.sock.close()
        for t in self.threads:
            t.join(5)
