"""``mocaplab sample``: a cohort of synthetic subjects with known joint motion."""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from mocaplab.shared.cli import (
    command_parser,
    positive_int,
    run_parsed,
)
from mocaplab.shared.errors import ConfigError, MocapError


def _write_sample(args: tuple) -> str:
    from ..formats.books import write_subject_workbook
    from ..formats.seedfiles import write_seed_files
    from ..synthetic import make_subject

    sid, seed, out, kw, fmt = args
    subject = make_subject(sid, seed=seed, plates=fmt == "c3d", **kw)
    if fmt == "seed":
        write_seed_files(Path(out), subject.record)
    elif fmt == "c3d":
        from ..formats.c3d import write_c3d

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
        from ..synthetic import ACTIVITIES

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

    return run_parsed(p, argv, body)
