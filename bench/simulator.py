"""Simulator benchmark, the simulator in its own process as a tracker would be.

1. BX replies per second served to one client over TCP loopback, 7 tools with 4 markers each
   (option 0x0809, polled back to back). Target: at least 5,000.
2. Pacing jitter at 100 Hz: a client streams (STREAM) for a while and time-stamps every pushed
   frame on arrival; the jitter is each arrival's distance from the ideal schedule
   t0 + n / 100 Hz (t0 fitted as the median offset). Target: p99 under 1 ms.

    python bench/simulator.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from mocaplab.acquisition.protocol.codec import BinaryReply, ReplyDecoder, StreamedReply, encode_command
from mocaplab.acquisition.protocol.tracking import parse_bx
from mocaplab.acquisition.tracker.backend import NdiSettings, TrackerSettings
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.chain import Child


def start_simulator() -> tuple[Child, str, int]:
    sim = Child("simulate", ["simulate", "--preload", "--listen", "127.0.0.1:0"],
                Path(tempfile.mkdtemp(prefix="mocaplab-bench-")))
    url = sim.wait_announcement("ready", 60)["tracker"]
    host, port = url.removeprefix("tcp://").rsplit(":", 1)
    return sim, host, int(port)


def setup(host: str, port: int) -> Tracker:
    tracker = Tracker.open(f"tcp://{host}:{port}", TrackerSettings(ndi=NdiSettings(stream=False)))
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    return tracker


def bx_rate(host: str, port: int, seconds: float) -> None:
    tracker = setup(host, port)
    sock = tracker.transport.sock
    sock.setblocking(True)
    wire = encode_command("BX", "0809")
    d = ReplyDecoder()
    n, tools = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sock.sendall(wire)
        items: list = []
        while not items:
            items = d.feed(sock.recv(65536))
        reply = items[0]
        assert isinstance(reply, BinaryReply)
        if n == 0:
            tools = len(parse_bx(reply.body, 0x0809).tools)
        n += 1
    dt = time.perf_counter() - t0
    sock.setblocking(False)
    print(f"BX 0x0809 polled back to back over TCP loopback, {tools} tools x 4 markers: "
          f"{n / dt:,.0f} replies/s served (target >= 5,000)")
    tracker.close()


def pacing(host: str, port: int, seconds: float) -> None:
    tracker = setup(host, port)
    tracker.text("STREAM", "--id=pace BX 0801")
    sock: socket.socket = tracker.transport.sock
    sock.setblocking(True)
    d = ReplyDecoder()
    stamps, numbers = [], []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        data = sock.recv(65536)
        now = time.perf_counter()
        for item in d.feed(data):
            if isinstance(item, StreamedReply) and isinstance(item.reply, BinaryReply):
                body = parse_bx(item.reply.body, 0x0801)
                stamps.append(now)
                numbers.append(body.tools[0].frame_number)
    sock.setblocking(False)
    tracker.transport.write(encode_command("USTREAM", "--id=pace"))
    tracker.close()
    t = np.array(stamps[10:])
    k = np.array(numbers[10:], dtype=float)
    rate = 100.0
    offset = np.median(t - k / rate)
    jitter_ms = np.abs(t - (offset + k / rate)) * 1e3
    gaps = int(np.sum(np.diff(k) != 1))
    print(f"STREAM at 100 Hz for {seconds:g} s: {len(t)} frames, {gaps} out of sequence; "
          f"arrival jitter p50 {np.percentile(jitter_ms, 50):.3f} ms, "
          f"p99 {np.percentile(jitter_ms, 99):.3f} ms, max {jitter_ms.max():.3f} ms "
          f"(target p99 < 1 ms)")


def machine_floor(seconds: float) -> None:
    """How late a process spinning on the clock is at 100 Hz deadlines: what the machine itself
    allows (a virtual machine's host may take the CPU away for tens of milliseconds)."""
    late = []
    t_next = time.monotonic() + 0.01
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        while time.monotonic() < t_next:
            pass
        late.append((time.monotonic() - t_next) * 1e3)
        t_next += 0.01
    a = np.array(late)
    print(f"machine floor: a process spinning to 100 Hz deadlines is late by p50 "
          f"{np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms, max {a.max():.3f} ms")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args()
    proc, host, port = start_simulator()
    try:
        bx_rate(host, port, args.seconds)
        pacing(host, port, args.seconds)
        machine_floor(args.seconds)
    finally:
        proc.stop(10)


if __name__ == "__main__":
    main()
