"""Live chain benchmark: simulator, daemon (with its journal), recorder, monitor and dashboard,
each a separate process.

1. For each rate (Hz), lowest first: the simulator serves 7 tools x 4 markers at that rate; a
   trial of exactly rate x ``--seconds`` device frames is recorded (``stop_trial`` at its last
   frame). The rate counts as sustained only when the workbook holds every one of those frames,
   in order, none skipped by the driver or refused by the daemon's publisher, they arrived at
   the rate asked for (within 0.1 %: the achieved rate is printed beside the requested one),
   and the recorder saved the trial within 30 s of its stop (the save time is printed).
   The climb stops at the first rate that is not sustained.
2. At 400 Hz: latency from the simulator's frame time (the device clock's origin, announced by
   ``mocaplab simulate``, plus frame / rate, on the shared monotonic clock) to the arrival of the
   monitor's ``angles.`` message for that frame, in stages.

    python bench/live.py [--seconds 60] [--rates 400 1000 2000 4000] [--latency-rates 400 4000]

Targets: 4,000 Hz sustained for 60 s (ten times the fastest Combined API tracker), each trial
saved within 30 s of its stop; at 400 Hz latency p50 under 1.5 ms and p99 within 2 ms of the
machine's floor, measured at the same time in a process of its own: how late a bare Python loop
sleeping until each frame time wakes up on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

from mocaplab.acquisition.bus.client import DaemonClient
from mocaplab.acquisition.bus.messages import TOPIC_ANGLES, TOPIC_EVENT, TOPIC_FRAME
from mocaplab.acquisition.bus.schema import TrialStart, TrialStop, event_of
from mocaplab.acquisition.bus.sockets import Subscriber
from mocaplab.chain import Chain
from mocaplab.processing.formats.names import parts_of
from mocaplab.processing.formats.workbook import read_subject_workbook


class LiveChain(Chain):
    """The whole chain with the simulator at ``rate_hz`` (the built-in 100 Hz trial replayed
    faster) and the recorder writing sheets only."""

    def __init__(self, rate_hz: float, folder: Path) -> None:
        super().__init__(folder, parts=Chain.PARTS + ("dashboard",),
                         args={"simulate": ["--speed", str(rate_hz / 100.0)],
                               "record": ["--no-kinematics"]})
        self.rate = rate_hz
        self.ctx = zmq.Context()
        self.start()
        self.t0_ns = self.device_t0_ns
        self.bus_sub = Subscriber(self.bus, (TOPIC_FRAME, TOPIC_EVENT), context=self.ctx,
                                  hwm=1_000_000, decode_frames=False)
        if self.bus_sub.receive_until(lambda m: m.topic == TOPIC_FRAME, 60) is None:
            raise SystemExit("no frame on the bus within 60 s")

    @property
    def daemon(self) -> DaemonClient:
        return DaemonClient(self.ctx, self.control, timeout_s=10.0)

    def close(self) -> None:
        self.bus_sub.close()
        self.stop()
        self.ctx.term()


def frame_stamps(parts: list[bytes], n: int) -> np.ndarray:
    """``(n, 2)``: each frame's number and ``t_host_ns`` in a ``frame.`` message of ``n``
    frames, read straight from its buffer (the bench's own cost stays out of the chain's)."""
    return np.frombuffer(parts[2], "<i8").reshape(n, -1)[:, :2]


def sustain(rate: float, seconds: float) -> bool:
    """Record a trial of exactly ``rate x seconds`` device frames (``stop_trial`` at that frame)
    and say whether the chain kept up: every one of those frames in the workbook, in order,
    none skipped or dropped, the frames reaching the daemon at the rate asked for (within
    0.1 %: from the host's reception times of the first and last), and the trial saved within
    30 s of its stop."""
    wanted = int(round(rate * seconds))
    with tempfile.TemporaryDirectory() as tmp:
        chain = LiveChain(rate, Path(tmp))
        raw = chain.bus_sub
        try:
            before = chain.daemon.status()
            chain.daemon.start_trial("L1", "run01")
            start = raw.receive_until(lambda m: m.topic == TOPIC_EVENT
                                      and isinstance(event_of(m.header), TrialStart), 60)
            first = raw.receive_until(lambda m: m.topic == TOPIC_FRAME, 60)
            if start is None or first is None:
                raise SystemExit("the trial did not start")
            n0, t0 = frame_stamps(first.parts, first.n)[0].tolist()
            at = n0 + wanted - 1
            chain.daemon.stop_trial(at)
            t_last = None
            stop = None
            while stop is None:
                msg = raw.receive(timeout_s=60 + 10 * seconds)
                if msg is None:
                    raise SystemExit("no trial_stop on the bus")
                if msg.topic == TOPIC_FRAME:
                    stamps = frame_stamps(msg.parts, msg.n)
                    hit = stamps[stamps[:, 0] == at]
                    if len(hit):
                        t_last = int(hit[0, 1])
                elif isinstance(event_of(msg.header), TrialStop):
                    stop = msg.header
            t_end = time.monotonic_ns()
            after = chain.daemon.status()
            chain.children["record"].wait_announcement("saved", 300 + seconds, subject="L1",
                                                trial="run01")
            save_s = (time.monotonic_ns() - t_end) / 1e9
            # a long fast trial takes several workbooks (run01, run01-2... in L1.xlsx, L1.2.xlsx)
            segments = [t for p in parts_of(chain.recordings / "L1.xlsx")
                        for t in read_subject_workbook(p, max_mb=100_000).trials
                        if t.name == "run01" or t.name.startswith("run01-")]
        finally:
            chain.close()
    frames = np.concatenate([np.asarray(t.frame) for t in segments])
    expected = at - int(frames[0]) + 1 if len(frames) else wanted
    achieved = (at - n0) / ((t_last - t0) / 1e9) if t_last and t_last > t0 else 0.0
    consecutive = bool(len(frames) and np.all(np.diff(frames) == 1))
    skipped = after.skipped - before.skipped
    dropped = after.dropped.publisher - before.dropped.publisher
    complete = len(frames) == expected and event_of(stop).last_frame == at
    on_rate = abs(achieved / rate - 1.0) <= 0.001
    ok = complete and consecutive and skipped == 0 and dropped == 0 and on_rate and save_s <= 30
    print(f"{rate:6.0f} Hz requested for {seconds:g} s ({wanted} frames): achieved "
          f"{achieved:,.1f} Hz ({100 * (achieved / rate - 1):+.3f} %) by the simulator and the "
          f"daemon; {len(frames)} of {expected} frames in the workbook ({expected - len(frames)} "
          f"missing), consecutive {consecutive}, skipped by the driver {skipped}, refused by "
          f"the daemon's publisher {dropped}; saved {save_s:.1f} s after the stop: "
          f"{'sustained' if ok else 'NOT sustained'}")
    return ok


def latency(rate: float, seconds: float) -> None:
    """Latency from each frame's device time to the monitor's angles for it, in three stages
    seen from this process: device time to the driver's reception (``t_host_ns``: the
    simulator's pacing, TCP, parsing), reception to the frame's arrival here on the bus (the
    daemon's journal and publishing, ZeroMQ), and the frame's arrival to its angles'
    arrival (the monitor: receiving, computing, publishing)."""
    with tempfile.TemporaryDirectory() as tmp:
        chain = LiveChain(rate, Path(tmp))
        sub = Subscriber(chain.angles, (TOPIC_ANGLES,), context=chain.ctx, hwm=1_000_000)
        poller = zmq.Poller()
        poller.register(sub.sock, zmq.POLLIN)
        poller.register(chain.bus_sub.sock, zmq.POLLIN)
        frame_at: dict[int, tuple[float, int]] = {}    # frame -> (device time ns, t_host_ns)
        bus_at: dict[int, int] = {}                    # frame -> arrival here of its frame
        stages = []
        # the machine's floor measured meanwhile, in a process of its own
        floor = subprocess.Popen([sys.executable, __file__, "--floor", str(rate), str(seconds)])
        cpu0 = {name: cpu_s(child.pid) for name, child in chain.children.items()}
        try:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                ready = dict(poller.poll(1000))
                # raw receive, stamped before anything is decoded: the bench's own cost stays out
                if chain.bus_sub.sock in ready:
                    parts = chain.bus_sub.sock.recv_multipart()
                    now = time.monotonic_ns()
                    if parts[0] == TOPIC_FRAME:       # each frame of the message
                        n_frames = json.loads(parts[1])["n"]
                        for n, read in frame_stamps(parts, n_frames).tolist():
                            frame_at[n] = (chain.t0_ns + n / rate * 1e9, read)
                            bus_at[n] = now
                if sub.sock in ready:
                    parts = sub.sock.recv_multipart()
                    now = time.monotonic_ns()
                    for n in np.frombuffer(parts[2], "<i8")[::2].tolist():
                        if n in frame_at and n in bus_at:
                            device, read = frame_at.pop(n)
                            stages.append(((read - device) / 1e6, (bus_at.pop(n) - read) / 1e6,
                                           (now - read) / 1e6))
            cost = {name: (cpu_s(chain.children[name].pid) - used) / seconds
                    for name, used in cpu0.items()}
        finally:
            floor.wait()
            sub.sock.close(linger=0)
            chain.close()
    skip = int(rate)  # the first second settles
    s = np.array(stages[skip:] if len(stages) > skip else stages)
    total = s[:, 0] + s[:, 2]
    monitor = s[:, 2] - s[:, 1]

    def pct(x: np.ndarray) -> str:
        return (f"p50 {np.percentile(x, 50):.2f} ms, p99 {np.percentile(x, 99):.2f} ms, "
                f"max {x.max():.2f} ms")

    print(f"latency at {rate:g} Hz, device frame time to the monitor's angles ({len(total)} "
          f"frames): {pct(total)} (targets: p50 < 1.5 ms, p99 within 2 ms of the floor)")
    print(f"  simulator pacing, TCP, driver parse:    {pct(s[:, 0])}")
    print(f"  daemon journal, publish, bus:           {pct(s[:, 1])}")
    print(f"  monitor receive, compute, publish, bus: {pct(monitor)}")
    print("  CPU of each process meanwhile (share of one core, user and system): "
          + ", ".join(f"{name} {100 * share:.1f} %" for name, share in cost.items()))


def cpu_s(pid: int) -> float:
    """The CPU seconds (user and system) process ``pid`` has used so far (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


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
    p.add_argument("--rates", type=float, nargs="*", default=[400, 1000, 2000, 4000],
                   help="rates to sustain (none: latency only)")
    p.add_argument("--latency-seconds", type=float, default=20.0)
    p.add_argument("--latency-rates", type=float, nargs="*", default=[400],
                   help="rates at which to measure the latency and each process's CPU")
    args = p.parse_args()
    best = 0.0
    for r in sorted(args.rates):
        if not sustain(r, args.seconds):
            break                          # the first rate it cannot reach ends the climb
        best = r
    if args.rates:
        print(f"highest rate sustained (every frame, at the rate asked for): {best:,.0f} Hz "
              f"(target 4,000)")
    for r in args.latency_rates:
        latency(r, args.latency_seconds)


if __name__ == "__main__":
    main()
