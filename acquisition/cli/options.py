"""Options and helpers the live commands share: a tracker's live settings, a client's CURVE keys."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from mocaplab.common import (
    add_json_events,
    parse_or_status,
)


def live_args(parser: argparse.ArgumentParser, argv: list[str] | None):
    """A long-running live command's arguments (with ``--json-events``) or its exit status;
    its log, time-stamped, goes to stderr."""
    add_json_events(parser)
    args = parse_or_status(parser, argv)
    if not isinstance(args, int):
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                            stream=sys.stderr)
    return args


def client_keys_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keys", type=Path, metavar="DIR",
                   help="CURVE keys of a keyed daemon: DIR holds server.key and this client's "
                        "NAME.key_secret (from 'mocaplab keys')")
    p.add_argument("--client", default="client", metavar="NAME",
                   help="this client's name in --keys (default: client)")


def client_curve(args):
    from ..bus.security import Curve

    return None if args.keys is None else Curve.client(args.keys, args.client)


def baud(value: str) -> int:
    from ..tracker.driver import BAUD_CODES

    try:
        b = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if b not in BAUD_CODES:
        raise argparse.ArgumentTypeError(f"{b} is not one of {sorted(BAUD_CODES)}")
    return b
