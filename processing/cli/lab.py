"""``mocaplab lab``: the default lab configuration printed, or a lab file checked."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocaplab.shared.cli import (
    command_parser,
    run_parsed,
)

from ..config import default_config_text, load_config


def lab_command(argv: list[str] | None = None) -> int:
    """Print the default lab configuration, or check a lab file."""
    p = command_parser("mocaplab lab", (
        "Without arguments, print the default lab configuration (the paper's lab) as TOML to "
        "start another lab's file from. With --check FILE, validate a lab file."))
    p.add_argument("--check", type=Path, metavar="LAB.toml",
                   help="validate this lab file instead of printing the default lab")

    def body(args: argparse.Namespace) -> int:
        if args.check is None:
            sys.stdout.write(default_config_text())
            return 0
        cfg = load_config(args.check)
        print(f"{args.check}: lab {cfg.name!r}: {len(cfg.bodies)} bodies, "
              f"{len(cfg.virtual_markers)} virtual markers, {len(cfg.joints)} joints, "
              f"convention {cfg.convention}")
        return 0

    return run_parsed(p, argv, body)
