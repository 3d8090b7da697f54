"""``mocaplab track URL``: a quick live look at a tracker (or the simulator)."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from pathlib import Path

import numpy as np

from mocaplab.common import (
    ANGLES_ENDPOINT,
    BUS_ENDPOINT,
    CONTROL_ENDPOINT,
    LOOPBACK,
    MocapError,
    add_json_events,
    announce,
    fail,
    host_port,
    parse_or_status,
    positive_int,
    settle_gc,
    stop_on_signals,
)


def _baud(value: str) -> int:
    from .tracker.driver import BAUD_CODES

    try:
        b = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if b not in BAUD_CODES:
        raise argparse.ArgumentTypeError(f"{b} is not one of {sorted(BAUD_CODES)}")
    return b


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
    p = argparse.ArgumentParser(prog="mocaplab track", description=(
        "Connect to a tracker (a serial device or pyserial URL, or tcp://host:8765), load tool "
        "files if given, start tracking and show every body live: visible or not, position, "
        "fit error and the frame rate achieved. Ctrl-C stops."))
    p.add_argument("url", metavar="URL")
    p.add_argument("--frames", type=positive_int, metavar="N", help="stop after N frames")
    p.add_argument("--tools", nargs="+", type=Path, default=[], metavar="FILE.rom",
                   help="tool definition files to load")
    p.add_argument("--names", default="", help="comma-separated body names for the tools")
    p.add_argument("--json", action="store_true", help="one JSON object per frame on stdout")
    p.add_argument("--baud", type=_baud, default=115200, help="serial baud rate after COMM")
    p.add_argument("--tx", action="store_true", help="poll TX instead of BX")
    p.add_argument("--no-stream", action="store_true", help="poll even where STREAM exists")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    from .tracker.driver import Tracker, TrackerSettings

    for f in args.tools:
        if not f.is_file():
            print(f"mocaplab track: {f}: no such tool file", file=sys.stderr)
            return 2
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s",
                        stream=sys.stderr)
    settings = TrackerSettings(tools=args.tools, names=[n for n in args.names.split(",") if n],
                               baudrate=args.baud, use_tx=True if args.tx else None,
                               stream=False if args.no_stream else None,
                               timeout_s=args.timeout)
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


def _live_args(parser: argparse.ArgumentParser, argv: list[str] | None):
    """A long-running live command's arguments (with ``--json-events``) or its exit status;
    its log, time-stamped, goes to stderr."""
    add_json_events(parser)
    args = parse_or_status(parser, argv)
    if not isinstance(args, int):
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                            stream=sys.stderr)
    return args


def keys_command(argv: list[str] | None = None) -> int:
    """Make and manage the CURVE keys of the frame bus and the control socket."""
    p = argparse.ArgumentParser(prog="mocaplab keys", description=(
        "Without options: write a server and a client CURVE key pair (server.key, "
        "server.key_secret, client.key, client.key_secret) into DIR and admit the client "
        "(DIR/authorized/client.key). A daemon started with --keys DIR admits exactly the "
        "clients in DIR/authorized; every other key is refused. Secret files are readable by "
        "their owner only; hand each client its own NAME.key_secret and server.key."))
    p.add_argument("folder", type=Path, metavar="DIR")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--add-client", metavar="NAME", help="a new client key pair, admitted")
    group.add_argument("--revoke", metavar="NAME",
                       help="stop admitting a client (a running daemon notices within a second)")
    group.add_argument("--list", action="store_true", help="the clients admitted")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    from .bus.security import add_client, admitted_clients, make_keys, revoke_client

    try:
        if args.list:
            names = admitted_clients(args.folder)
            print("\n".join(names) if names else f"no client is admitted in {args.folder}")
            return 0
        if args.revoke:
            revoke_client(args.folder, args.revoke)
            print(f"client {args.revoke} is no longer admitted")
            return 0
        if args.add_client:
            if not (args.folder / "server.key_secret").exists():
                print(f"mocaplab keys: {args.folder} holds no server keys; run "
                      f"'mocaplab keys {args.folder}' first", file=sys.stderr)
                return 2
            secret = add_client(args.folder, args.add_client)
            print(f"client keys: {secret.with_suffix('.key')} (public), {secret} (secret); "
                  f"admitted")
            return 0
        existing = [f for f in ("server.key_secret", "client.key_secret")
                    if (args.folder / f).exists()]
        if existing:
            print(f"mocaplab keys: {args.folder} already holds {', '.join(existing)}; "
                  f"not overwriting keys", file=sys.stderr)
            return 2
        server, client = make_keys(args.folder)
    except MocapError as exc:
        return fail("mocaplab keys", exc, 2)
    print(f"server keys: {server.with_suffix('.key')} (public), {server} (secret)")
    print(f"client keys: {client.with_suffix('.key')} (public), {client} (secret); admitted")
    return 0


def _client_keys(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keys", type=Path, metavar="DIR",
                   help="CURVE keys of a keyed daemon: DIR holds server.key and this client's "
                        "NAME.key_secret (from 'mocaplab keys')")
    p.add_argument("--client", default="client", metavar="NAME",
                   help="this client's name in --keys (default: client)")


def _client_curve(args):
    from .bus.security import Curve

    return None if args.keys is None else Curve.client(args.keys, args.client)


def acquire_command(argv: list[str] | None = None) -> int:
    """Run the acquisition daemon."""
    p = argparse.ArgumentParser(prog="mocaplab acquire", description=(
        "Track continuously: publish every frame on the ZeroMQ bus (docs/bus.md), journal it to "
        "disk, and take trial start/stop requests on the control socket. SIGINT or SIGTERM "
        "stops tracking and closes cleanly."))
    p.add_argument("--tracker", required=True, metavar="URL",
                   help="serial device, pyserial URL or tcp://host:8765")
    p.add_argument("--tools", nargs="+", type=Path, default=[], metavar="FILE.rom")
    p.add_argument("--names", default="", help="comma-separated body names for the tools")
    p.add_argument("--bus", default=BUS_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--control", default=CONTROL_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--journal", type=Path, default=Path("journal"), metavar="DIR")
    p.add_argument("--min-free-mb", type=float, default=100.0, metavar="MB",
                   help="refuse new trials while the journal's disk has less free (default 100)")
    p.add_argument("--subjects", type=Path, metavar="DIR",
                   help="subject workbooks (the recorder's --out): a subject's landmarks come "
                        "from its landmarks sheet when not digitised in this session")
    p.add_argument("--keys", type=Path, metavar="DIR",
                   help="CURVE keys from 'mocaplab keys' (needed off loopback)")
    p.add_argument("--insecure", action="store_true",
                   help="allow binding off loopback without encryption (prints a warning)")
    p.add_argument("--baud", type=_baud, default=115200)
    p.add_argument("--config", type=Path, metavar="LAB.toml",
                   help="lab configuration (the pointer, the bodies of the --lsl stream)")
    p.add_argument("--lsl", nargs="?", const="mocaplab", metavar="NAME",
                   help="also publish the frames as a Lab Streaming Layer stream of type MoCap "
                        "(default name mocaplab; needs mocaplab[lsl], docs/lsl.md)")
    args = _live_args(p, argv)
    if isinstance(args, int):
        return args
    from mocaplab.processing.config import load_config

    from .bus.security import Curve, check_endpoint
    from .services.daemon import Daemon, DaemonSettings
    from .tracker.driver import Tracker, TrackerSettings

    curve = None
    try:
        if args.keys is not None:
            curve = Curve.server(args.keys)
        for endpoint in (args.bus, args.control):   # configuration first, hardware after
            check_endpoint(endpoint, curve, args.insecure)
        config = load_config(args.config)
        sink = None
        if args.lsl is not None:
            from .services.lsl import FrameStream, pylsl

            pylsl()
        tracker = Tracker.open(args.tracker, TrackerSettings(
            tools=args.tools, names=[n for n in args.names.split(",") if n], baudrate=args.baud))
        daemon = Daemon(tracker, DaemonSettings(bus=args.bus, control=args.control,
                                                journal_dir=args.journal, insecure=args.insecure,
                                                curve=curve, subjects_dir=args.subjects,
                                                min_free_mb=args.min_free_mb, config=config))
        if args.lsl is not None:
            sink = FrameStream(args.lsl, config, tracker)
            daemon.frame_sinks.append(sink)
        daemon.start()
    except MocapError as exc:
        return fail("mocaplab acquire", exc, 2)
    print(f"bus {daemon.publisher.endpoint}, control {daemon.control_endpoint}, "
          f"journal {daemon.journal_path}", flush=True)
    announce(args.json_events, "ready", command="acquire", bus=daemon.publisher.endpoint,
             control=daemon.control_endpoint, journal=str(daemon.journal_path))
    settle_gc()
    try:
        with stop_on_signals() as stop:
            while not stop.is_set() and not daemon.stopping.is_set():
                stop.wait(0.2)
    finally:
        daemon.stop()
        print("acquisition stopped", flush=True)
    return 0


def record_command(argv: list[str] | None = None) -> int:
    """Record trials from the bus into subject workbooks."""
    p = argparse.ArgumentParser(prog="mocaplab record", description=(
        "Subscribe to the acquisition daemon's bus and write each trial, when it stops, into "
        "OUT/<subject>.xlsx (frames the bus lost come from the daemon's journal), then compute "
        "that subject's kinematics (OUT/<subject>_kinematics.xlsx). Ctrl-C stops."))
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--bus", default=BUS_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--config", type=Path, metavar="LAB.toml")
    p.add_argument("--control", default=CONTROL_ENDPOINT, metavar="ENDPOINT",
                   help="the daemon's control socket, asked at start whether a trial is already "
                        "recording (then rebuilt from the journal); 'none' to skip")
    p.add_argument("--no-kinematics", action="store_true")
    p.add_argument("--c3d", action="store_true",
                   help="also write each trial, as it ends, to OUT/<subject>/<trial>.c3d")
    p.add_argument("--from-journal", type=Path, metavar="FILE",
                   help="do not subscribe: rebuild every trial of a daemon's journal into OUT "
                        "(after a recorder was lost or its disk was full), then exit")
    _client_keys(p)
    args = _live_args(p, argv)
    if isinstance(args, int):
        return args
    from mocaplab.common import __version__
    from mocaplab.processing.config import load_config

    from .services.recorder import Recorder

    if args.from_journal is not None and not args.from_journal.is_file():
        print(f"mocaplab record: {args.from_journal}: no such journal file", file=sys.stderr)
        return 2
    live = args.from_journal is None
    try:
        config = load_config(args.config)
        curve = _client_curve(args)
        recorder = Recorder(args.bus, args.out, config, kinematics=not args.no_kinematics,
                            curve=curve, c3d=args.c3d,
                            version=__version__,
                            control=None if args.control == "none" or not live else args.control,
                            on_saved=lambda subject, trial, frames, path: _saved(
                                args.json_events, subject, trial, frames, path),
                            on_landmark=lambda subject, landmark, path: _landmark(
                                args.json_events, subject, landmark, path))
    except (MocapError, OSError) as exc:
        return fail("mocaplab record", exc, 2)
    if not live:
        try:
            written = recorder.replay(args.from_journal)
        except (MocapError, OSError, ValueError) as exc:
            print(f"mocaplab record: {args.from_journal}: {exc}", file=sys.stderr)
            return 1
        finally:
            recorder.close()
        damage = recorder.journal_damage
        print(f"{len(written)} trial(s) rebuilt from {args.from_journal}", flush=True)
        if damage.damaged:
            print(f"mocaplab record: {args.from_journal} is damaged: "
                  f"{len(damage.skipped)} range(s) passed over ({damage.describe()}); frames "
                  f"were lost, see the log", file=sys.stderr)
            return 1
        return 0 if written else 1
    print(f"recording from {args.bus} into {args.out.resolve()}", flush=True)
    announce(args.json_events, "ready", command="record", bus=args.bus, out=str(args.out.resolve()))
    settle_gc()
    try:
        with stop_on_signals() as stop:
            recorder.run(stop)
    finally:
        recorder.close()
    print(f"recorder stopped; {len(recorder.saved)} trial(s) saved", flush=True)
    return 0


def _saved(json_events: bool, subject: str, trial: str, frames: int, path) -> None:
    print(f"saved {trial} of {subject}: {frames} frames in {path}", flush=True)
    announce(json_events, "saved", subject=subject, trial=trial, frames=frames, path=str(path),
             t_wall_ns=time.time_ns())


def _landmark(json_events: bool, subject: str, landmark: str, path) -> None:
    print(f"saved landmark {landmark} of {subject} in {path}", flush=True)
    announce(json_events, "landmark_saved", subject=subject, landmark=landmark, path=str(path))


def monitor_command(argv: list[str] | None = None) -> int:
    """Show (and publish) live joint angles."""
    p = argparse.ArgumentParser(prog="mocaplab monitor", description=(
        "Subscribe to the daemon's frames, compute every joint's angles with the batch stage's "
        "functions and lab configuration, publish them on the angles. topic and show them live. "
        "Ctrl-C stops."))
    p.add_argument("--bus", default=BUS_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--publish", default=ANGLES_ENDPOINT, metavar="ENDPOINT",
                   help="where to publish angles. messages ('none' to publish nothing)")
    p.add_argument("--config", type=Path, metavar="LAB.toml")
    p.add_argument("--convention", metavar="NAME", help="angle convention, over the lab file")
    p.add_argument("--control", default=CONTROL_ENDPOINT, metavar="ENDPOINT",
                   help="the daemon's control socket, told once a second what this monitor "
                        "lost on the bus; 'none' to tell nothing")
    p.add_argument("--no-view", action="store_true", help="publish only, no terminal view")
    p.add_argument("--lsl", nargs="?", const="mocaplab-angles", metavar="NAME",
                   help="also publish the angles as a Lab Streaming Layer stream of type Angles "
                        "(default name mocaplab-angles; needs mocaplab[lsl], docs/lsl.md)")
    _client_keys(p)
    add_json_events(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    from mocaplab.processing.config import load_config

    from .services.monitor import Monitor

    try:
        config = load_config(args.config)
        if args.convention:
            config = config.with_convention(args.convention)
        if args.lsl is not None:
            from .services.lsl import pylsl

            pylsl()                   # before any socket: a missing pylsl is one line
        monitor = Monitor(args.bus, config,
                          publish=None if args.publish == "none" else args.publish,
                          control=None if args.control == "none" else args.control,
                          curve=_client_curve(args))
        if args.lsl is not None:
            from .services.lsl import AngleStream

            monitor.lsl = AngleStream(args.lsl, monitor.joint_names, monitor.components)
    except MocapError as exc:
        return fail("mocaplab monitor", exc, 2)
    if monitor.publisher is not None:
        print(f"angles on {monitor.publisher.endpoint}", flush=True)
    announce(args.json_events, "ready", command="monitor", bus=args.bus,
             angles=monitor.publisher.endpoint if monitor.publisher is not None else None)
    settle_gc()
    try:
        with stop_on_signals() as stop:
            monitor.run(stop, live=not args.no_view)
    finally:
        monitor.close()
    return 0


def digitize_command(argv: list[str] | None = None) -> int:
    """Digitise a landmark with the pointer (through the running daemon)."""
    p = argparse.ArgumentParser(prog="mocaplab digitize", description=(
        "Ask the acquisition daemon to capture a landmark: hold the pointer's tip on it, still; "
        "the tip is averaged over the lab's still window, stored in the carrying body's frame in "
        "the subject workbook's landmarks sheet (by the recorder) and reported as a virtual "
        "marker in every frame from then on."))
    p.add_argument("--subject", required=True)
    p.add_argument("--landmark", required=True, metavar="NAME")
    p.add_argument("--control", default=CONTROL_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--simulator", metavar="tcp://HOST:PORT",
                   help="first move the simulator's pointer onto the landmark (no hardware)")
    _client_keys(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    import zmq

    from .tracker.driver import Tracker

    if args.simulator:
        try:
            Tracker.one_command(args.simulator, "SET", f"Sim.Pointer.Target={args.landmark}")
        except MocapError as exc:
            print(f"mocaplab digitize: the simulator did not move its pointer: {exc}",
                  file=sys.stderr)
            return 1
    from .bus.control import request

    ctx = zmq.Context()
    try:
        answer = request(ctx, args.control, {"cmd": "digitize", "subject": args.subject,
                                             "landmark": args.landmark}, timeout_s=15.0,
                         curve=_client_curve(args))
    except MocapError as exc:
        return fail("mocaplab digitize", exc, 1)
    finally:
        ctx.term()
    if not answer.get("ok"):
        print(f"mocaplab digitize: {answer.get('error')}", file=sys.stderr)
        return 1
    x, y, z = answer["xyz_mm"]
    print(f"{args.landmark} of {args.subject}: ({x:.2f}, {y:.2f}, {z:.2f}) mm in the frame of "
          f"{answer['body']}, {answer['frames']} frames, spread {answer['spread_mm']:.3f} mm")
    return 0


def dashboard_command(argv: list[str] | None = None) -> int:
    """Serve the live session to a browser as a WebSocket feed."""
    p = argparse.ArgumentParser(prog="mocaplab dashboard", description=(
        "Subscribe to the daemon's bus and the monitor's angles and serve them on a WebSocket at "
        "ws://HOST:PORT/ws (docs/dashboard.md): the newest joint angles up to 60 times a second, "
        "the link's status every second, the session's events, and trial controls passed to the "
        "daemon's control socket. Ctrl-C stops."))
    p.add_argument("--bus", default=BUS_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--angles", default=ANGLES_ENDPOINT, metavar="ENDPOINT",
                   help="the monitor's angles (its --publish)")
    p.add_argument("--control", default=CONTROL_ENDPOINT, metavar="ENDPOINT",
                   help="the daemon's control socket; 'none' for a view without controls")
    p.add_argument("--listen", type=host_port, default=(LOOPBACK, 8050), metavar="HOST:PORT",
                   help="where to serve (default 127.0.0.1:8050; any other address needs the "
                        "token printed at start)")
    p.add_argument("--config", type=Path, metavar="LAB.toml",
                   help="lab configuration: the joints and landmarks the page shows")
    p.add_argument("--recordings", type=Path, metavar="DIR",
                   help="the recorder's --out: a saved trial's curves are shown from its "
                        "kinematics workbook")
    p.add_argument("--results", type=Path, metavar="DIR",
                   help="a batch's --out: the population's bands shown beside a saved trial")
    _client_keys(p)
    add_json_events(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    import asyncio

    from mocaplab.processing.config import load_config

    from .services.dashboard import Dashboard

    host, port = args.listen
    try:
        dash = Dashboard(bus=args.bus, angles=args.angles,
                         control=None if args.control == "none" else args.control,
                         host=host, port=port, curve=_client_curve(args),
                         config=load_config(args.config), recordings=args.recordings,
                         results=args.results)
    except MocapError as exc:
        return fail("mocaplab dashboard", exc, 2)

    async def main() -> int:
        stop = asyncio.Event()
        task = asyncio.create_task(dash.serve(stop))
        ready = asyncio.create_task(dash.ready.wait())
        await asyncio.wait([task, ready], return_when=asyncio.FIRST_COMPLETED)
        if task.done():
            task.result()                          # raises what stopped it (cannot listen)
        h, bound = dash.address
        query = f"?token={dash.token}" if dash.token else ""
        url = f"ws://{h}:{bound}/ws{query}"
        page = f"http://{h}:{bound}/{query}"
        if not dash.loopback:
            print(f"warning: serving on {h}, not loopback; the page and the feed need the token",
                  flush=True)
        print(f"dashboard on {page} (feed {url})", flush=True)
        announce(args.json_events, "ready", command="dashboard", page=page, feed=url)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await task
        return 0

    try:
        return asyncio.run(main())
    except OSError as exc:
        print(f"mocaplab dashboard: cannot listen on {host}:{port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
