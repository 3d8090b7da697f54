"""Live chain benchmark: simulator, daemon, recorder and monitor as separate processes.

1. For each rate (Hz): the simulator serves 7 tools x 4 markers at that rate; a trial is recorded
   for ``--seconds``; the chain sustains the rate when the trial's workbook holds every frame the
   tracker produced in it (consecutive device frame numbers, none skipped) and the daemon dropped
   nothing.
2. At 400 Hz: latency from the simulator's frame time (the device clock's origin, printed by
   ``mocaplab simulate``, plus frame / rate, on the shared monotonic clock) to the arrival of the
   monitor's ``angles.`` message for that frame.

    python bench/live.py [--seconds 60] [--rates 400 1000 1500 2000]

Targets: at least 1,000 Hz sustained for 60 s with no frame missing; at 400 Hz latency p50 under
2 ms and p99 under 10 ms. The latency is printed with its two halves (simulator to driver, driver
to the monitor's angles) and next to the machine's floor, measured at the same time in a process
of its own: how late a bare Python loop sleeping until each frame time wakes up on this machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

from mocaplab.acquisition.bus import TOPIC_ANGLES, Subscriber
from mocaplab.acquisition.control import request
from mocaplab.chain import Chain
from mocaplab.processing.workbook import read_subject_workbook


class LiveChain(Chain):
    """The chain with the simulator at ``rate_hz`` (the built-in 100 Hz trial replayed faster)
    and the recorder writing sheets only."""

    def __init__(self, rate_hz: float, folder: Path) -> None:
        super().__init__(folder, args={"simulate": ["--speed", str(rate_hz / 100.0)],
                                       "record": ["--no-kinematics"]})
        self.rate = rate_hz
        self.ctx = zmq.Context()
        self.start()
        self.t0_ns = self.device_t0_ns
        time.sleep(1.5)                      # subscriptions settle

    def request(self, payload: dict) -> dict:
        return request(self.ctx, self.control, payload, timeout_s=10.0)

    def close(self) -> None:
        self.stop()
        self.ctx.term()


def sustain(rate: float, seconds: float) -> bool:
    with tempfile.TemporaryDirectory() as tmp:
        chain = LiveChain(rate, Path(tmp))
        try:
            before = chain.request({"cmd": "status"})
            chain.request({"cmd": "start_trial", "subject": "L1", "trial": "run01"})
            time.sleep(seconds)
            stop = chain.request({"cmd": "stop_trial"})
            after = chain.request({"cmd": "status"})
            path = chain.recordings / "L1.xlsx"
            deadline = time.monotonic() + 120 + seconds
            while not path.exists() and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(1.0)
            trial = read_subject_workbook(path, max_mb=100_000).trials[0]   # long, fast trials
        finally:
            chain.close()
    frames = np.asarray(trial.frame)
    consecutive = bool(np.all(np.diff(frames) == 1))
    skipped = after["skipped"] - before["skipped"]
    dropped = after["dropped"]["queue"]
    ok = consecutive and skipped == 0 and dropped == 0 and stop.get("ok", False)
    print(f"{rate:6.0f} Hz for {seconds:g} s: {len(frames)} frames in the workbook "
          f"({len(frames) / seconds:,.0f}/s), consecutive {consecutive}, skipped by the driver "
          f"{skipped}, dropped by the daemon {dropped}: {'sustained' if ok else 'NOT sustained'}")
    return ok


def latency(rate: float, seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        chain = LiveChain(rate, Path(tmp))
        sub = Subscriber(chain.angles, (TOPIC_ANGLES,), context=chain.ctx)
        lat = []                  # (frame time -> driver read, driver read -> angles here)
        # the machine's floor measured meanwhile, in a process of its own
        floor = subprocess.Popen([sys.executable, __file__, "--floor", str(rate), str(seconds)])
        try:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                msg = sub.receive(timeout_s=1.0)
                now = time.monotonic_ns()
                if msg is None:
                    continue
                frame_time = chain.t0_ns + msg.header["frame"] / rate * 1e9
                read = msg.header["t_host_ns"]
                lat.append(((read - frame_time) / 1e6, (now - read) / 1e6))
        finally:
            floor.wait()
            sub.sock.close(linger=0)
            chain.close()
    skip = int(rate)  # the first second settles
    parts = np.array(lat[skip:] if len(lat) > skip else lat)
    a = parts.sum(axis=1)

    def pct(x: np.ndarray) -> str:
        return (f"p50 {np.percentile(x, 50):.2f} ms, p99 {np.percentile(x, 99):.2f} ms, "
                f"max {x.max():.2f} ms")

    print(f"latency at {rate:g} Hz, simulator frame time to monitor angles ({len(a)} frames): "
          f"{pct(a)} (targets p50 < 2 ms, p99 < 10 ms)")
    print(f"  of which simulator to driver (TCP, the simulator's pacing): {pct(parts[:, 0])}")
    print(f"  of which driver to monitor's angles (daemon, bus, monitor): {pct(parts[:, 1])}")


def machine_floor(rate: float, seconds: float) -> None:
    """How late this machine wakes a thread that sleeps until each frame time: no latency along
    the chain can be below it, since the simulator sends each frame from such a sleep."""
    late = []
    nxt = time.monotonic()
    t_end = nxt + seconds
    while time.monotonic() < t_end:
        nxt += 1.0 / rate
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append((time.monotonic() - nxt) * 1e3)
    a = np.array(late)
    print(f"  machine floor at {rate:g} Hz, a bare sleep-until-frame loop wakes late by: "
          f"p50 {np.percentile(a, 50):.2f} ms, p99 {np.percentile(a, 99):.2f} ms, "
          f"max {a.max():.2f} ms")


def main() -> None:
    if sys.argv[1:2] == ["--floor"]:
        machine_floor(float(sys.argv[2]), float(sys.argv[3]))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rates", type=float, nargs="*", default=[400, 1000, 1500, 2000],
                   help="rates to sustain (none: latency only)")
    p.add_argument("--latency-seconds", type=float, default=20.0)
    args = p.parse_args()
    best = 0.0
    for r in args.rates:
        if sustain(r, args.seconds):
            best = max(best, r)
    if args.rates:
        print(f"highest rate sustained with no frame missing: {best:,.0f} Hz (target >= 1,000)")
    latency(400, args.latency_seconds)


if __name__ == "__main__":
    main()
