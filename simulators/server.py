"""The simulator's servers: TCP (default 127.0.0.1:8765) and a serial pseudo-terminal.

One controlling client at a time: a second TCP client may read (APIREV, VER, GET, GETINFO) and set
the simulator's ``Sim.*`` parameters, as a monitor connection would, and is told ``ERROR39``
(permission denied) to anything else; when the controlling client leaves, tracking stops and the
device is ready for the next client as after power-up, except that its frame counter runs on (a
tracker is not powered down when a client's link drops). Each client has its own thread; the device is shared
under a lock. Streamed replies (STREAM) are pushed at every frame, at its own time below
1 kHz; from 1 kHz on, the frames due within each 5 ms are written together.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable

from mocaplab.acquisition.protocol.codec import Command, CommandDecoder
from mocaplab.shared.addresses import LOOPBACK, TRACKER_PORT
from mocaplab.shared.errors import MocapError

from .device import Device
from .device.codes import Code, refusal
from .faults import Faults, FaultState
from .session import Session

log = logging.getLogger(__name__)

REFUSAL = refusal(Code.PERMISSION_DENIED)


class _Served:
    """The device plus the lock and the notion of who controls it."""

    def __init__(self, device: Device, announce: Callable[[str], None],
                 faults: Faults | None = None, sleep: Callable[[float], None] = time.sleep,
                 idle_takeover_s: float = 60.0, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.device = device
        self.lock = threading.Lock()
        self.idle = threading.Condition(self.lock)
        self.controller: object | None = None
        self.announce = announce
        self.faults = FaultState(faults or Faults())
        self.sleep = sleep
        self.refuse_until = 0.0
        self.idle_takeover_s = idle_takeover_s
        self.clock = clock
        self.last_command = clock()          # when the controller last sent a command

    def claim(self, who: object) -> bool:
        with self.lock:
            if self.controller is None:
                self.controller = who
                self.last_command = self.clock()
                return True
            return False

    def active(self, who: object) -> None:
        """The controller sent a command."""
        if self.controller is who:
            self.last_command = self.clock()

    def take_over(self, who: object) -> bool:
        """Give control to ``who`` when the controller has sent no command for
        ``idle_takeover_s`` and streams nothing: a client left holding control (a crashed
        script, say) does not lock the device for ever. A streaming or polling client keeps it."""
        with self.lock:
            idle = self.clock() - self.last_command >= self.idle_takeover_s
            if self.controller is None or not idle or self.device.streaming:
                return False
            self.controller = who
            self.last_command = self.clock()
            self.device.release()
            return True

    def release(self, who: object) -> None:
        with self.lock:
            if self.controller is who:
                self.controller = None
                self.device.release()
                self.idle.notify_all()

    def wait_idle(self, timeout_s: float) -> bool:
        with self.lock:
            return self.idle.wait_for(lambda: self.controller is None, timeout_s)


class _Disconnect(MocapError):
    """The disconnect fault fired."""


TRACKING = ("BX", "TX")
COALESCE_S = 0.005      # a fast stream sends the frames due every 5 ms together


def _serve_stream(served: _Served, fd_read: Callable[[], bytes], fd_write: Callable[[bytes], None],
                  wait: Callable[[float], bool], stop: threading.Event, who: object,
                  first: bytes = b"") -> None:
    """The conversation loop shared by TCP and the pseudo-terminal, faults included."""
    session = Session(served.device)
    state = served.faults
    last_push: int | None = None

    def send(reply: bytes, tracking: bool, out: bytearray | None = None) -> None:
        """Send one reply, faults applied; with ``out``, add it there to be written with the
        others of the same wake-up (at high rates, one write for several frames)."""
        payload, late = state.reply(reply)
        if late:
            flush(out)
            served.sleep(late)
        if payload:
            if out is None:
                fd_write(payload)
            else:
                out += payload
        if tracking:
            disconnect, reboot = state.frame_served()
            with served.lock:
                asked = served.device.take_fault()        # SET Sim.Fault, on demand
            disconnect, reboot = disconnect or asked == "disconnect", reboot or asked == "reboot"
            if reboot or disconnect:
                flush(out)
            if reboot:
                with served.lock:
                    fd_write(served.device.reset())   # an unsolicited RESET: it rebooted
                served.announce("fault: device rebooted")
            if disconnect:
                served.refuse_until = time.monotonic() + state.faults.accept_after
                served.announce("fault: connection dropped")
                raise _Disconnect

    def flush(out: bytearray | None) -> None:
        if out:
            fd_write(bytes(out))
            out.clear()

    def push(since: int | None) -> int:
        """Send the streamed packets of every frame after ``since`` up to now; the frame now."""
        with served.lock:
            packets, now = served.device.pushes(since)
        out = bytearray()
        for p in packets:
            send(p, True, out)
        flush(out)
        return now

    last_wake = 0.0
    fast = served.device.fast
    try:
        pending = first
        while not stop.is_set():
            if served.controller is not who:
                return                          # control was taken over: this client is idle
            if pending:
                with served.lock:
                    served.active(who)
                    replies = session.replies(pending)
                pending = b""
                for name, reply in replies:
                    send(reply, name in TRACKING)
                if any(name == "STREAM" for name, _ in replies):
                    # The first streamed reply comes at once, with the frame current now: a
                    # client back after a dropped link may be sent a frame it already has.
                    last_push = push(None)
            with served.lock:
                deadline = served.device.next_frame_time() if served.device.streaming else None
                now = served.device.clock()
            if deadline is not None and last_push is not None and fast:
                # at 1 kHz and more the frames due within 5 ms go out together, as a
                # network stack would coalesce them; each keeps its own frame number
                deadline = max(deadline, last_wake + COALESCE_S)
            timeout = 0.05 if deadline is None else max(0.0, min(0.05, deadline - now))
            if wait(timeout):
                pending = fd_read()
                if not pending:
                    return
            last_wake = served.device.clock()
            last_push = push(last_push)
    except _Disconnect:
        return


class TcpServer:
    """Serve ``device`` on ``host:port`` (port 0 picks a free one; see :attr:`address`)."""

    def __init__(self, device: Device, host: str = LOOPBACK, port: int = TRACKER_PORT, *,
                 announce: Callable[[str], None] = log.info, faults: Faults | None = None,
                 idle_takeover_s: float = 60.0, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.served = _Served(device, announce, faults, idle_takeover_s=idle_takeover_s,
                              clock=clock)
        self.sock = socket.create_server((host, port), reuse_port=False)
        self.address = self.sock.getsockname()[:2]
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._accept = threading.Thread(target=self._accept_loop, name="sim-accept", daemon=True)

    @property
    def url(self) -> str:
        return f"tcp://{self.address[0]}:{self.address[1]}"

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Wait until no client controls the device (True) or the timeout passes (False)."""
        return self.served.wait_idle(timeout_s)

    def start(self) -> "TcpServer":
        self._accept.start()
        return self

    def _accept_loop(self) -> None:
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                conn, peer = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if time.monotonic() < self.served.refuse_until:
                conn.close()   # the accept_after fault: the tracker is still away
                continue
            t = threading.Thread(target=self._client, args=(conn, peer), daemon=True,
                                 name=f"sim-client-{peer[1]}")
            self._threads = [x for x in self._threads if x.is_alive()] + [t]
            t.start()

    def _client(self, conn: socket.socket, peer) -> None:
        who = object()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        controls = self.served.claim(who)
        self.served.announce(f"client {peer[0]}:{peer[1]} connected"
                             + ("" if controls else ", refused: another client controls the device"))

        def read() -> bytes:
            try:
                return conn.recv(65536)
            except OSError:
                return b""

        def write(data: bytes) -> None:
            try:
                conn.sendall(data)
            except OSError:
                pass

        def wait(timeout: float) -> bool:
            try:
                return bool(select.select([conn], [], [], timeout)[0])
            except (OSError, ValueError):
                return True

        first = b""
        patience = 0.5
        try:
            if not controls:
                decoder = CommandDecoder()
                while not self._stop.is_set():
                    if wait(0.1):
                        data = read()
                        if not data:
                            return
                        # A controller that has just left is noticed within a poll period:
                        # give it that long, once, before treating this client as a monitor.
                        grace, patience = patience, 0.0
                        if self.served.claim(who) or (grace and self.served.wait_idle(grace)
                                                      and self.served.claim(who)) \
                                or self.served.take_over(who):
                            self.served.announce(f"client {peer[0]}:{peer[1]} now controls "
                                                 f"the device")
                            first = data
                            break
                        write(self._monitor_replies(decoder.feed(data)))
            _serve_stream(self.served, read, write, wait, self._stop, who, first)
        finally:
            conn.close()
            self.served.release(who)
            self.served.announce(f"client {peer[0]}:{peer[1]} left")

    MONITOR_COMMANDS = ("APIREV", "VER", "GET", "GETINFO")

    def _monitor_replies(self, items) -> bytes:
        """What a client that does not control the device may do, as on a Vega's monitor
        connection: read (APIREV, VER, GET, GETINFO) and set the simulator's own ``Sim.*``
        parameters (the pointer's target, say); anything else is refused with ERROR39."""
        out = bytearray()
        for cmd in items:
            allowed = isinstance(cmd, Command) and (
                cmd.name in self.MONITOR_COMMANDS
                or (cmd.name == "SET" and cmd.params.startswith("Sim.")))
            if allowed:
                with self.served.lock:
                    out += self.served.device.handle(cmd)
            else:
                out += REFUSAL
        return bytes(out)

    def stop(self) -> None:
        self._stop.set()
        try:
            self.sock.close()
        except OSError:
            pass
        self._accept.join(timeout=2)
        for t in self._threads:
            t.join(timeout=2)


class PtyServer:
    """Serve ``device`` on a pseudo-terminal; :attr:`path` is the serial device to open.

    The server keeps the terminal's slave side open itself, so clients may come and go; as on a
    real serial line there is no disconnection to notice, and the device keeps its state until a
    client resets it. A pseudo-terminal carries no serial break: clients that send one get no
    ``RESET`` and go on with INIT (the driver waits ``break_reply_s`` for it)."""

    def __init__(self, device: Device, *, announce: Callable[[str], None] = log.info,
                 faults: Faults | None = None) -> None:
        self.served = _Served(device, announce, faults)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-pty", daemon=True)

    def start(self) -> "PtyServer":
        self._thread.start()
        return self

    def _run(self) -> None:
        who = object()
        self.served.claim(who)

        def read() -> bytes:
            try:
                return os.read(self.master, 65536)
            except OSError:
                time.sleep(0.05)
                return b""

        def write(data: bytes) -> None:
            try:
                os.write(self.master, data)
            except OSError:
                pass

        def wait(timeout: float) -> bool:
            return bool(select.select([self.master], [], [], timeout)[0])

        while not self._stop.is_set():
            _serve_stream(self.served, read, write, wait, self._stop, who)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
