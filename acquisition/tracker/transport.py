"""Links to a tracker, chosen by URL.

- ``tcp://host:port``: a TCP socket (Polaris Vega, Lyra; the simulator);
- ``loop://``: an in-memory null modem to a peer object given by the caller (tests);
- anything else: pyserial's ``serial_for_url``, i.e. a device path (``/dev/ttyUSB0``, a
  pseudo-terminal) or a pyserial URL (``rfc2217://``, ``socket://``).

A transport moves bytes only; framing is the codec's, the command sequence the driver's.
Timeouts are seconds. Every failure is a :class:`TransportError`.
"""

from __future__ import annotations

import re
import select
import socket
import time
from collections.abc import Callable
from typing import Protocol
from urllib.parse import urlsplit

from mocaplab.shared.addresses import TRACKER_PORT
from mocaplab.shared.errors import ConnectError, TransportError

DEFAULT_TCP_PORT = TRACKER_PORT
# HOST:PORT with no scheme, the usual slip for tcp://HOST:PORT (no serial device is named so)
HOST_PORT_RE = re.compile(r"(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9][A-Za-z0-9.-]*):[0-9]{1,5}")



class Transport(Protocol):
    is_serial: bool

    def write(self, data: bytes) -> None: ...

    def read(self, timeout_s: float) -> bytes:
        """Whatever bytes arrive within ``timeout_s`` (b"" if none)."""
        ...

    def send_break(self, duration_s: float) -> None: ...

    def set_baudrate(self, baudrate: int) -> None: ...

    def flush_input(self) -> None: ...

    def close(self) -> None: ...


class Peer(Protocol):
    """The far end of a :class:`LoopTransport`: gets the host's bytes, answers with bytes."""

    def receive(self, data: bytes) -> bytes: ...

    def serial_break(self) -> bytes: ...


class LoopTransport:
    """In-memory link to a :class:`Peer` answering synchronously, for tests."""

    is_serial = True

    def __init__(self, peer: Peer, *, split: Callable[[bytes], list[bytes]] | None = None) -> None:
        self.peer = peer
        self.split = split
        self._pending: list[bytes] = []
        self.closed = False

    def write(self, data: bytes) -> None:
        if self.closed:
            raise TransportError("loop:// link is closed")
        answer = self.peer.receive(bytes(data))
        if answer:
            self._pending += self.split(answer) if self.split else [answer]

    def read(self, timeout_s: float) -> bytes:
        if self.closed:
            raise TransportError("loop:// link is closed")
        return self._pending.pop(0) if self._pending else b""

    def send_break(self, duration_s: float) -> None:
        self._pending.append(self.peer.serial_break())

    def set_baudrate(self, baudrate: int) -> None:
        pass

    def flush_input(self) -> None:
        self._pending.clear()

    def close(self) -> None:
        self.closed = True


class TcpTransport:
    is_serial = False

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 5.0) -> None:
        self.where = f"tcp://{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise ConnectError(f"{self.where}: cannot connect: {exc.strerror or exc}") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)

    def write(self, data: bytes) -> None:
        if self.sock.fileno() < 0:
            raise TransportError(f"{self.where}: the link is closed")
        try:
            self.sock.setblocking(True)
            self.sock.sendall(data)
            self.sock.setblocking(False)
        except OSError as exc:
            raise TransportError(f"{self.where}: write failed: {exc.strerror or exc}") from None

    def read(self, timeout_s: float) -> bytes:
        if self.sock.fileno() < 0:
            raise TransportError(f"{self.where}: the link is closed")
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
            if not ready:
                return b""
            data = self.sock.recv(65536)
        except OSError as exc:
            raise TransportError(f"{self.where}: read failed: {exc.strerror or exc}") from None
        if not data:
            raise TransportError(f"{self.where}: the tracker closed the connection")
        return data

    def send_break(self, duration_s: float) -> None:
        """TCP has no break; the driver sends ``RESET`` instead."""

    def set_baudrate(self, baudrate: int) -> None:
        """COMM is a no-op over TCP."""

    def flush_input(self) -> None:
        while True:
            try:
                if not self.sock.recv(65536):
                    return
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class SerialTransport:
    is_serial = True
    CHUNK = 65536

    def __init__(self, url: str, *, baudrate: int = 9600) -> None:
        import serial

        self.where = url
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N",
                                              stopbits=1, timeout=0, write_timeout=5.0)
        except (serial.SerialException, ValueError) as exc:
            raise ConnectError(f"{url}: cannot open: {exc}") from None
        self._serial = serial

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
            self.port.flush()
        except self._serial.SerialException as exc:
            raise TransportError(f"{self.where}: write failed: {exc}") from None

    def read(self, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        try:
            while True:
                waiting = self.port.in_waiting
                if waiting:
                    return self.port.read(waiting)
                if time.monotonic() >= deadline:
                    return b""
                self.port.timeout = min(0.01, max(0.0, deadline - time.monotonic()))
                data = self.port.read(1)
                if data:
                    # the rest of what has come, without waiting: some ports (socket://)
                    # report nothing in_waiting, and one byte a read cannot keep up
                    self.port.timeout = 0
                    return data + self.port.read(max(self.port.in_waiting, self.CHUNK))
        except (self._serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.where}: read failed: {exc}") from None

    def send_break(self, duration_s: float) -> None:
        try:
            self.port.send_break(duration=duration_s)
        except (self._serial.SerialException, OSError, NotImplementedError) as exc:
            raise TransportError(f"{self.where}: cannot send a break: {exc}") from None

    def set_baudrate(self, baudrate: int) -> None:
        try:
            self.port.baudrate = baudrate
        except (self._serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f"{self.where}: cannot set {baudrate} baud: {exc}") from None

    def flush_input(self) -> None:
        try:
            self.port.reset_input_buffer()
        except (self._serial.SerialException, OSError):
            pass

    def close(self) -> None:
        try:
            self.port.close()
        except (self._serial.SerialException, OSError):
            pass


def open_transport(url: str, *, peer: Peer | None = None) -> Transport:
    """The transport a URL names (see the module docstring)."""
    parts = urlsplit(url)
    if parts.scheme == "tcp":
        if parts.query or parts.path not in ("", "/"):
            raise TransportError(f"{url}: tcp:// takes only host and port (tcp://host:8765)")
        if not parts.hostname:
            raise TransportError(f"{url}: no host")
        try:
            port = parts.port or DEFAULT_TCP_PORT
        except ValueError:
            raise TransportError(f"{url}: the port is not a number") from None
        return TcpTransport(parts.hostname, port)
    if parts.scheme == "loop":
        if peer is None:
            raise TransportError("loop:// needs a peer object (it is for tests)")
        return LoopTransport(peer)
    if HOST_PORT_RE.fullmatch(url):
        raise TransportError(f"{url} is no tracker address: a network tracker is tcp://{url} "
                             f"(a serial one is a device path such as /dev/ttyUSB0)")
    return SerialTransport(url)
