"""The subject and kinematics workbooks: written whole (the batch, the sample data) or one trial
at a time (the recorder), their sheets of numbers made by :mod:`.xlsxpatch`, so a value read back
is exactly the float64 written, whichever way the workbook was made.

One trial is added at a cost that does not grow with the trials already there (the recorder's
save):

- The subject workbook gets the trial's sheet and a new ``meta`` sheet; every other sheet is
  copied as it is, compressed (:mod:`.xlsxpatch`). Only ``meta`` is read.
- The kinematics workbook gets the trial's sheet, and its small per-trial tables (``summary``,
  ``quality``, ``fills``, ``warnings``) get the trial's rows; ``anthropometry`` is computed once,
  from the lab's static trial (or, until there is one, the first trial), as ``mocaplab batch``
  chooses it. A trial's kinematics do not depend on the other trials, so the sheets are those the
  batch writes for the same workbook.
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mocaplab.shared.errors import WorkbookError
from mocaplab.shared.names import SUBJECT_SHEETS, TRIAL_NAME_RULE, case_clash, is_trial_name

from ..analysis.pipeline import CURVE_POINTS, SubjectResult, TrialResult, trial_summary
from ..config import COMPONENTS, LabConfig
from ..records import SubjectRecord, Trial
from .loads import plate_header, plate_meta, plate_table
from .names import part_number, part_path, parts_of
from .results import settings_rows, trial_columns, trial_matrix, trial_settings_rows
from .workbook import SCHEMA_VERSION, XYZ, key_values, read_sheet_rows, sheet_names
from .xlsxpatch import MAX_ROWS, numeric_sheet_xml, rows_sheet_xml, set_sheets, text_sheet, write_workbook

BYTES_PER_CELL = 48   # at most, a number cell as written: <c r="CU123456"><v>-123.45600128173828</v></c>
ANTHROPOMETRY_HEADER = ["parameter", "side", "value", "unit", "trial"]
LANDMARK_HEADER = ["landmark", "body", "x_mm", "y_mm", "z_mm"]
KINEMATICS_TABLES = {
    "summary": ["trial", "joint", "component", "peak_deg", "min_deg", "rom_deg", "time_of_peak_s"],
    "quality": ["trial", "marker", "missing", "error_points", "rigid_fit", "spline",
                "left_missing"],
    "fills": ["trial", "marker", "method", "first_frame", "last_frame"],
}


SCORES_HEADER = ["trial_type", "side", "variable", "gvs_deg", "z"]
GAIT_TABLES = {
    "events": ["trial", "side", "event", "frame", "time_s", "source"],
    "gait_cycles": ["trial", "side", "cycle", "start_s", "end_s", "foot_off_pct", "stride_time_s",
                    "step_time_s", "stride_length_m", "speed_m_s", "double_support_pct"],
}


def table_headers(config: LabConfig, joints: tuple[str, ...]) -> dict[str, list[str]]:
    """The per-trial tables of a kinematics workbook and their headers: the gait ones too when
    the lab analyses gait (docs/gait.md)."""
    out = dict(KINEMATICS_TABLES)
    if config.gait is not None:
        out.update(GAIT_TABLES)
        out["cycle_curves"] = ["trial", "side", "cycle", "percent"] + [
            f"{j}_{c}" for j in joints for c in COMPONENTS] + list(
            config.gait.segment_variables())
    return out


def trial_rows(tr: TrialResult, joints: tuple[str, ...], config: LabConfig
               ) -> dict[str, list[list[Any]]]:
    """A trial's rows of each per-trial table (:func:`table_headers`)."""
    rows: dict[str, list[list[Any]]] = {
        "summary": [list(r) for r in trial_summary(tr, joints)],
        "quality": [[tr.name, *q] for q in tr.quality],
        "fills": [[tr.name, *r] for r in tr.runs],
    }
    if config.gait is None:
        return rows
    g = tr.gait
    rows["events"] = [] if g is None else [
        [tr.name, e.side, e.event, int(tr.frame[e.index]), e.time_s, e.source] for e in g.events]
    rows["gait_cycles"] = [] if g is None else [
        [tr.name, c.side, c.number, c.start_s, c.end_s, c.foot_off_pct, c.stride_time_s,
         tm.step_time_s, c.stride_length_mm / 1000.0, c.speed_m_s, tm.double_support_pct]
        for c, tm in zip(g.cycles, g.timings)]
    percent = np.linspace(0.0, 100.0, CURVE_POINTS)
    extra = len(config.gait.segment_variables())

    def segment_values(i: int, k: int) -> list:
        if g is None or g.segment_curves is None or not extra:
            return [None] * extra
        return g.segment_curves[i, k].tolist()

    rows["cycle_curves"] = [] if g is None else [
        [tr.name, c.side, c.number, float(percent[k]), *g.curves[i, k].ravel().tolist(),
         *segment_values(i, k)]
        for i, c in enumerate(g.cycles) for k in range(CURVE_POINTS)]
    return rows


def _sheet_mb(n_rows: int, n_cols: int) -> float:
    """At most the MB a sheet of numbers of that shape adds to a workbook's content."""
    return n_rows * n_cols * BYTES_PER_CELL / 1e6


def _key_value_sheet(title: str, values: dict[str, Any]) -> tuple[str, bytes]:
    return text_sheet(title, ["key", "value"], values.items())


def _subject_sheets(subject_id: str, info: dict[str, Any], meta: dict[str, Any]) -> list:
    """A subject workbook's ``subject`` and ``meta`` sheets, ``id`` and ``schema_version`` first."""
    info = {"id": subject_id, **{k: v for k, v in info.items() if k != "id"}}
    meta = {"schema_version": SCHEMA_VERSION,
            **{k: v for k, v in meta.items() if k != "schema_version"}}
    return [_key_value_sheet("subject", info), _key_value_sheet("meta", meta)]


def content_mb(path: Path) -> float:
    """The workbook's uncompressed size in MB, as the readers' limit counts it."""
    try:
        with zipfile.ZipFile(path) as zf:
            return sum(i.file_size for i in zf.infolist()) / 1e6
    except (OSError, zipfile.BadZipFile) as exc:
        raise WorkbookError(f"not a readable workbook archive ({exc})", path=str(path)) from None


def part_for(path: Path, n_rows: int, n_cols: int, max_mb: float) -> Path:
    """The workbook of ``path``'s series that a sheet of ``n_rows`` x ``n_cols`` goes into: the
    last one if it has room under ``max_mb``, else the next (a session larger than one
    workbook the readers accept continues in ``S01.2.xlsx``; ``mocaplab batch`` reads the series
    as one subject). Raises :class:`WorkbookError` for a sheet no workbook can take."""
    adds = _sheet_mb(n_rows, n_cols)
    if adds > max_mb:
        raise WorkbookError(f"a sheet of {n_rows:,} rows by {n_cols} columns ({adds:.0f} MB) is "
                            f"larger than any workbook limits.max_workbook_mb ({max_mb:g} MB) "
                            f"lets the readers open", path=str(path))
    existing = parts_of(path)
    if not existing:
        return path
    last = existing[-1]
    if content_mb(last) + adds <= max_mb:
        return last
    k = 2 if last == path else part_number(last) + 1
    return part_path(path, k)


def _check_room(path: Path | None, n_rows: int, n_cols: int, max_mb: float, what: str) -> None:
    """Refuse what would make the workbook larger than the readers' limit will accept."""
    now = content_mb(path) if path is not None and path.exists() else 0.0
    adds = _sheet_mb(n_rows, n_cols)
    if now + adds > max_mb:
        raise WorkbookError(f"{what} ({adds:.0f} MB of sheet) would take the workbook to "
                            f"{now + adds:.0f} MB, past limits.max_workbook_mb ({max_mb:g} MB) "
                            f"that every reader applies", path=str(path) if path else None)


def _check_new_trial(path: Path, name: str, max_mb: float) -> None:
    """Refuse a trial name the workbook ``path`` holds, or one of its trials equals but for case
    (a recorded trial is never overwritten, nor shadowed)."""
    held = sheet_names(path, max_mb=max_mb)
    if name in held:
        raise WorkbookError(f"already holds a trial {name!r}; a recorded trial is never "
                            f"overwritten", path=str(path))
    other = case_clash(name, [n for n in held if n not in SUBJECT_SHEETS])
    if other is not None:
        raise WorkbookError(f"holds a trial {other!r}, which {name!r} equals but for case",
                            path=str(path))


def add_trial(path: str | Path, trial: Trial, *, subject: dict[str, Any], meta: dict[str, Any],
              max_mb: float) -> None:
    """Add ``trial`` to the subject workbook ``path``, with ``meta`` keys added to (or updating)
    its ``meta`` sheet; a workbook that does not exist is made with the ``subject`` sheet and
    ``meta``. Refuses (:class:`WorkbookError`) a trial name the workbook holds, a workbook that is
    not one, and a trial that would take it past ``max_mb``."""
    path = Path(path)
    if not is_trial_name(trial.name):
        raise WorkbookError(f"{trial.name!r} is not a trial name ({TRIAL_NAME_RULE})",
                            path=str(path))
    header, data = trial_table(trial)
    _check_room(path, len(data) + 1, len(header), max_mb, f"trial {trial.name!r}")
    sheet = numeric_sheet_xml(trial.name, header, data, integer_columns=(0,))
    if not path.exists():
        write_workbook(path, [*_subject_sheets(subject["id"], subject,
                                               {**meta, **plate_meta(trial)}),
                              (trial.name, sheet)])
        return
    _check_new_trial(path, trial.name, max_mb)
    rows = read_sheet_rows(path, ["meta"], max_mb=max_mb)
    if "meta" not in rows:
        raise WorkbookError("no 'meta' sheet; not a subject workbook", path=str(path))
    values = key_values(rows["meta"], path=path, sheet="meta")
    values.update(meta)
    values.update(plate_meta(trial))
    set_sheets(path, {trial.name: sheet, "meta": _key_value_sheet("meta", values)[1]})


def rows_per_workbook(n_cols: int, max_mb: float) -> int:
    """The most data rows of ``n_cols`` a workbook can take under ``max_mb`` (with room for its
    small sheets) and Excel's rows per sheet."""
    fit = int(0.95 * max_mb * 1e6 / (n_cols * BYTES_PER_CELL)) - 1
    return max(1, min(MAX_ROWS - 1, fit))


def trial_parts(trial: Trial, max_mb: float) -> list[Trial]:
    """``trial`` itself if one workbook can hold it, else its consecutive parts that each
    can: ``run01``, ``run01-2``, ``run01-3``... (the name cut to keep Excel's 31 characters),
    their times still counted from the trial's start. A lab whose trials are this long should
    raise ``limits.max_workbook_mb``; nothing is lost meanwhile."""
    per = rows_per_workbook(trial_width(trial), max_mb)
    n = len(trial.frame)
    if n <= per:
        return [trial]
    out = []
    for k, start in enumerate(range(0, n, per), start=1):
        suffix = "" if k == 1 else f"-{k}"
        name = trial.name[:31 - len(suffix)] + suffix
        plates = tuple(dataclasses.replace(
            p, force=p.force[start * p.samples_per_frame:(start + per) * p.samples_per_frame],
            moment=p.moment[start * p.samples_per_frame:(start + per) * p.samples_per_frame],
            samples=None if p.samples is None else
            p.samples[start * p.samples_per_frame:(start + per) * p.samples_per_frame])
            for p in trial.plates)
        out.append(Trial(name, trial.frame[start:start + per], trial.time_s[start:start + per],
                         trial.marker_names, trial.markers[start:start + per], trial.notes,
                         plates=plates))
    return out


def add_trial_to_series(path: str | Path, trial: Trial, *, subject: dict[str, Any],
                        meta: dict[str, Any], max_mb: float) -> Path:
    """:func:`add_trial` into the workbook of ``path``'s series that has room (:func:`part_for`),
    refusing a trial name any workbook of the series holds. Returns the workbook written."""
    path = Path(path)
    target = part_for(path, len(trial.frame) + 1, trial_width(trial), max_mb)
    for part in parts_of(path):
        if part != target:
            _check_new_trial(part, trial.name, max_mb)
    add_trial(target, trial, subject=subject, meta=meta, max_mb=max_mb)   # checks the target
    return target


def _table_rows(rows: list[list[Any]] | None, width: int) -> list[list[Any]]:
    """A table's data rows as read back (blank cells None), the header left out."""
    out = []
    for row in (rows or [])[1:]:
        row = [None if v == "" else v for v in list(row)[:width]]
        if any(v is not None for v in row):
            out.append(row + [None] * (width - len(row)))
    return out


def add_trial_kinematics(path: str | Path, tr: TrialResult, *, joints: tuple[str, ...],
                         config: LabConfig, version: str, warnings: list[str],
                         anthropometry: list[tuple[str, str, float, str]] | None,
                         anthropometry_trial: str, max_mb: float) -> None:
    """Add a trial's kinematics to ``<subject>_kinematics.xlsx`` (made if absent): its sheet,
    its rows of the per-trial tables and ``warnings`` (those the workbook does not hold yet: a
    subject's landmark warning is said once, not at every trial); ``anthropometry`` (when given)
    replaces that sheet, computed from ``anthropometry_trial``."""
    path = Path(path)
    matrix = trial_matrix(tr)
    header = trial_columns(joints, tr)
    _check_room(path, len(matrix) + 1, len(header), max_mb, f"kinematics of {tr.name!r}")
    headers = table_headers(config, joints)
    new_rows = trial_rows(tr, joints, config)
    anthro = None if anthropometry is None else \
        [[*row, anthropometry_trial] for row in anthropometry]
    if path.exists():
        old = read_sheet_rows(path, [*headers, "warnings", "settings"], max_mb=max_mb)
        if tr.name in sheet_names(path, max_mb=max_mb):
            raise WorkbookError(f"already holds the kinematics of {tr.name!r}", path=str(path))
        tables = {name: _table_rows(old.get(name), len(h)) + new_rows[name]
                  for name, h in headers.items()}
        said = [r[0] for r in _table_rows(old.get("warnings"), 1)]
        warnings = [m for m in dict.fromkeys(warnings) if m not in said]   # each said once
        sheets: dict[str, Any] = {tr.name: numeric_sheet_xml(tr.name, header, matrix)}
        # trial sheets first, then the tables, as the batch orders them
        sheets.update({name: rows_sheet_xml(name, headers[name], rows)
                       for name, rows in tables.items()})
        if anthro is not None:
            sheets["anthropometry"] = rows_sheet_xml("anthropometry", ANTHROPOMETRY_HEADER, anthro)
        if warnings:
            sheets["warnings"] = rows_sheet_xml("warnings", ["warning"],
                                                [[m] for m in said + warnings])
        own = trial_settings_rows(tr)
        if own:                         # what this trial had otherwise than the lab asks
            base = settings_rows(config, version)
            earlier = [tuple(r) for r in _table_rows(old.get("settings"), 2)][len(base):]
            sheets["settings"] = text_sheet("settings", ["key", "value"], base + earlier + own)[1]
        # a first warnings sheet goes last, where the batch writes it (the others before
        # summary); an existing one is replaced where it is
        last = {"warnings": sheets.pop("warnings")} if warnings and old.get("warnings") is None \
            else {}
        set_sheets(path, sheets, before="summary")
        if last:
            set_sheets(path, last)
        return
    first = SubjectResult(tr.name, {}, joints, trials=[tr], anthropometry=anthropometry or [],
                          anthropometry_trial=anthropometry_trial, warnings=list(warnings))
    write_workbook(path, [(tr.name, numeric_sheet_xml(tr.name, header, matrix)),
                          *(text_sheet(*t) for t in kinematics_tables(first, config, version))])


def set_landmark(path: str | Path, name: str, body: str, xyz, *, subject: dict[str, Any],
                 meta: dict[str, Any], max_mb: float) -> None:
    """Add (or replace) a digitised landmark in the subject workbook's ``landmarks`` sheet; a
    workbook that does not exist is made with the ``subject`` and ``meta`` sheets."""
    path = Path(path)
    row = [name, body, *(float(v) for v in xyz)]
    if not path.exists():
        write_workbook(path, [*_subject_sheets(subject["id"], subject, meta),
                              text_sheet("landmarks", LANDMARK_HEADER, [row])])
        return
    old = read_sheet_rows(path, ["meta", "landmarks"], max_mb=max_mb)
    if "meta" not in old:
        raise WorkbookError("no 'meta' sheet; not a subject workbook", path=str(path))
    rows = [r for r in _table_rows(old.get("landmarks"), len(LANDMARK_HEADER)) if r[0] != name]
    set_sheets(path, {"landmarks": rows_sheet_xml("landmarks", LANDMARK_HEADER, rows + [row])})


def trial_table(trial: Trial) -> tuple[list[str], np.ndarray]:
    """Header and numbers of a trial sheet (docs/workbooks.md): frame, time, the markers, and
    the force plates' samples where the trial has plates (:mod:`.loads`)."""
    header = ["frame", "time_s"] + [f"{m}_{ax}" for m in trial.marker_names for ax in XYZ] \
        + plate_header(trial)
    data = np.column_stack([trial.frame.astype(float), trial.time_s,
                            trial.markers.reshape(len(trial.frame), -1), plate_table(trial)])
    return header, data


def trial_width(trial: Trial) -> int:
    """The columns of the trial's sheet."""
    return 2 + 3 * len(trial.marker_names) + sum(6 * p.samples_per_frame for p in trial.plates)


def write_subject_workbook(path: str | Path, record: SubjectRecord) -> None:
    """Write a subject workbook (schema version 1) atomically."""
    sheets = _subject_sheets(record.subject_id, record.info, {
        **record.meta, **{k: v for t in record.trials for k, v in plate_meta(t).items()}})
    if record.landmarks:
        sheets.append(text_sheet("landmarks", LANDMARK_HEADER,
                                 [[name, body, *np.asarray(xyz, dtype=float).tolist()]
                                  for name, (body, xyz) in record.landmarks.items()]))
    for trial in record.trials:
        header, data = trial_table(trial)
        sheets.append((trial.name, numeric_sheet_xml(trial.name, header, data,
                                                     integer_columns=(0,))))
    write_workbook(path, sheets)


def kinematics_tables(result: SubjectResult, config: LabConfig, version: str
                      ) -> list[tuple[str, list[str], list]]:
    """The kinematics workbook's tables after its trial sheets, in their order."""
    headers = table_headers(config, result.joints)
    per_trial = [trial_rows(tr, result.joints, config) for tr in result.trials]

    def rows(name: str) -> list:
        return [row for t in per_trial for row in t[name]]

    gait = [(name, headers[name], rows(name)) for name in ("events", "gait_cycles",
                                                           "cycle_curves") if name in headers]
    return [
        ("summary", headers["summary"], rows("summary")),
        ("anthropometry", ANTHROPOMETRY_HEADER,
         [row + (result.anthropometry_trial,) for row in result.anthropometry]),
        ("quality", headers["quality"], rows("quality")),
        ("fills", headers["fills"], rows("fills")),
        *gait,
        *((("scores", SCORES_HEADER, result.scores),) if result.scores else ()),
        ("settings", ["key", "value"], settings_rows(config, version)
         + [row for tr in result.trials for row in trial_settings_rows(tr)]),
        *((("warnings", ["warning"], [(m,) for m in result.warnings]),)
          if result.warnings else ()),
    ]


def write_kinematics_workbook(path: str | Path, result: SubjectResult, config: LabConfig,
                              version: str) -> None:
    """``<subject>_kinematics.xlsx``: one sheet per trial, then summary, anthropometry, quality,
    fills (every invented or removed run of samples), settings and any warnings."""
    write_workbook(path, [*((tr.name, numeric_sheet_xml(tr.name, trial_columns(result.joints, tr),
                                                        trial_matrix(tr)))
                            for tr in result.trials),
                          *(text_sheet(*t) for t in kinematics_tables(result, config, version))])
