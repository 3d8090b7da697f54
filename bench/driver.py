"""Driver benchmark: BX replies parsed per second, 7 tools with 4 markers each.

The reply carries option 0x0809 (transforms, marker positions, out-of-volume data reported), as a
client that records markers asks for. Each iteration decodes the framed reply (header and body
CRCs) and parses the body into a TrackingReply, as the driver's receive path does.

    python bench/driver.py [--seconds 3]

Then the frame rate the driver sustains over TCP loopback against the simulator, run as a
separate process (``mocaplab simulate --preload --speed X``) serving 7 tools at 100 Hz x speed:
the driver streams (STREAM) and turns every reply into a Frame; the figure is frames received per
second with the number skipped.

Then the same replies as the driver makes frames of them now: the replies of one read sorted by
layout and made one frame block, for reads of one and of forty replies.

Targets: at least 2,000 frames per second over TCP.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mocaplab.acquisition.protocol.codec import ReplyDecoder, encode_binary_reply
from mocaplab.acquisition.protocol.tracking import HANDLE_VALID, ToolData, TrackingReply, encode_bx, parse_bx
from mocaplab.chain import Child

OPTIONS = 0x0809


def seven_tool_reply(rng: np.random.Generator, frame: int) -> TrackingReply:
    tools = []
    for h in range(1, 8):
        x, y, z, w = Rotation.random(random_state=h).as_quat()
        markers = tuple(tuple(float(v) for v in rng.uniform(-1000, 1000, 3)) for _ in range(4))
        tools.append(ToolData(h, HANDLE_VALID, (w, x, y, z), tuple(rng.uniform(-500, 500, 3).tolist()),
                              0.2, 0x31, frame, markers_mm=markers,
                              markers_out_of_volume=(False,) * 4))
    return TrackingReply(tuple(tools), 0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--speeds", type=float, nargs="*", default=[25.0, 40.0],
                   help="replay speed factors of the 100 Hz trial for the TCP runs")
    args = p.parse_args()
    wire = encode_binary_reply(encode_bx(seven_tool_reply(np.random.default_rng(0), 1), OPTIONS))
    decoder = ReplyDecoder()
    best = 0.0
    for _ in range(3):
        n = 0
        t0 = time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < args.seconds / 3:
            for _ in range(1000):
                (reply,) = decoder.feed(wire)
                parse_bx(reply.body, OPTIONS)
            n += 1000
        best = max(best, n / elapsed)
    print(f"BX 0x{OPTIONS:04X}, 7 tools x 4 markers, {len(wire)} bytes a reply: "
          f"{best:,.0f} replies/s decoded and parsed one at a time into a TrackingReply")
    blocks(args.seconds)
    for speed in args.speeds:
        tcp_rate(speed, args.seconds)


def blocks(seconds: float) -> None:
    """What the driver does with the replies of one read: sorted by layout and made a frame
    block (``FrameMaker``), for a read of one reply and of forty."""
    from mocaplab.acquisition.tracker.frames import FrameMaker, Stamps, ToolSlot

    rng = np.random.default_rng(1)
    slots = {h: ToolSlot(h, f"B{h}", 4) for h in range(1, 8)}
    for n in (1, 40):
        bodies = [encode_bx(seven_tool_reply(rng, k), OPTIONS) for k in range(n)]
        maker = FrameMaker(OPTIONS)
        done = 0
        t0 = time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds / 3:
            maker.blocks(maker.groups(bodies), n, slots, {}, Stamps(0, 0, 100.0))
            done += n
        print(f"  as frame blocks, {n} repl{'y' if n == 1 else 'ies'} a read: "
              f"{done / elapsed:,.0f} frames/s ({elapsed / done * 1e6:.1f} us a frame)")


def tcp_rate(speed: float, seconds: float) -> None:
    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.driver import Tracker

    sim = Child("simulate", ["simulate", "--preload", "--speed", str(speed), "--listen",
                             "127.0.0.1:0"], Path(tempfile.mkdtemp(prefix="mocaplab-bench-")))
    try:
        url = sim.wait_announcement("ready", 60)["tracker"]
        tracker = Tracker.open(url, TrackerSettings(timeout_s=5.0))
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        tracker.read_frame()
        first = tracker.stats.frames
        skipped0 = tracker.stats.skipped
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            tracker.read_frame()
        dt = time.perf_counter() - t0
        n = tracker.stats.frames - first
        print(f"TCP loopback, simulator at {100 * speed:,.0f} Hz (7 tools, streaming): "
              f"{n / dt:,.0f} frames/s received as Frames, {tracker.stats.skipped - skipped0} "
              f"skipped (target >= 2,000)")
        tracker.close()
    finally:
        sim.stop(10)


if __name__ == "__main__":
    main()
