"""``mocaplab export``: a workbook's or a C3D's trials as C3D, TRC or MOT files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocaplab.shared.cli import (
    command_parser,
    lab_option,
    run_parsed,
)
from mocaplab.shared.errors import ConfigError

from ..config import load_config


def export_command(argv: list[str] | None = None) -> int:
    """Write a workbook's or a C3D's trials as C3D, TRC or MOT files."""
    p = command_parser("mocaplab export", (
        "Export the trials of FILE for other tools: a subject workbook to C3D (markers, subject "
        "information, events) and OpenSim TRC; a kinematics workbook (<subject>_kinematics.xlsx) "
        "to OpenSim MOT and to C3D angle points; a C3D trial (<subject>/<trial>.c3d) to TRC, "
        "and its force plates to OpenSim's external loads (MOT, with its ExternalLoads XML). "
        "Each trial becomes OUT_DIR/<subject>_<trial>.<format>."))
    p.add_argument("file", metavar="FILE", type=Path,
                   help="a subject workbook, a kinematics workbook (<subject>_kinematics.xlsx) or a "
                        "C3D trial (<subject>/<trial>.c3d)")
    p.add_argument("--to", action="append", required=True, metavar="FORMAT",
                   help="c3d, trc or mot; repeat it, or separate with commas, for several")
    p.add_argument("--out", required=True, type=Path, metavar="OUT_DIR",
                   help="folder for the files (created if needed)")
    lab_option(p, "lab configuration, for its limits and its [kinetics] (default: the paper's lab)")
    p.add_argument("--replace", action="store_true",
                   help="replace files of the same names in OUT_DIR (without it, such a file is "
                        "left as it is and its trial reported)")

    def body(args: argparse.Namespace) -> int:
        from ..formats.export import FORMATS, export_file

        kinds = []
        for item in args.to:
            for k in (s.strip().lower() for s in item.split(",")):
                if k not in FORMATS:
                    raise ConfigError(f"--to {k!r}: the formats are {', '.join(FORMATS)}")
                if k not in kinds:
                    kinds.append(k)
        config = load_config(args.config)
        done = export_file(args.file, kinds, args.out, max_mb=config.limits.max_workbook_mb,
                           replace=args.replace, config=config)
        for f in done.files:
            print(f)
        counts: dict[str, int] = {}
        for note in done.notes:            # the same note of every trial, said once
            counts[note] = counts.get(note, 0) + 1
        for note, n in counts.items():
            print(f"note: {note}" + (f" ({n} files)" if n > 1 else ""), file=sys.stderr)
        for failure in done.failures:
            print(f"mocaplab export: {failure}", file=sys.stderr)
        return 1 if done.failures else 0

    return run_parsed(p, argv, body)
