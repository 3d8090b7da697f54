"""``mocaplab digitize``: a landmark captured with the pointer through the daemon."""

from __future__ import annotations

import sys

from mocaplab.common import (
    CONTROL_ENDPOINT,
    MocapError,
    command_parser,
    fail,
    parse_or_status,
)

from .options import client_curve, client_keys_options, endpoint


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
    p.add_argument("--control", default=CONTROL_ENDPOINT, type=endpoint, metavar="ENDPOINT",
                   help="the daemon's control socket")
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
    from ..bus.control import request

    ctx = zmq.Context()
    try:
        answer = request(ctx, args.control, {"cmd": "digitize", "subject": args.subject,
                                             "landmark": args.landmark}, timeout_s=15.0,
                         curve=client_curve(args))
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
