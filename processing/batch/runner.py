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
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from mocaplab.shared.errors import MocapError, WorkbookError, one_line
from mocaplab.shared.processes import die_with_parent

from ..analysis.stats import population
from ..config import LabConfig
from ..formats.names import (
    KINETICS_CSV,
    POPULATION,
    RESULTS_CSV,
)
from ..formats.reference import Reference
from ..formats.results import KINETICS_CSV_HEADER, join_csv, write_population
from .reaper import Reaper
from .subject import SubjectJob, SubjectOutcome, discover, run_subject

log = logging.getLogger(__name__)
REPORTS = "reports"          # OUT/reports/<subject>_report.html and .pdf, with --reference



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
            sid = one_line(o.subject_id or o.label)    # a folder's name may hold a line break
            if o.fatal:
                rows.append((sid, "", one_line(o.fatal)))
            rows += [(sid, one_line(trial), one_line(msg)) for trial, msg in o.failures]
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
    # On a loaded machine neither 2 s nor 10 s were always enough (each seen once in the
    # suite), so its wake-up is taken off the exit's list whatever the thread's state (CPython
    # 3.11 checks the pipe is open, then writes, without a lock between the two): a killed
    # pool's thread needs no wake-up, its workers' ends wake it
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        import concurrent.futures.process as futures_process

        getattr(futures_process, "_threads_wakeups", {}).pop(manager, None)
        manager.join(timeout=10.0)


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


def input_folder(in_dir: str | Path) -> Path:
    """``in_dir`` as a path, refused (:class:`WorkbookError`) unless it is a folder: checked
    before anything is made or drawn."""
    src = Path(in_dir)
    if not src.is_dir():
        raise WorkbookError("input folder does not exist or is not a folder", path=str(src))
    return src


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
    src, out = input_folder(in_dir), Path(out_dir)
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
