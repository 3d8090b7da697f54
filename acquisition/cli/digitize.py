"""``mocaplab digitize``: a landmark captured with the pointer through the daemon."""

from __future__ import annotations

import sys

from mocaplab.shared.cli import command_parser, fail, lab_option, parse_or_status, run_command
from mocaplab.shared.errors import MocapError

from .options import client_curve, client_keys_options, control_option


def digitize_command(argv: list[str] | None = None) -> int:
    """Digitise landmarks with the pointer (through the running daemon)."""
    p = command_parser("mocaplab digitize", (
        "Ask the acquisition daemon to capture a landmark: hold the pointer's tip on it, still; "
        "the tip is averaged over the lab's still window, stored in the carrying body's frame in "
        "the subject workbook's landmarks sheet (by the recorder) and reported as a virtual "
        "marker in every frame from then on. Several landmarks are captured in turn; without "
        "--simulator, each after Enter, once the pointer is on it."))
    p.add_argument("--subject", required=True, help="the subject whose landmark it is")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--landmark", action="append", metavar="NAME",
                       help="the landmark (a virtual marker of the lab file, such as VRASIS); "
                            "repeat it for several")
    which.add_argument("--all", action="store_true",
                       help="every virtual marker of the lab file, in its order")
    lab_option(p, "lab configuration whose virtual markers --all captures (default: the "
                  "paper's lab)")
    control_option(p)
    p.add_argument("--simulator", metavar="tcp://HOST:PORT",
                   help="first move the simulator's pointer onto each landmark (no hardware)")
    client_keys_options(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    return run_command("mocaplab digitize", lambda: _digitize(args))


def _digitize(args) -> int:
    import zmq

    from mocaplab.processing.config import load_config

    from ..bus.client import DaemonClient

    names = list(load_config(args.config).virtual_markers) if args.all else args.landmark
    ctx = zmq.Context()
    try:
        client = DaemonClient(ctx, args.control, curve=client_curve(args))
        for name in names:
            status = _one(args, client, name, prompt=len(names) > 1 and not args.simulator)
            if status:
                return status
    finally:
        ctx.term()
    return 0


def _one(args, client, landmark: str, *, prompt: bool) -> int:
    """One landmark captured and said in a line; the exit status of a failure, else 0."""
    from mocaplab.shared.errors import RequestRefused

    from ..tracker.driver import Tracker

    if args.simulator:
        try:
            Tracker.one_command(args.simulator, "SET", f"Sim.Pointer.Target={landmark}")
        except MocapError as exc:
            print(f"mocaplab digitize: the simulator did not move its pointer onto {landmark}: "
                  f"{exc}", file=sys.stderr)
            return 1
    elif prompt:
        print(f"{landmark}: place the pointer's tip on it, hold it still, press Enter",
              file=sys.stderr)
        if not sys.stdin.readline():
            print("mocaplab digitize: no more input; stopped", file=sys.stderr)
            return 1
    try:
        got = client.digitize(args.subject, landmark, timeout_s=15.0)
    except RequestRefused as exc:
        print(f"mocaplab digitize: {landmark}: {exc}", file=sys.stderr)
        return 1
    except MocapError as exc:
        return fail("mocaplab digitize", exc, 1)
    x, y, z = got.xyz_mm
    print(f"{landmark} of {args.subject}: ({x:.2f}, {y:.2f}, {z:.2f}) mm in the frame of "
          f"{got.body}, {got.frames} frames, spread {got.spread_mm:.3f} mm")
    return 0
