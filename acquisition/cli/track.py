"""``mocaplab track URL``: a quick live look at a tracker (or the simulator)."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from mocaplab.shared.cli import command_parser, fail, log_to_stderr, parse_or_status, positive_int
from mocaplab.shared.errors import MocapError

from .options import baud


def _table(frame, rate_hz: float, stats):
    from rich.table import Table

    t = Table(title=f"frame {frame.frame_number}   {rate_hz:6.1f} Hz achieved   "
                    f"skipped {stats.skipped}   reconnects {stats.reconnects}")
    for col in ("body", "status", "x mm", "y mm", "z mm", "error mm", "markers seen"):
        t.add_column(col, justify="right" if col not in ("body", "status") else "left")
    for b in frame.bodies:
        seen = int(np.isfinite(b.markers_mm).all(axis=1).sum())
        pos = ["-"] * 3 if not b.visible else [f"{v:8.2f}" for v in b.translation_mm]
        err = f"{b.fit_error_mm:.3f}" if b.visible else "-"
        style = "green" if b.visible else "red"
        t.add_row(b.name, f"[{style}]{b.status}[/]", *pos, err, f"{seen}/{len(b.markers_mm)}")
    return t


def track_command(argv: list[str] | None = None) -> int:
    """Connect to a tracker and show its bodies live (or print JSON lines)."""
    p = command_parser("mocaplab track", (
        "Connect to a tracker (a serial device or pyserial URL, or tcp://host:8765), load tool "
        "files if given, start tracking and show every body live: visible or not, position, "
        "fit error and the frame rate achieved. Ctrl-C stops."))
    p.add_argument("url", metavar="URL",
                   help="the tracker: tcp://HOST:8765, a serial device (/dev/ttyUSB0) or a "
                        "pyserial URL")
    p.add_argument("--frames", type=positive_int, metavar="N", help="stop after N frames")
    p.add_argument("--tools", nargs="+", type=Path, default=[], metavar="FILE.rom",
                   help="tool definition files to load")
    p.add_argument("--names", default="", help="comma-separated body names for the tools")
    p.add_argument("--json", action="store_true", help="one JSON object per frame on stdout")
    p.add_argument("--baud", type=baud, default=115200, help="serial baud rate after COMM")
    p.add_argument("--tx", action="store_true", help="poll TX instead of BX")
    p.add_argument("--no-stream", action="store_true", help="poll even where STREAM exists")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="how long to wait for each reply (s)")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    from ..tracker.backend import NdiSettings, TrackerSettings
    from ..tracker.driver import Tracker

    for f in args.tools:
        if not f.is_file():
            print(f"mocaplab track: {f}: no such tool file", file=sys.stderr)
            return 2
    log_to_stderr(logging.WARNING, "%(levelname)s %(message)s")
    settings = TrackerSettings(names=[n for n in args.names.split(",") if n],
                               timeout_s=args.timeout,
                               ndi=NdiSettings(tools=args.tools, baudrate=args.baud,
                                               use_tx=True if args.tx else None,
                                               stream=False if args.no_stream else None))
    tracker = None
    try:
        tracker = Tracker.open(args.url, settings)
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        if args.json:
            for frame in tracker.frames(args.frames):
                print(json.dumps(frame.to_record()), flush=True)
        else:
            _live(tracker, args.frames)
        return 0
    except KeyboardInterrupt:
        return 0
    except MocapError as exc:
        return fail("mocaplab track", exc, 1)
    finally:
        if tracker is not None:
            tracker.close()


def _live(tracker, count: int | None) -> None:
    from rich.live import Live

    times: list[float] = []
    with Live(refresh_per_second=10, transient=False) as live:
        last_draw = 0.0
        for frame in tracker.frames(count):
            now = time.monotonic()
            times = (times + [now])[-200:]
            rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
            if now - last_draw > 0.1 or count is not None and tracker.stats.frames >= count:
                live.update(_table(frame, rate, tracker.stats))
                last_draw = now
