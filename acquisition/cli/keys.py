"""``mocaplab keys DIR``: CURVE key pairs for a bus and control socket off loopback."""

from __future__ import annotations

import sys
from pathlib import Path

from mocaplab.shared.cli import command_parser, fail, parse_or_status
from mocaplab.shared.errors import MocapError


def keys_command(argv: list[str] | None = None) -> int:
    """Make and manage the CURVE keys of the frame bus and the control socket."""
    p = command_parser("mocaplab keys", (
        "Without options: write a server and a client CURVE key pair (server.key, "
        "server.key_secret, client.key, client.key_secret) into DIR and admit the client "
        "(DIR/authorized/client.key). A daemon started with --keys DIR admits exactly the "
        "clients in DIR/authorized; every other key is refused. Secret files are readable by "
        "their owner only; hand each client its own NAME.key_secret and server.key."))
    p.add_argument("folder", type=Path, metavar="DIR",
                   help="the keys folder (made with a server and a client key pair if new)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--add-client", metavar="NAME", help="a new client key pair, admitted")
    group.add_argument("--revoke", metavar="NAME",
                       help="stop admitting a client (a running daemon notices within a second)")
    group.add_argument("--list", action="store_true", help="the clients admitted")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    from ..bus.security import add_client, admitted_clients, make_keys, revoke_client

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
