"""``mocaplab acquire``: the acquisition daemon."""

from __future__ import annotations

import argparse
from pathlib import Path

from mocaplab.shared.cli import announce, command_parser, fail, lab_option
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import settle_gc, stop_on_signals

from .options import baud, bus_option, control_option, live_args, lsl_name, server_keys_option


def acquire_command(argv: list[str] | None = None) -> int:
    """Run the acquisition daemon."""
    args = live_args(_parser(), argv)
    if isinstance(args, int):
        return args
    with stop_on_signals() as stop:     # from the start: a signal while it starts is kept
        try:
            daemon, tracker = _open(args)
            daemon.start()
        except MocapError as exc:
            return fail("mocaplab acquire", exc, 2)
        try:
            _serve(args, daemon, tracker, stop)
        finally:
            daemon.stop()
            print("acquisition stopped", flush=True)
    return 0


def _parser() -> argparse.ArgumentParser:
    p = command_parser("mocaplab acquire", (
        "Track continuously: publish every frame on the ZeroMQ bus (docs/bus.md), journal it to "
        "disk, and take trial start/stop requests on the control socket. SIGINT or SIGTERM "
        "stops tracking and closes cleanly."))
    p.add_argument("--tracker", required=True, metavar="URL",
                   help="serial device, pyserial URL or tcp://host:8765")
    p.add_argument("--tools", nargs="+", type=Path, default=[], metavar="FILE.rom",
                   help="tool definition files to load into the tracker (none: tools already in "
                        "its ports)")
    p.add_argument("--names", default="", help="comma-separated body names for the tools")
    bus_option(p, "where to publish frames, status and events", bind=True)
    control_option(p, "where to take control requests (mocaplab trial, record, dashboard)",
                   bind=True)
    p.add_argument("--journal", type=Path, default=Path("journal"), metavar="DIR",
                   help="the crash-safe journal of every frame and event, one file per run")
    p.add_argument("--min-free-mb", type=float, default=100.0, metavar="MB",
                   help="refuse new trials while the journal's disk has less free (default 100)")
    p.add_argument("--subjects", type=Path, metavar="DIR",
                   help="subject workbooks (the recorder's --out): a subject's landmarks come "
                        "from its landmarks sheet when not digitised in this session")
    server_keys_option(p)
    p.add_argument("--insecure", action="store_true",
                   help="allow binding off loopback without encryption (prints a warning)")
    p.add_argument("--baud", type=baud, default=115200, help="serial baud rate after COMM")
    lab_option(p, "lab configuration (the pointer, the bodies of the --lsl stream)")
    p.add_argument("--lsl", nargs="?", const="mocaplab", type=lsl_name, metavar="NAME",
                   help="also publish the frames as a Lab Streaming Layer stream of type MoCap "
                        "(default name mocaplab; needs mocaplab[lsl], docs/lsl.md)")
    return p


def _open(args: argparse.Namespace):
    """The daemon (not started) and its tracker: the configuration checked first (keys,
    addresses, the lab file, pylsl), the hardware after."""
    from mocaplab.processing.config import load_config

    from ..bus.security import Curve, check_endpoint
    from ..services.daemon.service import Daemon, DaemonSettings
    from ..tracker.backend import NdiSettings, QtmSettings, TrackerSettings
    from ..tracker.registry import open_tracker

    curve = Curve.server(args.keys) if args.keys is not None else None
    for endpoint in (args.bus, args.control):
        check_endpoint(endpoint, curve, args.insecure)
    config = load_config(args.config)
    if args.lsl is not None:
        from ..services.lsl.outlets import pylsl

        pylsl()
    names = [n for n in args.names.split(",") if n]
    # a tool named like a lab body has that body's markers, whichever are seen: the frames keep
    # one layout through occlusions
    tracker = open_tracker(args.tracker, TrackerSettings(
        names=names, marker_counts={b.name: len(b.markers) for b in config.bodies},
        body_markers=config.markers_by_body,
        ndi=NdiSettings(tools=args.tools, baudrate=args.baud),
        qtm=QtmSettings(points=config.point_names)), wait=True)
    daemon = Daemon(tracker, DaemonSettings(
        bus=args.bus, control=args.control, journal_dir=args.journal,
        insecure=args.insecure, curve=curve, subjects_dir=args.subjects,
        min_free_mb=args.min_free_mb, config=config))
    if args.lsl is not None:
        from ..services.lsl.outlets import FrameStream

        daemon.frame_sinks.append(FrameStream(args.lsl, config, tracker))
    return daemon, tracker


def _serve(args, daemon, tracker, stop) -> None:
    """Say where the daemon is, wait for its tracker's first frames (saying that it waits, if
    the tracker was not there), announce ready, then run until ``stop``."""
    print(f"bus {daemon.publisher.endpoint}, control {daemon.control_endpoint}, "
          f"journal {daemon.journal_path}", flush=True)
    where = dict(bus=daemon.publisher.endpoint, control=daemon.control_endpoint,
                 journal=str(daemon.journal_path))
    if tracker.waiting:
        print(f"link: waiting for the tracker at {args.tracker} (it does not answer yet); "
              f"Ctrl-C stops", flush=True)
        announce(args.json_events, "waiting", command="acquire", tracker=args.tracker, **where)
    while not daemon.wait_ready(0.2):            # ready: the tracker delivers frames
        if stop.is_set() or daemon.stopping.is_set():
            return
    if not tracker.slots:
        print("warning: the tracker reports no tools, so no body is tracked: load each "
              "tool's definition with --tools FILE.rom (the simulator: --preload or "
              "--tools-out DIR)", flush=True)
    announce(args.json_events, "ready", command="acquire", **where,
             tools=[s.name for s in tracker.slots.values()])
    settle_gc()
    while not stop.is_set() and not daemon.stopping.is_set():
        stop.wait(0.2)
