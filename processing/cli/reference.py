"""``mocaplab reference``: a reference population built from typical subjects' results, or
imported from a lab's normative data."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocaplab.shared.cli import (
    command_parser,
    lab_option,
    run_parsed,
)
from mocaplab.shared.errors import MocapError

from ..config import load_config


def reference_command(argv: list[str] | None = None) -> int:
    """Build a reference population from typical subjects' results, or import one."""
    p = command_parser("mocaplab reference", (
        "A reference population for gait scores (docs/scores.md). 'build RESULTS_DIR... --out "
        "REF' makes one from the batch results of typical subjects (their "
        "<subject>_kinematics.xlsx); 'import CSV --out REF' from a lab's normative data."))
    sub = p.add_subparsers(dest="action", required=True, metavar="build|import")
    b = sub.add_parser("build", help="from batch results of typical subjects", description=(
        "Build a reference from the batch results of typical subjects: per variable and side "
        "the mean and SD of their mean gait cycles, the spatio-temporal means, and each "
        "subject's leave-one-out scores."))
    b.add_argument("results", nargs="+", type=Path, metavar="RESULTS_DIR",
                   help="folders of batch results (their <subject>_kinematics.xlsx)")
    i = sub.add_parser("import", help="from normative data in CSV", description=(
        "Import a lab's normative data: rows of variable,side,percent,mean,sd,n."))
    i.add_argument("csv", type=Path, metavar="CSV",
                   help="rows of variable,side,percent,mean,sd,n (docs/scores.md)")
    for q in (b, i):
        q.add_argument("--out", required=True, type=Path, metavar="REF",
                       help="the reference file to write (JSON; never replaced)")
        q.add_argument("--trial-type", default="gait", metavar="TYPE",
                       help="the trial type scored (default: gait)")
        lab_option(q, "lab configuration, for its name and limits")

    def body(args: argparse.Namespace) -> int:
        from ..formats.names import kinematics_subject
        from ..formats.reference import build_reference, import_normative, write_reference

        config = load_config(args.config)
        if args.out.exists():
            raise MocapError(f"{args.out} exists; a reference is never replaced, choose another "
                             f"name")
        if args.action == "import":
            ref = import_normative(args.csv, lab=config.name, trial_type=args.trial_type)
            notes: list[str] = []
        else:
            books = []
            for folder in args.results:
                if not folder.is_dir():
                    raise MocapError(f"{folder} is not a folder of batch results")
                books += sorted(q for q in folder.iterdir() if kinematics_subject(q))
            ref, notes = build_reference(books, trial_type=args.trial_type, lab=config.name,
                                         max_mb=config.limits.max_workbook_mb)
        for note in notes:
            print(f"mocaplab reference: {note}", file=sys.stderr)
        write_reference(args.out, ref)
        print(f"{args.out}: reference of {len(ref.subjects) or 'imported'} subject(s), "
              f"{len(ref.curves)} curves, trial type {ref.trial_type}")
        return 0

    return run_parsed(p, argv, body)
