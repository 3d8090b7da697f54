"""The frame bus: ZeroMQ PUB/SUB with multipart messages, no pickle (schema in docs/bus.md).

A message is ``[topic, header, *buffers]``: the topic with its terminating dot (``frame.``,
``status.``, ``angles.``, ``event.``), a small versioned JSON header, then raw little-endian
float64 arrays described by the header. Publishing never blocks: a subscriber that cannot keep up
loses messages at its high-water mark (a PUB socket drops them silently, for that subscriber
only), and sees the loss as a jump in ``seq`` on the next message it gets.

Every socket binds to loopback unless told otherwise; another address needs CURVE keys (made by
``mocaplab keys``) or an explicit ``insecure=True``.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import zmq

from mocaplab.common import BUS_ENDPOINT

from ..protocol.errors import BusError
from ..protocol.frame import BodyState, Frame

log = logging.getLogger(__name__)

SCHEMA = 1
TOPIC_FRAME = b"frame."
TOPIC_STATUS = b"status."
TOPIC_ANGLES = b"angles."
TOPIC_EVENT = b"event."
TOPICS = (TOPIC_FRAME, TOPIC_STATUS, TOPIC_ANGLES, TOPIC_EVENT)
DEFAULT_ENDPOINT = BUS_ENDPOINT
SEND_HWM = 10_000
_F8 = np.dtype("<f8")


# --- encoding ----------------------------------------------------------------------------------

def encode_frame(frame: Frame, seq: int) -> list[bytes]:
    """``frame.`` message parts for ``frame`` with sequence number ``seq``."""
    bodies = frame.bodies
    pose = np.empty((len(bodies), 7), dtype=_F8)
    for i, b in enumerate(bodies):
        pose[i, :4] = b.quaternion
        pose[i, 4:] = b.translation_mm
    markers = np.concatenate([b.markers_mm for b in bodies]).astype(_F8) if bodies \
        else np.empty((0, 3), dtype=_F8)
    virtual_names = list(frame.virtual_mm)
    virtual = np.array([frame.virtual_mm[n] for n in virtual_names], dtype=_F8).reshape(-1, 3)
    strays = np.asarray(frame.strays_mm, dtype=_F8).reshape(-1, 3)
    header = {
        "v": SCHEMA, "seq": seq, "frame": frame.frame_number, "t_device_s": frame.t_device_s,
        "t_host_ns": frame.t_host_ns, "t_wall_ns": frame.t_wall_ns, "gap": frame.gap,
        "system_status": frame.system_status,
        "bodies": [{"name": b.name, "handle": b.handle, "status": b.status,
                    "port_status": b.port_status, "error_mm": _json_float(b.fit_error_mm),
                    "n_markers": len(b.markers_mm), "out_of_volume": b.out_of_volume}
                   for b in bodies],
        "virtual": virtual_names, "n_strays": len(strays),
    }
    return [TOPIC_FRAME, json.dumps(header, separators=(",", ":")).encode(),
            pose.tobytes(), markers.tobytes(), virtual.tobytes(), strays.tobytes()]


def _json_float(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def _array(buf: bytes, rows: int, cols: int, what: str) -> np.ndarray:
    if len(buf) != rows * cols * 8:
        raise BusError(f"{what} buffer holds {len(buf)} bytes, the header says "
                       f"{rows} x {cols} float64")
    return np.frombuffer(buf, dtype=_F8).reshape(rows, cols)


def header_of(parts: list[bytes]) -> dict:
    """The decoded header of a message; raises :class:`BusError` for a wrong topic or schema."""
    if len(parts) < 2 or parts[0] not in TOPICS:
        raise BusError(f"not a mocaplab bus message (topic {parts[0][:16] if parts else b''!r})")
    try:
        header = json.loads(parts[1])
    except (ValueError, UnicodeDecodeError) as exc:
        raise BusError(f"{parts[0].decode()} header is not JSON: {exc}") from None
    version = header.get("v") if isinstance(header, dict) else None
    if version != SCHEMA:
        raise BusError(f"{parts[0].decode()} header schema {version!r} is not {SCHEMA}")
    return header


def decode_frame(parts: list[bytes], header: dict | None = None) -> tuple[int, Frame]:
    """``(seq, Frame)`` from ``frame.`` message parts (``header``: theirs, already decoded)."""
    if header is None:
        header = header_of(parts)
    if parts[0] != TOPIC_FRAME or len(parts) != 6:
        raise BusError(f"a frame message has 6 parts, got {len(parts)} on {parts[0]!r}")
    specs = header["bodies"]
    # one writable copy per buffer; bodies and virtual markers are views into it
    pose = _array(parts[2], len(specs), 7, "pose").copy()
    total = sum(int(s["n_markers"]) for s in specs)
    markers = _array(parts[3], total, 3, "markers").copy()
    virtual = _array(parts[4], len(header["virtual"]), 3, "virtual marker").copy()
    strays = _array(parts[5], int(header["n_strays"]), 3, "stray").copy()
    bodies = []
    at = 0
    for i, s in enumerate(specs):
        n = int(s["n_markers"])
        err = s["error_mm"]
        bodies.append(BodyState(s["name"], int(s["handle"]), s["status"], pose[i, :4],
                                pose[i, 4:], float("nan") if err is None else float(err),
                                int(s["port_status"]), markers[at:at + n],
                                bool(s["out_of_volume"])))
        at += n
    frame = Frame(int(header["frame"]), float(header["t_device_s"]), int(header["t_host_ns"]),
                  int(header["t_wall_ns"]), tuple(bodies), strays,
                  int(header["system_status"]), bool(header["gap"]),
                  dict(zip(header["virtual"], virtual)))
    return int(header["seq"]), frame


def encode_json(topic: bytes, seq: int, payload: dict) -> list[bytes]:
    """A ``status.`` or ``event.`` message: the header carries the payload."""
    return [topic, json.dumps({"v": SCHEMA, "seq": seq, **payload},
                              separators=(",", ":")).encode()]


# --- security ----------------------------------------------------------------------------------

def is_loopback(endpoint: str) -> bool:
    """Whether a ``tcp://host:port`` endpoint (or ``ipc://``/``inproc://``) stays on this host."""
    parts = urlsplit(endpoint)
    if parts.scheme in ("ipc", "inproc"):
        return True
    host = parts.hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


AUTHORIZED = "authorized"        # the keys folder's list of admitted clients' public keys
CLIENT_NAME_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")


@dataclass(frozen=True)
class Curve:
    """CURVE keys: this side's key pair; for a client, the server's public key; for a server,
    the folder of the client public keys it admits (``authorized``: every other client is
    refused by the authenticator, so the keys authenticate, not only encrypt)."""

    public: bytes
    secret: bytes
    server_public: bytes | None = None
    authorized: Path | None = None

    @classmethod
    def load(cls, secret_file: Path, server_public_file: Path | None = None) -> "Curve":
        import zmq.auth

        try:
            public, secret = zmq.auth.load_certificate(str(secret_file))
            server = zmq.auth.load_certificate(str(server_public_file))[0] \
                if server_public_file else None
        except (OSError, ValueError) as exc:
            raise BusError(f"cannot load CURVE keys: {exc}") from None
        if secret is None:
            raise BusError(f"{secret_file}: holds no secret key")
        return cls(public, secret, server)

    @classmethod
    def server(cls, folder: Path) -> "Curve":
        """The daemon's side of a keys folder: its key pair and the admitted clients."""
        curve = cls.load(folder / "server.key_secret")
        return cls(curve.public, curve.secret, None, folder / AUTHORIZED)

    @classmethod
    def client(cls, folder: Path, name: str = "client") -> "Curve":
        """A client's side of a keys folder: its own key pair and the server's public key."""
        check_client_name(name)
        return cls.load(folder / f"{name}.key_secret", folder / "server.key")


def check_client_name(name: str) -> str:
    if CLIENT_NAME_RE.fullmatch(name) is None or name == "server":
        raise BusError(f"client name {name!r} is not 1 to 32 lower-case letters, digits, _ or -, "
                       f"starting with a letter (and not 'server')")
    return name


def make_keys(folder: Path) -> tuple[Path, Path]:
    """A server and a client key pair (``*.key`` public, ``*.key_secret`` secret) in ``folder``;
    the client is admitted (its public key in ``folder/authorized``)."""
    import zmq.auth

    folder.mkdir(parents=True, exist_ok=True)
    server = Path(zmq.auth.create_certificates(str(folder), "server")[1])
    server.chmod(0o600)
    return server, add_client(folder, "client")


def add_client(folder: Path, name: str) -> Path:
    """A new client key pair in ``folder``, admitted: its public key is copied into
    ``folder/authorized``. Returns the secret key file (to hand to that client, 0600)."""
    import zmq.auth

    check_client_name(name)
    if (folder / f"{name}.key_secret").exists():
        raise BusError(f"{folder} already holds keys for client {name!r}")
    secret = Path(zmq.auth.create_certificates(str(folder), name)[1])
    secret.chmod(0o600)
    admitted = folder / AUTHORIZED
    admitted.mkdir(exist_ok=True)
    (admitted / f"{name}.key").write_bytes((folder / f"{name}.key").read_bytes())
    (admitted / f"{name}.key").chmod(0o644)
    return secret


def revoke_client(folder: Path, name: str) -> None:
    """Stop admitting client ``name`` (its keys stay, its public key leaves ``authorized``);
    a running daemon reads the folder anew within a second."""
    check_client_name(name)
    entry = folder / AUTHORIZED / f"{name}.key"
    if not entry.exists():
        raise BusError(f"client {name!r} is not admitted in {folder / AUTHORIZED}")
    entry.unlink()


def admitted_clients(folder: Path) -> list[str]:
    return sorted(p.stem for p in (folder / AUTHORIZED).glob("*.key"))


class Authenticator:
    """ZeroMQ's ZAP handler for a context whose sockets serve with CURVE: it admits exactly
    the client public keys in ``curve.authorized``, read anew every ``reload_s`` (so a revoked
    client is refused from then on), and refuses every other client."""

    def __init__(self, context: zmq.Context, curve: Curve, *, reload_s: float = 1.0) -> None:
        from zmq.auth.thread import ThreadAuthenticator

        if curve.authorized is None:
            raise BusError("a CURVE server needs the folder of the client keys it admits")
        self.folder = curve.authorized
        self.reload_s = reload_s
        self._auth = ThreadAuthenticator(context)
        self._auth.start()
        self._loaded = None
        self._stop = threading.Event()
        self.reload()
        self._thread = threading.Thread(target=self._watch, name="zap-reload", daemon=True)
        self._thread.start()

    def reload(self) -> None:
        keys = tuple(sorted(p.name for p in self.folder.glob("*.key"))) \
            if self.folder.is_dir() else ()
        if keys != self._loaded:
            if keys:
                self._auth.configure_curve(domain="*", location=str(self.folder))
            else:
                self._auth.certs = {}         # nobody is admitted
                log.warning("CURVE: no client key in %s: every client is refused (mocaplab "
                            "keys DIR --add-client NAME admits one)", self.folder)
            self._loaded = keys
            log.info("CURVE: %d client key(s) admitted from %s", len(keys), self.folder)

    def _watch(self) -> None:
        while not self._stop.wait(self.reload_s):
            self.reload()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self._auth.stop()


def check_endpoint(endpoint: str, curve: Curve | None, insecure: bool) -> None:
    """Refuse an address off this host unless CURVE keys or an explicit insecure flag allow it."""
    if curve is None and not is_loopback(endpoint) and not insecure:
        raise BusError(f"{endpoint} is not a loopback address: use CURVE keys "
                       f"(mocaplab keys) or, knowingly, --insecure")


def secure(sock: zmq.Socket, endpoint: str, curve: Curve | None, insecure: bool,
           server: bool) -> None:
    if curve is not None:
        sock.curve_secretkey = curve.secret
        sock.curve_publickey = curve.public
        if server:
            sock.curve_server = True
        else:
            if curve.server_public is None:
                raise BusError("a CURVE client needs the server's public key")
            sock.curve_serverkey = curve.server_public
    elif not is_loopback(endpoint):
        check_endpoint(endpoint, curve, insecure)
        log.warning("%s: frames travel unencrypted to anyone on that network (--insecure)",
                    endpoint)


# --- sockets -----------------------------------------------------------------------------------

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

    def next_seq(self, topic: bytes) -> int:
        self.seq[topic] += 1
        return self.seq[topic]

    def frame(self, frame: Frame) -> bool:
        return self.send(encode_frame(frame, self.next_seq(TOPIC_FRAME)))

    def status(self, payload: dict) -> bool:
        return self.send(encode_json(TOPIC_STATUS, self.next_seq(TOPIC_STATUS), payload))

    def event(self, payload: dict) -> bool:
        return self.send(encode_json(TOPIC_EVENT, self.next_seq(TOPIC_EVENT), payload))

    def close(self) -> None:
        self.sock.close(linger=0)
        if self._own:
            self.context.term()


@dataclass
class Received:
    """One message as a subscriber sees it, with the messages it lost before it on that topic."""

    topic: bytes
    seq: int
    header: dict
    frame: Frame | None = None
    lost: int = 0
    parts: list[bytes] = field(default_factory=list)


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

    def receive(self, timeout_s: float | None = None) -> Received | None:
        """The next message, or None after ``timeout_s``."""
        if timeout_s is not None and not self.sock.poll(int(timeout_s * 1000)):
            return None
        parts = self.sock.recv_multipart()
        header = header_of(parts)
        topic, seq = parts[0], int(header["seq"])
        self.received += 1
        self.joined.set()
        lost = 0
        prev = self.last.get(topic)
        if prev is not None and seq > prev + 1:
            lost = seq - prev - 1
            self.lost += lost
        self.last[topic] = seq
        frame = decode_frame(parts, header)[1] if topic == TOPIC_FRAME and self.decode_frames \
            else None
        return Received(topic, seq, header, frame, lost, parts)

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
