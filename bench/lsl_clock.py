"""The LSL stamps' error against the device's frame times: the clock mapping of ``--lsl``
(:class:`mocaplab.acquisition.services.lsl.outlets.ClockMap`) applied to a live stream.

The simulator serves over TCP in this process; the daemon's reader takes each frame's arrival
time on the monotonic clock (LSL's ``local_clock()``), and the mapping turns device times into
stamps. The simulator's frame ``n`` is at ``t0 + n / rate`` on that same clock, so each stamp's
error is known exactly. No LSL traffic is sent (the mapping needs none), so this runs outside a
network namespace.

    python bench/lsl_clock.py [--seconds 60] [--rate 400]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
from mocaplab.acquisition.services.lsl.outlets import ClockMap
from mocaplab.acquisition.tracker.backend import TrackerSettings
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.simulators.device import Device, DeviceSettings
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.server import TcpServer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=400.0)
    args = ap.parse_args()
    device = Device(build_scene(None, None, None, args.rate)[0],
                    settings=DeviceSettings(preloaded=True))
    server = TcpServer(device, "127.0.0.1", 0, announce=lambda _: None).start()
    tracker = Tracker.open(server.url, TrackerSettings())
    clock = ClockMap()
    rows: list[tuple[int, float, float]] = []      # frame, stamp, arrival
    n_wanted = int(args.seconds * args.rate)

    def sink(frame) -> None:
        arrival = frame.t_host_ns / 1e9
        rows.append((frame.frame_number, clock.stamp(frame.t_device_s, arrival), arrival))

    daemon = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                            journal_dir=Path(tempfile.mkdtemp())))
    daemon.frame_sinks.append(sink)
    daemon.start()
    try:
        while len(rows) < n_wanted:
            daemon.stopping.wait(0.2)
    finally:
        daemon.stop()
        server.stop()
    frames, stamps, arrivals = (np.array(c) for c in zip(*rows[:n_wanted]))
    truth = device.t0 + frames / (device.replay.scene.rate_hz * device.settings.speed)
    err = (stamps - truth) * 1e3
    late = (arrivals - truth) * 1e3
    print(f"{len(frames):,} frames at {args.rate:g} Hz over {args.seconds:g} s; slope "
          f"{clock.slope:.9f}")
    print(f"stamp - device frame time (ms): p50 {np.median(err):.3f}, p99 "
          f"{np.percentile(err, 99):.3f}, max {err.max():.3f}, min {err.min():.3f}")
    print(f"arrival - device frame time (ms), what stamping by arrival would give: p50 "
          f"{np.median(late):.3f}, p99 {np.percentile(late, 99):.3f}, max {late.max():.3f}")
    print(f"stamps strictly increasing: {bool(np.all(np.diff(stamps) > 0))}")


if __name__ == "__main__":
    main()
