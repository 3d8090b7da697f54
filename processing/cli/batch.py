"""``mocaplab batch``: the paper's batch kinematics over a folder of subjects, with a
progress bar and the table of what each subject gave."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mocaplab.shared.cli import OneLineFormatter, command_parser, lab_option, positive_int, run_parsed
from mocaplab.shared.errors import ConfigError
from mocaplab.shared.processes import sigterm_interrupts
from mocaplab.shared.version import __version__

from ..config import CONVENTIONS, LabConfig, check_convention, load_config
from ..formats.names import KINEMATICS_SUFFIX

TABLE_ALL_SUBJECTS = 40  # above this many subjects the final table lists only the failures


def batch_command(argv: list[str] | None = None) -> int:
    """Run the paper's batch kinematics over a folder of subjects."""
    return run_parsed(_parser(), argv, _body)


def _parser() -> argparse.ArgumentParser:
    p = command_parser("mocaplab batch", (
        "Joint kinematics and population statistics for every subject of IN_DIR: subject "
        "workbooks (<id>.xlsx and its continuations <id>.2.xlsx...), the paper's per-activity "
        "files (gait001.xls, .xlsx, .csv) and subject folders of C3D trials "
        "(IN_DIR/<subject>/<trial>.c3d). Writes OUT_DIR/<subject>_kinematics.xlsx, "
        "population.xlsx, results.csv and plots/."))
    p.add_argument("in_dir", metavar="IN_DIR", type=Path,
                   help="the folder of subjects: subject workbooks (<id>.xlsx, continued in "
                        "<id>.2.xlsx...), the paper's per-activity files (gait001.xls, .xlsx or "
                        ".csv) and subject folders of C3D trials (IN_DIR/<subject>/<trial>.c3d), "
                        "side by side")
    p.add_argument("--out", required=True, type=Path, metavar="OUT_DIR",
                   help="folder for the results (created if needed)")
    lab_option(p)
    p.add_argument("--convention", metavar="NAME",
                   help=f"angle convention, overriding the lab file: {', '.join(CONVENTIONS)}")
    p.add_argument("--jobs", type=positive_int, default=os.cpu_count() or 1, metavar="N",
                   help="worker processes, one subject each (default: all cores)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    p.add_argument("--scheduler", metavar="local|tcp://HOST:PORT",
                   help="run on Dask distributed: 'local' starts a cluster of --jobs workers on "
                        "this machine, tcp://HOST:PORT uses a running scheduler (needs "
                        "mocaplab[cluster]; docs/cluster.md)")
    p.add_argument("--reference", type=Path, metavar="REF",
                   help="a reference population ('mocaplab reference build'): score every "
                        "subject's gait against it (a scores sheet; docs/scores.md)")
    return p


def _body(args: argparse.Namespace) -> int:
    from ..batch.runner import input_folder, run_batch

    reference = None
    if args.reference is not None:
        from ..formats.reference import read_reference

        reference = read_reference(args.reference)
    if args.scheduler is not None:
        from ..batch.cluster import check_scheduler

        check_scheduler(args.scheduler)
    config = load_config(args.config)
    if reference is not None:
        _check_scorable(config, reference.trial_type, args.reference)
    if args.convention:
        config = config.with_convention(check_convention(args.convention, "--convention"))
    input_folder(args.in_dir)          # a missing folder makes no OUT_DIR and draws no bar
    args.out.mkdir(parents=True, exist_ok=True)
    with _batch_log(args.out, config, args.jobs), sigterm_interrupts():
        console, progress, tick = _progress(args.quiet)
        with progress:
            report = run_batch(args.in_dir, args.out, config, jobs=args.jobs, version=__version__,
                               reference=reference, plots=not args.no_plots, progress=tick,
                               scheduler=args.scheduler)
        _summary(console, report, plots=not args.no_plots)
        return report.exit_status


def _check_scorable(config: LabConfig, trial_type: str, where: Path) -> None:
    """Refuse ``--reference`` at once, naming the section, when the lab finds no cycle of the
    reference's trial type (every subject would fail 'no complete gait cycle to score')."""
    g = config.gait
    if g is None:
        raise ConfigError(f"--reference {where}: lab {config.name!r} has no [gait] section, so "
                          f"no {trial_type} cycle would be found to score; add one (docs/gait.md)")
    if not g.analyses(trial_type):
        raise ConfigError(f"--reference {where}: its trial type {trial_type!r} is not among the "
                          f"lab's gait.trial_types {list(g.trial_types)}")


@contextmanager
def _batch_log(out: Path, config: LabConfig, jobs: int) -> Iterator[None]:
    """The processing layer's log into ``OUT/batch.log`` while the batch runs."""
    handler = logging.FileHandler(out / "batch.log", mode="w", encoding="utf-8")
    handler.setFormatter(OneLineFormatter("%(asctime)s %(levelname)s %(message)s"))
    logger = logging.getLogger("mocaplab.processing")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.info("lab %s from %s, convention %s, jobs %d", config.name, config.source,
                config.convention, jobs)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        handler.close()


def _progress(quiet: bool):
    """The console, a progress bar over the subjects, and the runner's callback that moves it."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True, quiet=quiet)
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("subjects"), TimeElapsedColumn(), TextColumn("left"),
                        TimeRemainingColumn(), console=console, transient=False)
    task = progress.add_task("batch", total=None)

    def tick(outcome, done: int, total: int) -> None:
        mark = "failed" if outcome.failed else "ok"
        progress.update(task, total=total, completed=done,
                        description=f"{outcome.subject_id or outcome.label} {mark}")

    return console, progress, tick


RESULT_FILES = (("population statistics", "population.xlsx"), ("tidy table", "results.csv"),
                ("kinetics table", "kinetics.csv"), ("plots", "plots"),
                ("gait reports", "reports"), ("log", "batch.log"), ("Dask's log", "dask.log"))


def _summary(console, report, *, plots: bool) -> None:
    """The subjects' table (up to :data:`TABLE_ALL_SUBJECTS` of them), the failures' table, the
    totals, and where the results are."""
    from rich.table import Table

    ok = [o for o in report.outcomes if not o.failed]
    if len(report.outcomes) <= TABLE_ALL_SUBJECTS:
        table = Table(title="subjects")
        for col in ("subject", "trials done", "trials failed", "frames", "status"):
            table.add_column(col, overflow="fold")
        for o in report.outcomes:
            table.add_row(o.subject_id or o.label, str(o.ok_trials), str(len(o.failures)),
                          str(o.frames), "failed" if o.fatal else "partly failed" if o.failures
                          else "ok")
        console.print(table)
    if report.failures and console.quiet:        # --quiet: no tables, each failure a line
        for subject, trial, error in report.failures:
            where = f"{subject}, {trial}" if trial else subject
            print(f"mocaplab batch: failed: {where}: {error}", file=sys.stderr)
    elif report.failures:
        table = Table(title="failures")
        for col in ("subject", "trial", "error"):
            table.add_column(col, overflow="fold")
        for row in report.failures:
            table.add_row(*row)
        console.print(table)
    frames = sum(o.frames for o in report.outcomes)
    console.print(f"{len(report.outcomes)} subject(s): {len(ok)} succeeded, "
                  f"{len(report.outcomes) - len(ok)} with failures; {frames} frames in "
                  f"{report.seconds:.1f} s")
    out = report.out_dir.resolve()
    print(f"results: {out}")
    books = len(list(out.glob(f"*{KINEMATICS_SUFFIX}.xlsx")))
    if books:
        print(f"  subjects' kinematics: {books} workbook(s) <subject>{KINEMATICS_SUFFIX}.xlsx "
              f"in {out}")
    for what, name in RESULT_FILES:          # what this batch wrote, and only that
        if (out / name).exists() and (plots or name != "plots"):
            print(f"  {what}: {out / name}")
