"""Session benchmark: one subject, trial after trial, through the real processes.

The simulator serves 7 tools x 4 markers at ``--rate`` (the built-in 100 Hz trial replayed
faster); the daemon, the recorder and the monitor run as in a lab. Each trial holds exactly
``rate x seconds`` device frames (``stop_trial`` at its last frame) and the next one starts as
soon as it has stopped, so saves overlap recording as they do in a session. Printed per trial: the
seconds from its ``trial_stop`` until the recorder says it is in both ``<subject>.xlsx`` and
``<subject>_kinematics.xlsx`` (its ``saved`` line comes after both), and at the end the
recorder's peak memory and whether every trial is complete (consecutive frames, rate x duration,
across however many workbooks the session needed).

    python bench/session.py [--trials 20] [--seconds 20] [--rate 400]

Targets: every save within 15 s, the last no slower than 1.5 times the first, the recorder's peak
memory under 1.5 GB.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import zmq

from mocaplab.acquisition.bus.client import DaemonClient
from mocaplab.acquisition.bus.messages import TOPIC_EVENT
from mocaplab.acquisition.bus.schema import TrialStart, TrialStop, event_of
from mocaplab.acquisition.bus.sockets import Subscriber
from mocaplab.chain import Chain
from mocaplab.processing.batch.subject import discover, read_job
from mocaplab.processing.config import default_config
from mocaplab.shared.errors import RequestRefused


def peak_rss_mb(pid: int) -> float:
    """The process's peak resident memory (VmHWM), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rate", type=float, default=400.0)
    args = p.parse_args()
    wanted = int(round(args.rate * args.seconds))
    ctx = zmq.Context()
    with tempfile.TemporaryDirectory() as tmp, \
            Chain(Path(tmp), args={"simulate": ["--speed", str(args.rate / 100.0)]}) as chain:
        bus = Subscriber(chain.bus, (TOPIC_EVENT,), context=ctx, hwm=1_000_000)
        record = chain.children["record"]

        daemon = DaemonClient(ctx, chain.control, timeout_s=10)

        stop_wall: dict[str, int] = {}
        names = [f"trial{k:02d}" for k in range(1, args.trials + 1)]
        for name in names:
            try:
                daemon.start_trial("S01", name)
            except RequestRefused as exc:
                raise SystemExit(f"start_trial refused: {exc}") from None
            got = bus.receive_until(lambda m: m.topic == TOPIC_EVENT and
                                    isinstance(event_of(m.header), TrialStart), 30)
            start = event_of(got.header) if got is not None else None
            if start is None or start.after_frame is None:
                raise SystemExit(f"{name} did not start after a frame")
            # the trial's first frame is the one after ``after_frame``; it holds ``wanted``
            try:
                daemon.stop_trial(start.after_frame + wanted)
            except RequestRefused as exc:
                raise SystemExit(f"stop_trial refused: {exc}") from None
            got = bus.receive_until(lambda m: m.topic == TOPIC_EVENT and
                                    isinstance(event_of(m.header), TrialStop),
                                    30 + 2 * args.seconds)
            if got is None:
                raise SystemExit(f"{name} did not stop")
            stop_wall[name] = event_of(got.header).t_wall_ns
        # the recorder stamps its saved line once both workbooks hold the trial
        save_s = {name: (record.wait_announcement("saved", 600, subject="S01", trial=name)["t_wall_ns"]
                         - stop_wall[name]) / 1e9 for name in names}
        peak = peak_rss_mb(record.pid)
        bus.close()
        config = default_config()
        (job,) = discover(chain.recordings, max_mb=config.limits.max_workbook_mb)
        session = read_job(job, config)
    ctx.term()
    for k, name in enumerate(names, start=1):
        print(f"trial {k:2d}: in both workbooks {save_s[name]:5.1f} s after its stop")
    complete = []
    for name in names:
        # a trial longer than one workbook takes is saved in segments: name, name-2, name-3...
        parts = [t for t in session.trials if t.name == name or
                 str(session.meta.get(f"segment_{t.name}", "")).endswith(f"of trial {name}")]
        t = None
        if parts:
            t = parts[0]
            t = type(t)(name, np.concatenate([p.frame for p in parts]),
                        np.concatenate([p.time_s for p in parts]), t.marker_names,
                        np.concatenate([p.markers for p in parts]))
        ok = t is not None and len(t.frame) == wanted and bool(np.all(np.diff(t.frame) == 1))
        complete.append(ok)
        if not ok:
            print(f"  {name}: " + ("missing" if t is None else
                  f"{len(t.frame)} frames, {int(np.sum(np.diff(t.frame) != 1))} breaks, "
                  f"frames {t.frame[0]}..{t.frame[-1]}"))
    first, last = save_s[names[0]], save_s[names[-1]]
    print(f"workbooks: {len(job.paths)} ({', '.join(Path(q).name for q in job.paths)})")
    print(f"every trial complete ({wanted} consecutive frames): {all(complete)} "
          f"({sum(complete)} of {len(names)})")
    print(f"slowest save {max(save_s.values()):.1f} s (target <= 15 s); last / first "
          f"{last / first:.2f} (target <= 1.5); recorder peak memory {peak:,.0f} MB "
          f"(target < 1,500 MB)")


if __name__ == "__main__":
    main()
