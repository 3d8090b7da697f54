"""``mocaplab simulate``: a software tracker on TCP and/or a pseudo-terminal."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocaplab.shared.addresses import LOOPBACK, QTM_PORT, TRACKER_PORT, is_loopback_host
from mocaplab.shared.cli import (
    add_json_events,
    announce,
    command_parser,
    fail,
    frame_rate,
    host_port,
    lab_option,
    parse_or_status,
    positive_float,
)
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import settle_gc, stop_on_signals

from .library import build_library, build_scene
from .server import PtyServer, TcpServer


def simulate_command(argv: list[str] | None = None) -> int:
    """Serve a replayed trial behind the Combined API."""
    args = parse_or_status(_parser(), argv)
    if isinstance(args, int):
        return args
    if args.no_tcp and not args.pty:
        print("mocaplab simulate: nothing to serve (--no-tcp without --pty)", file=sys.stderr)
        return 2
    if sum(x is not None for x in (args.cohort, args.workbook, args.c3d)) > 1:
        print("mocaplab simulate: --cohort, --workbook and --c3d exclude each other",
              file=sys.stderr)
        return 2
    from .faults import Faults

    try:
        faults = Faults.parse(args.fault)
        scene, library, first, source = _scenes(args, faults)
        if args.protocol == "qtm":
            return _serve_qtm(args, scene, source)
        if args.device == "aurora":
            scene, library = _as_aurora(scene, library, args.config,
                                        [b for b in args.bodies.split(",") if b])
            source += " as Aurora sensors"
        device = _device(args, scene, library, first)
    except (MocapError, ValueError) as exc:
        return fail("mocaplab simulate", exc, 2)
    # Everything built so far lives as long as the process: keep it out of the garbage
    # collector's full passes, which otherwise stall the pacing by tens of milliseconds.
    settle_gc()
    try:
        servers = _listen(args, device, faults)
    except OSError as exc:
        print(f"mocaplab simulate: cannot listen: {exc.strerror or exc}", file=sys.stderr)
        return 2
    _describe(args, device, scene, library, faults, source)
    for s in servers:
        _say(f"serving on {s.url}" if isinstance(s, TcpServer) else f"serving on pty {s.path}")
    if args.tools_out:
        _say(f"tool files in {args.tools_out.resolve()}")
    tcp = next((s.url for s in servers if isinstance(s, TcpServer)), None)
    pty = next((str(s.path) for s in servers if isinstance(s, PtyServer)), None)
    announce(args.json_events, "ready", command="simulate", tracker=tcp, pty=pty,
             device_t0_ns=int(device.t0 * 1e9), rate_hz=scene.rate_hz, speed=args.speed)
    try:
        with stop_on_signals() as stop:
            stop.wait()
    finally:
        for s in servers:
            s.stop()
        _say("simulator stopped")
    return 0


def _say(line: str) -> None:
    print(line, flush=True)


def _parser() -> argparse.ArgumentParser:
    p = command_parser("mocaplab simulate", (
        "A software NDI-style tracker replaying a recorded trial (or a built-in synthetic one) "
        "over TCP and/or a serial pseudo-terminal. Ctrl-C stops."))
    p.add_argument("--workbook", type=Path, metavar="FILE", help="subject workbook to replay")
    p.add_argument("--trial", metavar="NAME", help="trial of the workbook (default: first "
                                                    "non-static)")
    p.add_argument("--c3d", type=Path, metavar="FILE",
                   help="C3D trial to replay: the bodies of the lab file (--config), from the "
                        "file's markers of the same names; the file's rate unless --rate")
    p.add_argument("--cohort", type=Path, metavar="DIR",
                   help="every trial of every subject workbook (and subject folder of C3D "
                        "trials, DIR/<subject>/<trial>.c3d) in DIR, switched with "
                        "SET Sim.Trial=<subject>/<trial> (starts on the first)")
    lab_option(p, "lab configuration")
    p.add_argument("--listen", type=host_port, default=None, metavar="HOST:PORT",
                   help="TCP address (default 127.0.0.1:8765; with --protocol qtm, 127.0.0.1:22223)")
    p.add_argument("--protocol", choices=("ndi", "qtm"), default="ndi",
                   help="ndi: NDI's Combined API (default); qtm: Qualisys QTM's real-time "
                        "protocol, 3D markers and 6D bodies (docs/qtm.md)")
    p.add_argument("--device", choices=("vega", "aurora"), default="vega",
                   help="vega: a Polaris Vega, optical tools (default); aurora: an NDI Aurora, "
                        "the lab's markers as wired 5-DOF sensors at 40 Hz (docs/aurora.md)")
    p.add_argument("--bodies", default="", metavar="A,B",
                   help="with --device aurora: the bodies whose markers are sensors (an Aurora "
                        "wires at most 8; default every body)")
    p.add_argument("--no-tcp", action="store_true", help="serve no TCP port")
    p.add_argument("--pty", action="store_true", help="also serve a serial pseudo-terminal")
    p.add_argument("--rate", type=frame_rate, metavar="HZ", help="frame rate (default: trial's)")
    p.add_argument("--speed", type=positive_float, default=1.0, help="replay speed factor")
    p.add_argument("--no-loop", action="store_true", help="stop at the end of the trial")
    p.add_argument("--preload", action="store_true",
                   help="tools already in ports (no tool files needed by clients)")
    p.add_argument("--tools-out", type=Path, metavar="DIR",
                   help="write a tool definition file per body into DIR")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a fault (repeatable): delay=S, jitter=S, corrupt=N, drop=N, "
                        "truncate=N, disconnect=N, accept_after=S, reboot=N, occlusion=P, "
                        "noise=MM, seed=K (docs/live.md, 'Injectable faults')")
    add_json_events(p)
    return p


def _scenes(args, faults):
    """The scene to replay first, the library of the others (a cohort's, else None), the first
    trial's name and what is replayed, in words; raises :class:`MocapError`."""
    if args.cohort:
        library = build_library(args.cohort, args.config, args.rate, faults, warn=_say)
        first = next(iter(library))
        return library[first], library, first, f"{len(library)} trials of {args.cohort} ({first} first)"
    scene, source = build_scene(args.workbook, args.trial, args.config, args.rate, faults,
                                c3d=args.c3d)
    return scene, None, args.trial or "default", source


def _device(args, scene, library, first):
    """The device of ``scene`` (and its library), its tools written to ``--tools-out``; raises
    ``ValueError`` for trials that cannot share one device."""
    from mocaplab.processing.config import load_config

    from .device import Device, DeviceSettings, aurora_settings
    from .tools import make_rom

    if args.tools_out:
        args.tools_out.mkdir(parents=True, exist_ok=True)
        for name, geom in zip(scene.names, scene.geometry):
            (args.tools_out / f"{name}.rom").write_bytes(make_rom(name, geom))
    aurora = args.device == "aurora"
    wired = args.preload or aurora           # tools in the ports at power-up: an Aurora's are
    settings = aurora_settings if aurora else DeviceSettings
    device = Device(scene, settings=settings(speed=args.speed, loop=not args.no_loop,
                                             preloaded=wired,
                                             pointer=load_config(args.config).pointer),
                    library=library, trial=first)
    if not wired:
        _say("no tools in the ports: a client must load each tool's definition (mocaplab "
             "acquire --tools FILE.rom; --tools-out DIR writes them), or start with --preload")
    return device


def _listen(args, device, faults) -> list[TcpServer | PtyServer]:
    """The servers asked for, started; raises ``OSError`` (the ones started are stopped)."""
    servers: list[TcpServer | PtyServer] = []
    try:
        if not args.no_tcp:
            host, port = args.listen or (LOOPBACK, TRACKER_PORT)
            if not is_loopback_host(host):
                _say(f"warning: listening on {host}, not loopback: anyone on that network can "
                     f"drive this simulator")
            servers.append(TcpServer(device, host, port, announce=_say, faults=faults).start())
        if args.pty:
            servers.append(PtyServer(device, announce=_say, faults=faults).start())
    except OSError:
        for s in servers:
            s.stop()
        raise
    return servers


def _describe(args, device, scene, library, faults, source: str) -> None:
    """What is served, at what rate this machine can serve it, and the device's clock."""
    from .faults import Faults

    _say(f"simulating {source}: {scene.n_frames} frames at {scene.rate_hz:g} Hz "
         f"(speed {args.speed:g}), {len(scene.names)} tools: {', '.join(scene.names)}")
    rate = scene.rate_hz * args.speed
    if device.fast:
        # a stream costs a packet per frame; more than half a core for it is more than this
        # machine can pace to the rate asked for (within 0.1 %) beside its clients
        capacity = 0.5 / device.serving_cost_s()
        if capacity < rate:
            _say(f"warning: this machine serves about {capacity:,.0f} frames/s of this scene; "
                 f"{rate:,.0f} Hz (speed {args.speed:g}) will not be met")
        else:
            _say(f"{rate:,.0f} Hz asked; this machine serves up to about {capacity:,.0f} frames/s")
    if library is not None:
        names = list(library)
        _say(f"trials (SET Sim.Trial=<name>): {', '.join(names[:40])}"
             + (f" and {len(names) - 40} more" if len(names) > 40 else ""))
    if faults != Faults():
        _say(f"faults: {', '.join(f'{k}={v}' for k, v in vars(faults).items() if v)}")
    _say(f"device clock origin: monotonic_ns={int(device.t0 * 1e9)} (frame n at origin + "
         f"n / {rate:g} s)")


def _as_aurora(scene, library, config_path, bodies: list[str]):
    """The scene (and every scene of the library) as an Aurora's sensors, one per marker of
    the ``bodies`` (default: all)."""
    from mocaplab.processing.config import load_config

    from .aurora import aurora_scene

    markers = {b.name: b.markers for b in load_config(config_path).bodies}
    if library is not None:
        library = {k: aurora_scene(v, markers, bodies) for k, v in library.items()}
        return next(iter(library.values())), library        # the cohort starts on its first
    return aurora_scene(scene, markers, bodies), library


def _serve_qtm(args, scene, source: str) -> int:
    """The trial over QTM's real-time protocol (:mod:`.qtm`) until a signal stops it."""
    from mocaplab.processing.config import load_config

    from .qtm import QtmServer

    def say(line: str) -> None:
        print(line, flush=True)

    host, port = args.listen or (LOOPBACK, QTM_PORT)
    if not is_loopback_host(host):
        say(f"warning: listening on {host}, not loopback: anyone on that network can read "
            f"this simulator")
    ignored = [flag for flag, on in (("--pty", args.pty), ("--preload", args.preload),
                                     ("--fault", bool(args.fault)),
                                     ("--tools-out", args.tools_out is not None),
                                     ("--speed", args.speed != 1.0)) if on]
    if ignored:
        say(f"note: {', '.join(ignored)} apply to the NDI protocol only; ignored")
    try:
        server = QtmServer(scene, list(load_config(args.config).body_markers), host, port,
                           announce=say).start()
    except OSError as exc:
        print(f"mocaplab simulate: cannot listen: {exc.strerror or exc}", file=sys.stderr)
        return 2
    url = f"qtm://{server.address[0]}:{server.address[1]}"
    say(f"simulating {source} over the QTM real-time protocol: {scene.n_frames} frames at "
        f"{scene.rate_hz:g} Hz, {len(scene.names)} bodies; serving on {url}")
    announce(args.json_events, "ready", command="simulate", tracker=url, pty=None,
             rate_hz=scene.rate_hz, speed=1.0)
    try:
        with stop_on_signals() as stop:
            stop.wait()
    finally:
        server.stop()
        say("simulator stopped")
    return 0
