"""``mocaplab digitize``: a landmark captured with the pointer through the daemon."""

from __future__ import annotations

import sys

from mocaplab.shared.cli import command_parser, fail, parse_or_status
from mocaplab.shared.errors import MocapError

from .options import client_curve, client_keys_options, control_option


def digitize_command(argv: list[str] | None = None) -> int:
    """Digitise a landmark with the pointer (through the running daemon)."""
    p = command_parser("mocaplab digitize", (
        "Ask the acquisition daemon to capture a landmark: hold the pointer's tip on it, still; "
        "the tip is averaged over the lab's still window, stored in the carrying body's frame in "
        "the subject workbook's landmarks sheet (by the recorder) and reported as a virtual "
        "marker in every frame from then on."))
    p.add_argument("--subject", required=True, help="the subject whose landmark it is")
    p.add_argument("--landmark", required=True, metavar="NAME",
                   help="the landmark (a virtual marker of the lab file, such as VRASIS)")
    control_option(p)
    p.add_argument("--simulator", metavar="tcp://HOST:PORT",
                   help="first move the simulator's pointer onto the landmark (no hardware)")
    client_keys_options(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    import zmq

    from ..tracker.driver import Tracker

    if args.simulator:
        try:
            Tracker.one_command(args.simulator, "SET", f"Sim.Pointer.Target={args.landmark}")
        except MocapError as exc:
            print(f"mocaplab digitize: the simulator did not move its pointer: {exc}",
                  file=sys.stderr)
            return 1
    from mocaplab.shared.errors import RequestRefused

    from ..bus.client import DaemonClient

    ctx = zmq.Context()
    try:
        got = DaemonClient(ctx, args.control, curve=client_curve(args)).digitize(
            args.subject, args.landmark, timeout_s=15.0)
    except RequestRefused as exc:
        print(f"mocaplab digitize: {exc}", file=sys.stderr)
        return 1
    except MocapError as exc:
        return fail("mocaplab digitize", exc, 1)
    finally:
        ctx.term()
    x, y, z = got.xyz_mm
    print(f"{args.landmark} of {args.subject}: ({x:.2f}, {y:.2f}, {z:.2f}) mm in the frame of "
          f"{got.body}, {got.frames} frames, spread {got.spread_mm:.3f} mm")
    return 0
