"""``mocaplab monitor``: live joint angles of every frame."""

from __future__ import annotations

import logging

from mocaplab.shared.addresses import ANGLES_ENDPOINT
from mocaplab.shared.cli import (
    add_json_events,
    announce,
    command_parser,
    fail,
    lab_option,
    log_to_stderr,
    parse_or_status,
)
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import settle_gc, stop_on_signals

from .options import (
    bind_endpoint_or_none,
    bus_option,
    client_curve,
    client_keys_options,
    control_of,
    control_option,
    lsl_name,
)


def monitor_command(argv: list[str] | None = None) -> int:
    """Show (and publish) live joint angles."""
    p = command_parser("mocaplab monitor", (
        "Subscribe to the daemon's frames, compute every joint's angles with the batch stage's "
        "functions and lab configuration, publish them on the angles. topic and show them live. "
        "Ctrl-C stops."))
    bus_option(p)
    p.add_argument("--publish", default=ANGLES_ENDPOINT, type=bind_endpoint_or_none, metavar="ENDPOINT",
                   help="where to publish angles. messages ('none' to publish nothing)")
    lab_option(p)
    p.add_argument("--convention", metavar="NAME", help="angle convention, over the lab file")
    control_option(p, "the daemon's control socket, told once a second what this monitor "
                        "lost on the bus; 'none' to tell nothing", optional=True)
    p.add_argument("--no-view", action="store_true", help="publish only, no terminal view")
    p.add_argument("--lsl", nargs="?", const="mocaplab-angles", type=lsl_name, metavar="NAME",
                   help="also publish the angles as a Lab Streaming Layer stream of type Angles "
                        "(default name mocaplab-angles; needs mocaplab[lsl], docs/lsl.md)")
    client_keys_options(p)
    add_json_events(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    # without the terminal view the log is the monitor's voice; with it, only what goes wrong
    log_to_stderr(logging.INFO if args.no_view else logging.WARNING)
    from mocaplab.processing.config import load_config

    from ..services.monitor.service import Monitor

    try:
        config = load_config(args.config)
        if args.convention:
            config = config.with_convention(args.convention)
        if args.lsl is not None:
            from ..services.lsl.outlets import pylsl

            pylsl()                   # before any socket: a missing pylsl is one line
        monitor = Monitor(args.bus, config,
                          publish=None if args.publish == "none" else args.publish,
                          control=control_of(args),
                          curve=client_curve(args))
        if args.lsl is not None:
            from ..services.lsl.outlets import AngleStream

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
