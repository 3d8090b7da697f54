"""One subject of a batch: what it is made of (its files in the input folder), reading them as
one record, and the per-subject job a worker runs (read, compute, score, write into a staging
folder) with its outcome. The pool runner and the Dask cluster both run this job."""


from __future__ import annotations

import logging
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from mocaplab.shared.errors import DataFileError, MocapError, WorkbookError
from mocaplab.shared.names import case_clash, clash_reason
from mocaplab.shared.processes import keep_freed_memory

from ..analysis.pipeline import process_subject
from ..analysis.stats import SubjectStats, subject_stats
from ..config import LabConfig
from ..formats.books import write_kinematics_workbook
from ..formats.c3d import read_c3d_subject
from ..formats.names import (
    KINEMATICS_SUFFIX,
    PART_RE,
    RESULT_NAMES,
    kinematics_subject,
    kinematics_workbook,
    part_number,
)
from ..formats.reference import Reference, score_subject
from ..formats.results import write_csv_part
from ..formats.workbook import (
    SEED_NAME_RE,
    check_subject_id,
    read_seed_file,
    read_subject_workbook,
    sheet_names,
)
from ..records import SubjectRecord

log = logging.getLogger(__name__)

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
                                                    f"{clash_reason(trial.name, other)}; left out"))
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
