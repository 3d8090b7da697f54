"""The batch runner: a folder of subjects in, kinematics, statistics and plots out.

Subjects are processed one per worker process. A subject that fails is listed with its reason and
never stops the others; a worker that dies is replaced and only its subject is marked failed.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from mocaplab.shared.names import case_clash
from mocaplab.shared.processes import die_with_parent, keep_freed_memory

from ..analysis.pipeline import process_subject
from ..analysis.stats import SubjectStats, population, subject_stats
from ..config import LabConfig
from ..errors import DataFileError, MocapError, WorkbookError
from ..formats.books import write_kinematics_workbook
from ..formats.c3d import read_c3d_subject
from ..formats.names import (
    KINEMATICS_SUFFIX,
    KINETICS_CSV,
    PART_RE,
    POPULATION,
    RESULT_NAMES,
    RESULTS_CSV,
    kinematics_subject,
    kinematics_workbook,
    part_number,
)
from ..formats.reference import Reference, score_subject
from ..formats.results import KINETICS_CSV_HEADER, join_csv, write_csv_part, write_population
from ..formats.workbook import (
    SEED_NAME_RE,
    check_subject_id,
    read_seed_file,
    read_subject_workbook,
    sheet_names,
)
from ..records import SubjectRecord
from .reaper import Reaper

log = logging.getLogger(__name__)
REPORTS = "reports"          # OUT/reports/<subject>_report.html and .pdf, with --reference

WORKBOOK_SUFFIXES = (".xlsx", ".xlsm")
SEED_SUFFIXES = (".xls", ".xlsx", ".csv")
C3D_SUFFIX = ".c3d"


def c3d_files(folder: Path) -> list[Path]:
    """The C3D trials of a subject folder, by name (hidden and lock files passed over)."""
    try:
        return sorted(q for q in folder.iterdir() if q.suffix.lower() == C3D_SUFFIX
                      and not q.name.startswith((".", "~$")) and q.is_file())
    except OSError:
        return []


@dataclass(frozen=True)
class SubjectJob:
    """What one worker reads: a subject workbook, or the paper-style files of one subject."""

    label: str
    kind: str  # "workbook", "seed", "c3d" (a subject folder) or "invalid"
    paths: tuple[str, ...]
    reason: str = ""


@dataclass
class SubjectOutcome:
    label: str
    subject_id: str | None
    ok_trials: int = 0
    frames: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    stats: SubjectStats | None = None
    info: dict = field(default_factory=dict)
    workbook: str | None = None
    csv_part: str | None = None
    kinetics_part: str | None = None
    report_html: str | None = None      # with a reference: the subject's report (docs/report.md)
    report_pdf: str | None = None
    source: str = ""
    seconds: dict[str, float] = field(default_factory=dict)
    fatal: str | None = None

    @property
    def failed(self) -> bool:
        return self.fatal is not None or bool(self.failures)


def discover(in_dir: Path, *, max_mb: float = 500.0) -> list[SubjectJob]:
    """Find the subjects of a folder: subject workbooks (an ``.xlsx`` with a ``meta`` sheet), the
    paper's per-activity files (``gait001.xls``) grouped by subject, and subject folders of C3D
    trials (``<subject>/<trial>.c3d``, one level down, nothing deeper).
    Hidden files, Office lock files and result files are passed over. A workbook over the size
    limit (``max_mb``, checked before it is opened) becomes a job its worker refuses."""
    jobs: list[SubjectJob] = []
    seed: dict[str, list[str]] = {}
    parts: dict[str, list[Path]] = {}       # a subject workbook's continuations, S01.2.xlsx...
    for p in sorted(in_dir.iterdir()):
        name = p.name
        if name.startswith((".", "~$")):
            continue
        if p.is_dir():
            trials = c3d_files(p)
            if trials:                  # <subject>/<trial>.c3d; other folders are not subjects
                jobs.append(SubjectJob(name, "c3d", tuple(str(q) for q in trials)))
            continue
        if not p.is_file():
            continue
        if p.suffix.lower() == C3D_SUFFIX:
            jobs.append(SubjectJob(p.stem, "invalid", (str(p),),
                                   f"{p}: a C3D trial belongs in its subject's folder, "
                                   f"{in_dir}/<subject>/{name}"))
            continue
        part = PART_RE.fullmatch(p.stem)
        if kinematics_subject(p) is not None or name in RESULT_NAMES or \
                (part and part["base"].endswith(KINEMATICS_SUFFIX)):
            continue
        if part and p.suffix.lower() in WORKBOOK_SUFFIXES and \
                (in_dir / f"{part['base']}{p.suffix}").is_file():
            parts.setdefault(f"{part['base']}{p.suffix}", []).append(p)   # S01.2.xlsx: S01's
            continue
        suffix = p.suffix.lower()
        if suffix not in WORKBOOK_SUFFIXES + SEED_SUFFIXES:
            continue
        if suffix in WORKBOOK_SUFFIXES:
            try:
                names = sheet_names(p, max_mb=max_mb)
            except DataFileError:
                jobs.append(SubjectJob(p.stem, "workbook", (str(p),)))  # the worker reports why
                continue
            if "meta" in names or "subject" in names:
                jobs.append(SubjectJob(p.stem, "workbook", (str(p),)))
                continue
        m = SEED_NAME_RE.fullmatch(p.stem)
        if not m:
            jobs.append(SubjectJob(p.stem, "invalid", (str(p),),
                                   f"{p}: neither a subject workbook (no 'meta' sheet) nor a "
                                   f"per-activity file named <activity><subject> (e.g. gait001)"))
            continue
        seed.setdefault(m.group("subject"), []).append(str(p))
    jobs += [SubjectJob(sid, "seed", tuple(paths)) for sid, paths in sorted(seed.items())]
    books = {j.label for j in jobs if j.kind == "workbook"}
    for job in [j for j in jobs if j.kind == "c3d" and j.label in books]:
        # the recorder's --c3d copies beside the subject's workbook: one subject, read once, from
        # the workbook (exact float64 where a C3D holds float32)
        log.info("%s: C3D copies of the trials of %s.xlsx; the workbook is read",
                 Path(job.paths[0]).parent, job.label)
        jobs.remove(job)
    for i, job in enumerate(jobs):
        more = parts.get(Path(job.paths[0]).name) if job.kind == "workbook" else None
        if more:
            more.sort(key=part_number)
            jobs[i] = SubjectJob(job.label, job.kind, job.paths + tuple(str(q) for q in more))
    return jobs


def read_job(job: SubjectJob, config: LabConfig) -> SubjectRecord:
    """The subject record of a job; raises :class:`DataFileError`. A trial whose name (or trial
    type) differs only in case from an earlier one's is that trial's failure."""
    record = _read_job(job, config)
    kept: list = []
    for trial in record.trials:
        other = case_clash(trial.name, [t.name for t in kept])
        if other is None:
            kept.append(trial)
        else:
            record.trial_errors.append((trial.name, f"{record.sources[0]}: trial {trial.name!r} "
                                                    f"differs only in case from {other!r}; "
                                                    f"left out"))
    record.trials = kept
    return record


def _read_job(job: SubjectJob, config: LabConfig) -> SubjectRecord:
    limit = config.limits.max_workbook_mb
    if job.kind == "invalid":
        raise WorkbookError(job.reason)
    if job.kind == "c3d":
        return read_c3d_subject(Path(job.paths[0]).parent, list(job.paths), max_mb=limit)
    if job.kind == "workbook":
        record = read_subject_workbook(job.paths[0], max_mb=limit)
        for path in job.paths[1:]:          # the continuations of a long session, in order
            _merge_part(record, path, limit)
        return record
    sid = check_subject_id(job.label, where=job.paths[0])
    record = SubjectRecord(subject_id=sid, meta={"schema_version": 1, "source": "seed files"},
                           info={"id": sid}, sources=list(job.paths))
    for path in job.paths:
        try:
            _, trial = read_seed_file(path, max_mb=limit)
        except DataFileError as exc:
            record.trial_errors.append((Path(path).stem, str(exc)))
            continue
        if any(t.name == trial.name for t in record.trials):
            record.trial_errors.append((trial.name, f"{path}: a second file for activity "
                                                    f"{trial.name!r} of subject {sid}; ignored"))
            continue
        record.trials.append(trial)
    return record


def _merge_part(record: SubjectRecord, path: str, limit: float) -> None:
    """A continuation workbook's trials (and landmarks the first lacks) into ``record``; one
    that cannot be read, or that names another subject, is a failure of its own."""
    try:
        part = read_subject_workbook(path, max_mb=limit, allow_no_trials=True)
    except DataFileError as exc:
        record.trial_errors.append((Path(path).name, str(exc)))
        return
    if part.subject_id != record.subject_id:
        record.trial_errors.append((Path(path).name, f"{path}: a continuation of "
                                    f"{record.subject_id}'s workbook naming subject "
                                    f"{part.subject_id}; ignored"))
        return
    held = {t.name for t in record.trials} | {n for n, _ in record.trial_errors}
    for t in part.trials:
        if t.name in held:
            record.trial_errors.append((t.name, f"{path}: sheet {t.name!r}: a trial of that name "
                                                f"is in an earlier workbook of the subject; "
                                                f"ignored"))
        else:
            record.trials.append(t)
    record.trial_errors.extend(part.trial_errors)
    for name, mark in part.landmarks.items():
        record.landmarks.setdefault(name, mark)
    for key, value in part.meta.items():        # its trials' start times, segments, reasons
        record.meta.setdefault(key, value)
    record.sources.append(str(path))


def run_subject(job: SubjectJob, config: LabConfig, stage_dir: str, version: str,
                reference: Reference | None = None) -> SubjectOutcome:
    """Read, compute and write one subject into ``stage_dir``, scored against ``reference``
    when given (docs/scores.md). Never raises: every problem becomes the outcome."""
    keep_freed_memory()
    out = Path(stage_dir)
    out.mkdir(parents=True, exist_ok=True)
    outcome = SubjectOutcome(job.label, None)
    source = job.paths[0] if len(job.paths) == 1 else f"{len(job.paths)} files of subject " \
                                                       f"{job.label}"
    outcome.source = source
    try:
        t0 = time.perf_counter()
        record = read_job(job, config)
        outcome.subject_id = record.subject_id
        outcome.info = {"id": record.subject_id, **{k: v for k, v in record.info.items()
                                                    if k != "id"}}
        t1 = time.perf_counter()
        result = process_subject(record, config, path=source)
        if reference is not None:
            score_subject(result, reference, where=source)
        t2 = time.perf_counter()
        outcome.failures = result.failures
        outcome.warnings = result.warnings
        outcome.ok_trials = len(result.trials)
        outcome.frames = sum(len(tr.time_s) for tr in result.trials)
        if result.trials:
            workbook = out / kinematics_workbook(record.subject_id)
            write_kinematics_workbook(workbook, result, config, version)
            part = out / f"{record.subject_id}.csv"
            kin = write_csv_part(part, result)
            outcome.workbook, outcome.csv_part = str(workbook), str(part)
            outcome.kinetics_part = str(kin) if kin else None
            if reference is not None and result.scores:
                from .report import result_report

                try:
                    pages = result_report(workbook, result, config, version, reference, out,
                                          info=outcome.info)
                    outcome.report_html, outcome.report_pdf = (str(p) for p in pages)
                except MocapError as exc:        # the kinematics stand without the report
                    outcome.failures.append(("report", str(exc)))
            outcome.stats = subject_stats(result)
        t3 = time.perf_counter()
        outcome.seconds = {"read": t1 - t0, "compute": t2 - t1, "write": t3 - t2}
    except MocapError as exc:
        outcome.fatal = str(exc)
    except MemoryError:
        outcome.fatal = f"{source}: out of memory while processing this subject"
    except Exception as exc:  # one subject must never stop a batch; the traceback goes to the log
        outcome.fatal = f"{source}: internal error {type(exc).__name__}: {exc}"
        outcome.warnings.append(traceback.format_exc())
    return outcome


@dataclass
class BatchReport:
    outcomes: list[SubjectOutcome]
    out_dir: Path
    files: list[Path]
    seconds: float

    @property
    def failures(self) -> list[tuple[str, str, str]]:
        rows = []
        for o in self.outcomes:
            sid = o.subject_id or o.label
            if o.fatal:
                rows.append((sid, "", o.fatal))
            rows += [(sid, trial, msg) for trial, msg in o.failures]
        return rows

    @property
    def exit_status(self) -> int:
        return 1 if any(o.failed for o in self.outcomes) else 0


Task = tuple[SubjectJob, str]  # a job and the folder its worker writes into


def _pool_run(tasks: list[Task], config: LabConfig, version: str, workers: int,
              reference: Reference | None = None) -> Iterator[SubjectOutcome]:
    """Outcomes as they complete; a pool broken by a dying worker is rebuilt for what is left.
    Interrupted (Ctrl-C, SIGTERM, an error), the workers are killed at once rather than left to
    finish the subjects they hold; each dies with the batch too (:func:`_die_with_parent`)."""
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_die_with_parent)
    try:
        futures: dict[Future, Task] = {
            pool.submit(run_subject, job, config, stage, version, reference): (job, stage)
            for job, stage in tasks}
        remaining = set(futures)
        lost: list[Task] = []
        while remaining:
            done, remaining = wait(remaining, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    lost.append(futures[fut])
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown()
    # Every job in flight when the pool broke is retried alone, so the one that kills its
    # worker is identified and only that subject is lost.
    for job, stage in lost:
        yield _isolated(job, stage, config, version, reference)


def _isolated(job: SubjectJob, stage: str, config: LabConfig, version: str,
              reference: Reference | None = None) -> SubjectOutcome:
    pool = ProcessPoolExecutor(max_workers=1, initializer=_die_with_parent)
    try:
        return pool.submit(run_subject, job, config, stage, version, reference).result()
    except BrokenProcessPool:
        return SubjectOutcome(job.label, None, source=job.paths[0],
                              fatal=f"{job.paths[0]}: the worker process died while "
                                    f"processing this subject (out of memory or a crash)")
    except BaseException:
        _kill_pool(pool)
        raise
    finally:
        pool.shutdown()


def _die_with_parent() -> None:
    """A pool worker's start: on Linux, it is killed when the batch dies, even by SIGKILL
    (``PR_SET_PDEATHSIG``); Ctrl-C at the terminal is the batch's to handle, not the worker's."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()
    if die_with_parent(signal.SIGKILL) and os.getppid() != parent:   # died before it was set
        os._exit(1)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Kill a pool's workers and forget its work (``shutdown`` alone would wait for them)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        try:
            proc.kill()
        except (OSError, AttributeError):
            pass
    pool.shutdown(wait=False, cancel_futures=True)
    # The pool's manager thread is left to see its workers gone and close its pipes now: were it
    # still closing them when the interpreter exits, the exit's wake-up of that thread could
    # write to a pipe just closed ("Exception ignored ... Bad file descriptor" after Ctrl-C).
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(timeout=2.0)


def _settle(outcomes: list[SubjectOutcome], out: Path) -> None:
    """Move each subject's staged files into place. Where two inputs name the same subject, the
    file named after the id wins, else the first by path; the other is a failure."""
    owner: dict[str, SubjectOutcome] = {}
    ranked = sorted(outcomes, key=lambda o: (Path(o.source).stem != o.subject_id, o.source))
    for o in ranked:
        if o.subject_id is None or o.fatal:
            continue
        first = owner.setdefault(o.subject_id, o)
        if first is not o:
            o.fatal = (f"{o.source}: subject id {o.subject_id!r} is also the subject of "
                       f"{first.source}; each subject must come from one input (this one is "
                       f"left out)")
            o.stats, o.info = None, {}
            for f in (o.workbook, o.csv_part, o.kinetics_part, o.report_html, o.report_pdf):
                if f:
                    Path(f).unlink(missing_ok=True)
            o.workbook = o.csv_part = o.kinetics_part = o.report_html = o.report_pdf = None
        elif o.workbook:
            target = out / Path(o.workbook).name
            os.replace(o.workbook, target)
            o.workbook = str(target)
            for attr in ("report_html", "report_pdf"):
                staged = getattr(o, attr)
                if staged:
                    (out / REPORTS).mkdir(exist_ok=True)
                    target = out / REPORTS / Path(staged).name
                    os.replace(staged, target)
                    setattr(o, attr, str(target))


def run_batch(in_dir: str | Path, out_dir: str | Path, config: LabConfig, *, jobs: int = 1,
              version: str = "", plots: bool = True,
              progress: Callable[[SubjectOutcome, int, int], None] | None = None,
              scheduler: str | None = None, reference: Reference | None = None) -> BatchReport:
    """Every subject of ``in_dir`` into ``out_dir``, as ``mocaplab batch`` does it.

    Parameters
    ----------
    in_dir : str or Path
        Subject workbooks, the paper's per-activity files, or subject folders of C3D trials.
    out_dir : str or Path
        Where each subject's kinematics workbook, ``population.xlsx``, ``results.csv`` and the
        plots go.
    config : LabConfig
        The lab.
    jobs : int
        Worker processes (1: in this process).
    version : str
        The mocaplab version the result workbooks name.
    plots : bool
        Draw the population plots.
    progress : callable, optional
        Called with each subject's outcome, the subjects done and their total.
    scheduler : str, optional
        Dask distributed instead of a process pool: ``local`` (a local cluster of ``jobs``
        workers) or ``tcp://HOST:PORT`` (docs/cluster.md).
    reference : Reference, optional
        A reference population: every subject is scored against it (docs/scores.md).

    Returns
    -------
    BatchReport
        Each subject's outcome (one that failed says why; it never stops the others), and
        where the results are.

    Raises
    ------
    WorkbookError
        When ``in_dir`` is not a folder or holds no subject.
    SchedulerLost
        When the cluster's scheduler goes away (the subjects finished until then are settled
        into ``out_dir``).
    """
    t0 = time.perf_counter()
    src, out = Path(in_dir), Path(out_dir)
    if not src.is_dir():
        raise WorkbookError("input folder does not exist or is not a folder", path=str(src))
    out.mkdir(parents=True, exist_ok=True)
    found = discover(src, max_mb=config.limits.max_workbook_mb)
    if not found:
        raise WorkbookError("no subject workbooks (.xlsx with a 'meta' sheet), per-activity "
                            "files (.xls, .xlsx, .csv) or subject folders of C3D trials in this "
                            "folder", path=str(src))
    staging = out / ".staging"
    shutil.rmtree(staging, ignore_errors=True)
    # A batch of several processes is watched by a reaper: killed, even by SIGKILL, it leaves
    # no process and no staging folder (one process alone leaves its staging folder to the next
    # batch into OUT_DIR, which removes it first).
    reaper = Reaper() if scheduler is not None or (jobs > 1 and len(found) > 1) else None
    if reaper is not None:
        reaper.path(staging)
    try:
        report, stats, pop, outcomes = _run_tasks(found, staging, out, config, version, jobs,
                                                  progress, scheduler, reaper, reference)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if reaper is not None:
            reaper.done()
    report.files = [out / POPULATION, out / RESULTS_CSV]
    if (out / KINETICS_CSV).exists():
        report.files.append(out / KINETICS_CSV)
    report.files += [Path(o.workbook) for o in outcomes if o.workbook]
    report.files += [Path(f) for o in outcomes for f in (o.report_html, o.report_pdf) if f]
    if plots and stats:
        from .plots import plot_population

        report.files += plot_population(pop, out / "plots")
    report.seconds = time.perf_counter() - t0
    return report


def _run_tasks(found: list[SubjectJob], staging: Path, out: Path, config: LabConfig,
               version: str, jobs: int, progress, scheduler: str | None,
               reaper: Reaper | None, reference: Reference | None = None):
    """The subjects processed and settled into ``out``, ``population.xlsx`` and
    ``results.csv`` written: ``(report, stats, population, outcomes)``."""
    tasks = [(job, str(staging / str(i))) for i, job in enumerate(found)]
    outcomes: list[SubjectOutcome] = []
    client = cluster = None
    if scheduler is not None:
        from .cluster import cluster_run, open_client

        client, cluster = open_client(scheduler, jobs, out / "dask.log", reaper)
        stream: Iterator[SubjectOutcome] = cluster_run(tasks, config, version, client, scheduler,
                                                       reference)
    elif jobs <= 1 or len(found) == 1:
        stream = (run_subject(j, config, st, version, reference) for j, st in tasks)
    else:
        stream = _pool_run(tasks, config, version, min(jobs, len(found)), reference)
    try:
        for outcome in stream:
            outcomes.append(outcome)
            for w in outcome.warnings:
                log.warning("%s: %s", outcome.subject_id or outcome.label, w)
            if progress:
                progress(outcome, len(outcomes), len(found))
    except MocapError as exc:     # the scheduler is gone: keep what is finished
        _settle(outcomes, out)
        kept = sum(1 for o in outcomes if o.workbook)
        raise type(exc)(f"{exc}; {len(outcomes)} of {len(found)} subjects finished, the "
                        f"kinematics of {kept} kept in {out}, no population statistics "
                        f"written") from None
    finally:
        if client is not None:
            from .cluster import close_client

            close_client(client, cluster)
    _settle(outcomes, out)
    outcomes.sort(key=lambda o: (o.subject_id or o.label, o.source))
    report = BatchReport(outcomes, out, [], 0.0)
    stats = [o.stats for o in outcomes if o.stats is not None]
    pop = population(stats)
    write_population(out / POPULATION, pop, report.failures,
                     [o.info for o in outcomes if o.info], config, version)
    join_csv(out / RESULTS_CSV, [Path(o.csv_part) for o in outcomes if o.csv_part])
    kinetic = [Path(o.kinetics_part) for o in outcomes if o.kinetics_part]
    if kinetic:
        join_csv(out / KINETICS_CSV, kinetic, KINETICS_CSV_HEADER)
    return report, stats, pop, outcomes
