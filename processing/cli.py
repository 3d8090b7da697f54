"""Command-line entry points of the processing layer: ``batch``, ``sample`` and ``lab``.

Each is ``main(argv) -> int``: 0 success, 1 when some subjects failed (the others are written in
full), 2 for bad usage or configuration.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from mocaplab.shared.cli import (
    OneLineFormatter,
    command_parser,
    parse_or_status,
    positive_int,
    run_command,
)
from mocaplab.shared.errors import ConfigError, MocapError
from mocaplab.shared.processes import sigterm_interrupts
from mocaplab.shared.version import __version__

from .config import CONVENTIONS, check_convention, default_config_text, load_config

TABLE_ALL_SUBJECTS = 40  # above this many subjects the final table lists only the failures


def _run(parser: argparse.ArgumentParser, argv: list[str] | None, body) -> int:
    args = parse_or_status(parser, argv)
    if isinstance(args, int):
        return args
    return run_command(parser.prog, lambda: body(args))


def batch_command(argv: list[str] | None = None) -> int:
    """Run the paper's batch kinematics over a folder of subjects."""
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
    p.add_argument("--config", type=Path, metavar="LAB.toml",
                   help="lab configuration (default: the paper's lab; see 'mocaplab lab')")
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

    def body(args: argparse.Namespace) -> int:
        from .batch.runner import run_batch

        if args.reference is not None:
            from .formats.reference import read_reference

            args.reference_data = read_reference(args.reference)
        if args.scheduler is not None:
            from .batch.cluster import check_scheduler

            check_scheduler(args.scheduler)

        config = load_config(args.config)
        if args.convention:
            config = config.with_convention(check_convention(args.convention, "--convention"))
        args.out.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(args.out / "batch.log", mode="w", encoding="utf-8")
        handler.setFormatter(OneLineFormatter("%(asctime)s %(levelname)s %(message)s"))
        logger = logging.getLogger("mocaplab.processing")
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.info("lab %s from %s, convention %s, jobs %d", config.name, config.source,
                    config.convention, args.jobs)
        try:
            with sigterm_interrupts():
                return _batch(args, config, run_batch)
        finally:
            logger.removeHandler(handler)
            handler.close()

    return _run(p, argv, body)


def _batch(args: argparse.Namespace, config, run_batch) -> int:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.table import Table

    console = Console(stderr=True, quiet=args.quiet)
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("subjects"), TimeElapsedColumn(), TextColumn("left"),
                        TimeRemainingColumn(), console=console, transient=False)
    with progress:
        task = progress.add_task("batch", total=None)

        def tick(outcome, done: int, total: int) -> None:
            mark = "failed" if outcome.failed else "ok"
            progress.update(task, total=total, completed=done,
                            description=f"{outcome.subject_id or outcome.label} {mark}")

        report = run_batch(args.in_dir, args.out, config, jobs=args.jobs, version=__version__,
                           reference=getattr(args, "reference_data", None),
                           plots=not args.no_plots, progress=tick, scheduler=args.scheduler)
    ok = [o for o in report.outcomes if not o.failed]
    frames = sum(o.frames for o in report.outcomes)
    if len(report.outcomes) <= TABLE_ALL_SUBJECTS:
        table = Table(title="subjects")
        for col in ("subject", "trials done", "trials failed", "frames", "status"):
            table.add_column(col, overflow="fold")
        for o in report.outcomes:
            table.add_row(o.subject_id or o.label, str(o.ok_trials), str(len(o.failures)),
                          str(o.frames), "failed" if o.fatal else "partly failed" if o.failures
                          else "ok")
        console.print(table)
    failures = report.failures
    if failures:
        table = Table(title="failures")
        for col in ("subject", "trial", "error"):
            table.add_column(col, overflow="fold")
        for row in failures:
            table.add_row(*row)
        console.print(table)
    console.print(f"{len(report.outcomes)} subject(s): {len(ok)} succeeded, "
                  f"{len(report.outcomes) - len(ok)} with failures; {frames} frames in "
                  f"{report.seconds:.1f} s")
    print(f"results: {report.out_dir.resolve()}")
    print(f"  population statistics: {(report.out_dir / 'population.xlsx').resolve()}")
    print(f"  tidy table: {(report.out_dir / 'results.csv').resolve()}")
    if not args.no_plots:
        print(f"  plots: {(report.out_dir / 'plots').resolve()}")
    return report.exit_status


def _write_sample(args: tuple) -> str:
    from .formats.books import write_subject_workbook
    from .formats.seedfiles import write_seed_files
    from .synthetic import make_subject

    sid, seed, out, kw, fmt = args
    subject = make_subject(sid, seed=seed, plates=fmt == "c3d", **kw)
    if fmt == "seed":
        write_seed_files(Path(out), subject.record)
    elif fmt == "c3d":
        from .formats.c3d import write_c3d

        folder = Path(out) / sid
        folder.mkdir()
        for trial in subject.record.trials:
            write_c3d(folder / f"{trial.name}.c3d", trial, rate_hz=subject.record.meta["rate_hz"],
                      info=subject.record.info)
    else:
        write_subject_workbook(Path(out) / f"{sid}.xlsx", subject.record)
    return sid


SUBJECT_FILES = (".xlsx", ".xls", ".csv", ".c3d")


def _check_fresh(out: Path) -> None:
    """Refuse a folder that already holds subject files (a recordings folder, an earlier
    cohort): ``sample`` never writes over a file it did not make in this run."""
    if not out.exists():
        return
    if not out.is_dir():
        raise MocapError(f"{out} is not a folder")
    held = sorted(p.name for p in out.iterdir()
                  if p.suffix.lower() in SUBJECT_FILES or (p.is_dir() and any(
                      q.suffix.lower() == ".c3d" for q in p.iterdir())))
    if held:
        more = f" and {len(held) - 3} more" if len(held) > 3 else ""
        raise MocapError(f"{out} already holds subject files ({', '.join(held[:3])}{more}); "
                         f"sample writes only into a folder without any: choose another")


def sample_command(argv: list[str] | None = None) -> int:
    """Generate a cohort of synthetic subjects with known joint motion."""
    p = command_parser("mocaplab sample", (
        "Write synthetic subject workbooks (a static trial and squat, stairs and gait trials with "
        "marker noise and occlusion gaps) for trying the batch stage without a lab."))
    p.add_argument("out_dir", metavar="OUT_DIR", type=Path,
                   help="where the subjects are written (a folder that holds none yet)")
    p.add_argument("--subjects", type=positive_int, default=10, metavar="N",
                   help="how many subjects")
    p.add_argument("--seed", type=int, default=1, help="random seed (the cohort is repeatable)")
    p.add_argument("--duration", type=float, default=8.0, metavar="S", help="seconds per trial")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="the capture's frame rate")
    p.add_argument("--repetitions", type=positive_int, default=1, metavar="N",
                   help="trials per activity")
    p.add_argument("--activities", default="squat,stairs,gait",
                   help="comma-separated: squat, stairs, gait")
    p.add_argument("--noise", type=float, default=0.3, metavar="MM", help="marker noise SD")
    p.add_argument("--no-gaps", action="store_true", help="no occlusions or error points")
    p.add_argument("--format", choices=("workbook", "seed", "c3d"), default="workbook",
                   help="subject workbooks, the paper's per-activity CSV files, or a folder of "
                        "C3D trials per subject whose gait trials walk over two force plates")
    p.add_argument("--jobs", type=positive_int, default=os.cpu_count() or 1, metavar="N",
                   help="processes writing subjects at once (default: the cores)")

    def body(args: argparse.Namespace) -> int:
        from .synthetic import ACTIVITIES

        acts = tuple(a.strip() for a in args.activities.split(",") if a.strip())
        bad = [a for a in acts if a not in ACTIVITIES]
        if bad or not acts:
            raise ConfigError(f"--activities: {', '.join(bad) or '(none)'} not among "
                              f"{', '.join(ACTIVITIES)}")
        if not (args.duration > 0 and args.rate > 0 and args.noise >= 0):
            raise ConfigError("--duration and --rate must be positive, --noise not negative")
        _check_fresh(args.out_dir)
        args.out_dir.mkdir(parents=True, exist_ok=True)
        kw = dict(activities=acts, repetitions=args.repetitions, duration_s=args.duration,
                  rate_hz=args.rate, noise_mm=args.noise, gaps=not args.no_gaps)
        prefix = "" if args.format == "seed" else "S"
        tasks = [(f"{prefix}{i + 1:03d}", args.seed * 100003 + i, str(args.out_dir), kw, args.format)
                 for i in range(args.subjects)]
        if args.jobs > 1 and len(tasks) > 1:
            with ProcessPoolExecutor(max_workers=min(args.jobs, len(tasks))) as pool:
                list(pool.map(_write_sample, tasks))
        else:
            for t in tasks:
                _write_sample(t)
        print(f"{len(tasks)} synthetic subject(s) in {args.out_dir.resolve()}")
        return 0

    return _run(p, argv, body)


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
        q.add_argument("--config", type=Path, metavar="LAB.toml",
                       help="lab configuration, for its name and limits")

    def body(args: argparse.Namespace) -> int:
        from .formats.names import kinematics_subject
        from .formats.reference import build_reference, import_normative, write_reference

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

    return _run(p, argv, body)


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
    p.add_argument("--config", type=Path, metavar="LAB.toml",
                   help="lab configuration, for its limits (default: the paper's lab)")

    def body(args: argparse.Namespace) -> int:
        from .batch.report import report
        from .formats.reference import read_reference

        config = load_config(args.config)
        ref = read_reference(args.reference)
        for path in report(args.workbook, ref, args.out, max_mb=config.limits.max_workbook_mb):
            print(path)
        return 0

    return _run(p, argv, body)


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

    return _run(p, argv, body)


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
    p.add_argument("--config", type=Path, metavar="LAB.toml",
                   help="lab configuration, for its limits and its [kinetics] (default: the "
                        "paper's lab)")
    p.add_argument("--replace", action="store_true",
                   help="replace files of the same names in OUT_DIR (without it, such a file is "
                        "left as it is and its trial reported)")

    def body(args: argparse.Namespace) -> int:
        from .formats.export import FORMATS, export_file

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

    return _run(p, argv, body)
