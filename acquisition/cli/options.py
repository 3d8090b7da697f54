"""The option groups the live commands share (the bus, the control socket, a client's or the
daemon's CURVE keys) and the argparse types behind them; the lab file's option is every layer's
(:func:`mocaplab.shared.cli.lab_option`)."""

from __future__ import annotations

import argparse
import logging
import re
from pathlib import Path

from mocaplab.shared.addresses import BUS_ENDPOINT, CONTROL_ENDPOINT
from mocaplab.shared.cli import add_json_events, log_to_stderr, parse_or_status


def live_args(parser: argparse.ArgumentParser, argv: list[str] | None):
    """A long-running live command's arguments (with ``--json-events``) or its exit status;
    its log, time-stamped, goes to stderr."""
    add_json_events(parser)
    args = parse_or_status(parser, argv)
    if not isinstance(args, int):
        log_to_stderr(logging.INFO)
    return args


def bus_option(p: argparse.ArgumentParser, help: str = "the daemon's bus", *,
               bind: bool = False) -> None:
    """``--bus ENDPOINT``: the daemon's bus, to connect to (or, ``bind``, to publish on)."""
    p.add_argument("--bus", default=BUS_ENDPOINT, type=bind_endpoint if bind else endpoint,
                   metavar="ENDPOINT", help=help)


def control_option(p: argparse.ArgumentParser, help: str = "the daemon's control socket", *,
                   bind: bool = False, optional: bool = False) -> None:
    """``--control ENDPOINT``: the daemon's control socket, to ask (or, ``bind``, to answer
    on); ``optional``: ``none`` goes without it (:func:`control_of`)."""
    kind = bind_endpoint if bind else endpoint_or_none if optional else endpoint
    p.add_argument("--control", default=CONTROL_ENDPOINT, type=kind, metavar="ENDPOINT",
                   help=f"{help} (default: {CONTROL_ENDPOINT})")


def control_of(args: argparse.Namespace) -> str | None:
    """The control endpoint an optional ``--control`` gave; None for ``none``."""
    return None if args.control == "none" else args.control


def server_keys_option(p: argparse.ArgumentParser) -> None:
    """``--keys DIR``: the daemon's own CURVE keys (``mocaplab keys``)."""
    p.add_argument("--keys", type=Path, metavar="DIR",
                   help="CURVE keys from 'mocaplab keys' (needed off loopback)")


def client_keys_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keys", type=Path, metavar="DIR",
                   help="CURVE keys of a keyed daemon: DIR holds server.key and this client's "
                        "NAME.key_secret (from 'mocaplab keys')")
    p.add_argument("--client", default="client", metavar="NAME",
                   help="this client's name in --keys (default: client)")


def client_curve(args: argparse.Namespace):
    """This client's CURVE keys from ``--keys`` and ``--client``; None without ``--keys``."""
    from ..bus.security import Curve

    return None if args.keys is None else Curve.client(args.keys, args.client)


_TCP = re.compile(r"tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]{1,253}):(?P<port>[0-9]{1,5}|\*)")
_IPC = re.compile(r"ipc://[^\x00-\x1f]{1,100}")


def _endpoint(value: str, *, bind: bool) -> str:
    m = _TCP.fullmatch(value)
    if m is not None:
        port = m.group("port")
        if port == "*" and bind or port != "*" and 1 <= int(port) <= 65535:
            return value
    elif _IPC.fullmatch(value):
        return value
    raise argparse.ArgumentTypeError(
        f"{value!r} is not a bus address: tcp://HOST:PORT{' (PORT * for any)' if bind else ''} "
        f"or ipc://PATH")


def endpoint(value: str) -> str:
    """argparse type: a bus address to connect to (``tcp://HOST:PORT``, ``ipc://PATH``),
    checked at start, not when the first message is lost."""
    return _endpoint(value, bind=False)


def bind_endpoint(value: str) -> str:
    """argparse type: a bus address to listen on (``tcp://HOST:*`` for an ephemeral port)."""
    return _endpoint(value, bind=True)


def endpoint_or_none(value: str) -> str:
    """:func:`endpoint`, or ``none`` (the command goes without it)."""
    return value if value == "none" else endpoint(value)


def bind_endpoint_or_none(value: str) -> str:
    """:func:`bind_endpoint`, or ``none``."""
    return value if value == "none" else bind_endpoint(value)


LSL_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.-]{0,62}[A-Za-z0-9_.-]|[A-Za-z0-9]")


def lsl_name(value: str) -> str:
    """argparse type: an LSL stream name (1 to 64 letters, digits, ``_ . -`` or inner spaces):
    an empty or blank name would advertise a stream nobody can resolve by name."""
    if LSL_NAME_RE.fullmatch(value) is None:
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a stream name (1 to 64 letters, digits, _ . - or spaces inside)")
    return value


def baud(value: str) -> int:
    from ..tracker.driver import BAUD_CODES

    try:
        b = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if b not in BAUD_CODES:
        raise argparse.ArgumentTypeError(f"{b} is not one of {sorted(BAUD_CODES)}")
    return b
