"""``mocaplab dashboard``: the live session in a browser."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from mocaplab.shared.addresses import ANGLES_ENDPOINT, LOOPBACK
from mocaplab.shared.cli import (
    add_json_events,
    announce,
    command_parser,
    fail,
    host_port,
    lab_option,
    parse_or_status,
)
from mocaplab.shared.errors import MocapError

from .options import bus_option, client_curve, client_keys_options, control_of, control_option, endpoint


def dashboard_command(argv: list[str] | None = None) -> int:
    """Serve the live session to a browser as a WebSocket feed."""
    args = parse_or_status(_parser(), argv)
    if isinstance(args, int):
        return args
    import asyncio

    host, port = args.listen
    try:
        dash = _open(args)
    except MocapError as exc:
        return fail("mocaplab dashboard", exc, 2)
    try:
        return asyncio.run(_serve(dash, args.json_events))
    except OSError as exc:
        print(f"mocaplab dashboard: cannot listen on {host}:{port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2


def _parser() -> argparse.ArgumentParser:
    p = command_parser("mocaplab dashboard", (
        "Subscribe to the daemon's bus and the monitor's angles and serve them on a WebSocket at "
        "ws://HOST:PORT/ws (docs/dashboard.md): the newest joint angles up to 60 times a second, "
        "the link's status every second, the session's events, and trial controls passed to the "
        "daemon's control socket. Ctrl-C stops."))
    bus_option(p, "the daemon's bus (its status and events)")
    p.add_argument("--angles", default=ANGLES_ENDPOINT, type=endpoint, metavar="ENDPOINT",
                   help="the monitor's angles (its --publish)")
    control_option(p, "the daemon's control socket; 'none' for a view without controls", optional=True)
    p.add_argument("--listen", type=host_port, default=(LOOPBACK, 8050), metavar="HOST:PORT",
                   help="where to serve (default 127.0.0.1:8050; any other address needs the "
                        "token printed at start)")
    lab_option(p, "lab configuration: the joints and landmarks the page shows")
    p.add_argument("--recordings", type=Path, metavar="DIR",
                   help="the recorder's --out: a saved trial's curves are shown from its "
                        "kinematics workbook")
    p.add_argument("--results", type=Path, metavar="DIR",
                   help="a batch's --out: the population's bands shown beside a saved trial")
    p.add_argument("--reference", type=Path, metavar="REF.json",
                   help="a reference population (mocaplab reference build): a saved walking "
                        "trial's mean cycles shown against its band, with the trial's GPS "
                        "(needs --recordings)")
    client_keys_options(p)
    add_json_events(p)
    return p


def _open(args: argparse.Namespace):
    """The dashboard the options describe (its reference read, its lab loaded), not serving."""
    from mocaplab.processing.config import load_config

    from ..services.dashboard.service import Dashboard

    host, port = args.listen
    reference = None
    if args.reference is not None:
        from mocaplab.processing.formats.reference import read_reference

        if args.recordings is None:
            raise MocapError("--reference scores the recorder's saved trials: give "
                             "--recordings DIR too")
        reference = read_reference(args.reference)
    return Dashboard(bus=args.bus, angles=args.angles, control=control_of(args),
                     host=host, port=port, curve=client_curve(args),
                     config=load_config(args.config), recordings=args.recordings,
                     results=args.results, reference=reference)


async def _serve(dash, json_events: bool) -> int:
    """Serve until SIGINT or SIGTERM, saying where (and announcing ready) once listening."""
    import asyncio

    from ..services.dashboard.gate import WILDCARD_HOSTS, url_host

    stop = asyncio.Event()
    task = asyncio.create_task(dash.serve(stop))
    ready = asyncio.create_task(dash.ready.wait())
    await asyncio.wait([task, ready], return_when=asyncio.FIRST_COMPLETED)
    if task.done():
        task.result()                          # raises what stopped it (cannot listen)
    assert dash.address is not None             # set before ready is
    h, bound = dash.address
    query = f"?token={dash.token}" if dash.token else ""
    url = f"ws://{url_host(h)}:{bound}/ws{query}"
    page = f"http://{url_host(h)}:{bound}/{query}"
    if not dash.loopback:
        every = " (every address of this machine: open the page by one of them)" \
            if h in WILDCARD_HOSTS else ""
        print(f"warning: serving on {h}{every}, not loopback; the page and the feed need the "
              f"token", flush=True)
    print(f"dashboard on {page} (feed {url})", flush=True)
    announce(json_events, "ready", command="dashboard", page=page, feed=url)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await task
    return 0
