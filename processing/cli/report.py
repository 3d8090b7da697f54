"""``mocaplab report``: a subject's clinical gait report against a reference population."""

from __future__ import annotations

import argparse
from pathlib import Path

from mocaplab.shared.cli import (
    command_parser,
    lab_option,
    run_parsed,
)

from ..config import load_config


def report_command(argv: list[str] | None = None) -> int:
    """Write a subject's clinical gait report against a reference population."""
    p = command_parser("mocaplab report", (
        "The gait report of a subject's kinematics workbook against a reference population: "
        "OUT_DIR/<subject>_report.html (self-contained, opens offline) and "
        "OUT_DIR/<subject>_report.pdf (docs/report.md)."))
    p.add_argument("workbook", metavar="SUBJECT_KINEMATICS.xlsx", type=Path,
                   help="a kinematics workbook written by mocaplab batch (<subject>_kinematics.xlsx)")
    p.add_argument("--reference", required=True, type=Path, metavar="REF",
                   help="the reference population (mocaplab reference build)")
    p.add_argument("--out", required=True, type=Path, metavar="OUT_DIR",
                   help="folder for the report (created if needed)")
    lab_option(p, "lab configuration, for its limits (default: the paper's lab)")

    def body(args: argparse.Namespace) -> int:
        from ..batch.report import report
        from ..formats.reference import read_reference

        config = load_config(args.config)
        ref = read_reference(args.reference)
        for path in report(args.workbook, ref, args.out, max_mb=config.limits.max_workbook_mb):
            print(path)
        return 0

    return run_parsed(p, argv, body)
