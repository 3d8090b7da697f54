"""Subject workbooks (docs/workbooks.md): the readers (the data model is :mod:`..records`).

Reading uses python-calamine (measured several times faster than openpyxl's read-only mode, see
``bench/readers.py``); writing lives in :mod:`.xlsx`. A reader never raises anything but
:class:`~mocaplab.shared.errors.WorkbookError`, whose message names the file, sheet and cell.
"""

from __future__ import annotations

import csv
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from python_calamine import CalamineError, CalamineWorkbook

from mocaplab.shared.errors import TrialError, WorkbookError
from mocaplab.shared.names import (
    KINEMATICS_SHEETS,
    SUBJECT_ID_RULE,
    SUBJECT_SHEETS,
    TRIAL_NAME_RULE,
    is_subject_id,
    is_trial_name,
)

from ..config import COMPONENTS
from ..records import SubjectRecord, Trial
from .loads import sheet_plates
from .names import KINEMATICS_SUFFIX
from .xlsx import regular_file_size
from .xlsxguard import SheetGuard, check_zip

SCHEMA_VERSION = 1
SEED_NAME_RE = re.compile(r"(?P<activity>[A-Za-z][A-Za-z_-]*?)[_-]?(?P<subject>[0-9]+)")
XYZ = ("x", "y", "z")


def check_subject_id(subject_id: Any, *, where: str) -> str:
    """Refuse an id that could become anything but a plain file name."""
    text = str(subject_id).strip() if subject_id is not None else ""
    if isinstance(subject_id, float) and subject_id.is_integer():
        text = str(int(subject_id))
    if not is_subject_id(text):
        raise WorkbookError(f"subject id {text!r} is not valid ({SUBJECT_ID_RULE}); it could "
                            f"escape the output folder", path=where)
    return text


def cell_name(row: int, col: int) -> str:
    """A1-style name of a 0-based (row, column). (openpyxl is imported here, not with the
    module: the reader is calamine's, and openpyxl costs a live process 0.17 s to import.)"""
    from openpyxl.utils import get_column_letter

    return f"{get_column_letter(col + 1)}{row + 1}"


def check_size(path: Path, *, max_mb: float) -> None:
    """Refuse a file whose content exceeds ``max_mb``: for an ``.xlsx`` the parts' uncompressed
    sizes and their compression ratios, checked before anything is parsed
    (:mod:`.xlsxguard`)."""
    try:
        size = regular_file_size(path)
        is_zip = path.suffix.lower() in (".xlsx", ".xlsm") and zipfile.is_zipfile(path)
    except OSError as exc:
        raise WorkbookError(f"cannot read: {exc}", path=str(path)) from None
    except ValueError as exc:
        raise WorkbookError(str(exc), path=str(path)) from None
    if is_zip:
        check_zip(path, max_mb=max_mb)
    if size > max_mb * 1e6:
        raise WorkbookError(f"workbook content is {size / 1e6:.0f} MB, above the limit of "
                            f"{max_mb:g} MB (limits.max_workbook_mb)", path=str(path))


def _reader_panicked(exc: BaseException) -> bool:
    """A panic inside the reader's Rust code reaches Python as pyo3's ``PanicException``, which
    derives from ``BaseException``: one bad file, not a reason to stop."""
    return type(exc).__name__ == "PanicException"


def _open(path: Path) -> CalamineWorkbook:
    try:
        return CalamineWorkbook.from_path(str(path))
    except (CalamineError, OSError, ValueError) as exc:
        raise WorkbookError(f"not a readable Excel workbook ({exc})", path=str(path)) from None
    except Exception as exc:  # calamine's zip and xml errors have no common base
        raise WorkbookError(f"not a readable Excel workbook ({type(exc).__name__}: {exc})",
                            path=str(path)) from None
    except BaseException as exc:
        if not _reader_panicked(exc):
            raise
        raise WorkbookError(f"the workbook reader failed on it ({exc})", path=str(path)) from None


def _rows(wb: CalamineWorkbook, sheet: str, path: Path, guard: SheetGuard) -> list[list[Any]]:
    guard.check(sheet)        # before the reader builds the sheet as a dense grid
    try:
        return wb.get_sheet_by_name(sheet).to_python(skip_empty_area=False)
    except Exception as exc:
        raise WorkbookError(f"cannot read sheet ({type(exc).__name__}: {exc})", path=str(path),
                            sheet=sheet) from None
    except BaseException as exc:
        if not _reader_panicked(exc):
            raise
        raise WorkbookError(f"the workbook reader failed on this sheet ({exc})", path=str(path),
                            sheet=sheet) from None


def _key_values(rows: list[list[Any]], *, path: Path, sheet: str) -> dict[str, Any]:
    if not rows or [str(c).strip().lower() for c in rows[0][:2]] != ["key", "value"]:
        raise WorkbookError("first row must be the header 'key', 'value'", path=str(path),
                            sheet=sheet, cell="A1")
    out: dict[str, Any] = {}
    for row in rows[1:]:
        if not row or row[0] in ("", None):
            continue
        key = str(row[0]).strip()
        out[key] = row[1] if len(row) > 1 else ""
    return out


def parse_trial(name: str, rows: list[list[Any]], *, path: str,
                formulas: dict[tuple[int, int], str] | None = None,
                meta: dict[str, Any] | None = None) -> Trial:
    """A trial from its sheet rows (header, then one row a frame). Raises :class:`TrialError`.

    ``formulas`` are the sheet's formula cells (0-based row and column -> text): one in a frame
    or time cell is refused, one in a marker cell is read as missing and named in the trial's
    ``notes`` (a recorded value is never a formula, whatever value a spreadsheet cached)."""
    if not is_trial_name(name):
        raise TrialError(f"sheet name is not a trial name ({TRIAL_NAME_RULE})", path=path,
                         sheet=name)
    if not rows:
        raise TrialError("sheet is empty", path=path, sheet=name)
    header = [str(h).strip() if h is not None else "" for h in rows[0]]
    while header and header[-1] == "":
        header.pop()
    seen: dict[str, int] = {}
    for c, h in enumerate(header):
        if h in seen and h:
            raise TrialError(f"column {h!r} appears twice ({cell_name(0, seen[h])} and "
                             f"{cell_name(0, c)})", path=path, sheet=name, cell=cell_name(0, c))
        seen[h] = c
    for required in ("frame", "time_s"):
        if required not in seen:
            raise TrialError(f"header has no {required!r} column", path=path, sheet=name, cell="1:1")
    markers: list[str] = []
    for h in header:
        if h[-2:] in ("_x", "_y", "_z") and len(h) > 2 and h[:-2] not in markers:
            markers.append(h[:-2])
    for m in markers:
        for ax in XYZ:
            if f"{m}_{ax}" not in seen:
                raise TrialError(f"marker {m!r} has no {m}_{ax} column", path=path, sheet=name)
    body = rows[1:]
    while body and all(v in ("", None) for v in body[-1]):
        body.pop()
    width = len(header)
    n = len(body)
    if n == 0:
        raise TrialError("sheet has a header but no frames", path=path, sheet=name)
    grid = np.empty((n, width), dtype=object)
    for r, row in enumerate(body):
        row = list(row[:width]) + [""] * (width - len(row))
        grid[r] = row
    blank = (grid == "") | (grid == None)  # noqa: E711 - elementwise, on an object array
    grid[blank] = np.nan
    try:
        values = grid.astype(float)
    except (ValueError, TypeError):
        values = np.full((n, width), np.nan)
        for r in range(n):
            for c in range(width):
                v = grid[r, c]
                try:
                    values[r, c] = float(v)
                except (ValueError, TypeError):
                    raise TrialError(f"{v!r} in column {header[c]!r} is not a number",
                                     path=path, sheet=name, cell=cell_name(r + 1, c)) from None
    fc, tc = seen["frame"], seen["time_s"]
    notes: list[str] = []
    for (r, c), text in sorted((formulas or {}).items()):
        if not 1 <= r <= n or c >= width:
            continue
        shown = f"={text}" if text else "a shared formula"
        if c in (fc, tc):
            label = "frame number" if c == fc else "time"
            raise TrialError(f"the cell holds a formula ({shown}), not a {label}", path=path,
                             sheet=name, cell=cell_name(r, c))
        values[r - 1, c] = np.nan
        notes.append(f"{path}, sheet {name!r}, cell {cell_name(r, c)}: holds a formula "
                     f"({shown}); read as a missing sample")
    for col, label in ((fc, "frame number"), (tc, "time")):
        bad = np.flatnonzero(~np.isfinite(values[:, col]))
        if bad.size:
            raise TrialError(f"{label} is missing", path=path, sheet=name,
                             cell=cell_name(int(bad[0]) + 1, col))
    frames = values[:, fc]
    if not np.all(frames == np.round(frames)):
        r = int(np.flatnonzero(frames != np.round(frames))[0])
        raise TrialError(f"frame number {frames[r]!r} is not an integer", path=path, sheet=name,
                         cell=cell_name(r + 1, fc))
    t = values[:, tc]
    step = np.diff(t)
    if np.any(step <= 0):
        r = int(np.flatnonzero(step <= 0)[0]) + 1
        what = "repeats" if step[r - 1] == 0 else "goes back from"
        raise TrialError(f"time {what} the previous row ({t[r - 1]!r} then {t[r]!r}); times must "
                         f"increase", path=path, sheet=name, cell=cell_name(r + 1, tc))
    cols = [[seen[f"{m}_{ax}"] for ax in XYZ] for m in markers]
    data = values[:, np.asarray(cols, dtype=int)] if markers else np.empty((n, 0, 3))
    try:
        plates, problems = sheet_plates(name, header, values, meta or {})
    except ValueError as exc:
        raise TrialError(str(exc), path=path, sheet=name) from None
    return Trial(name=name, frame=frames.astype(np.int64), time_s=t, marker_names=tuple(markers),
                 markers=data, notes=tuple(notes), plates=plates,
                 plate_errors=tuple(f"{path} sheet {name!r}: {p}" for p in problems))


def _landmarks(rows: list[list[Any]], *, path: Path) -> dict[str, tuple[str, np.ndarray]]:
    header = [str(h).strip() for h in rows[0]] if rows else []
    need = ["landmark", "body", "x_mm", "y_mm", "z_mm"]
    if any(h not in header for h in need):
        raise WorkbookError(f"header must hold {', '.join(need)}", path=str(path),
                            sheet="landmarks", cell="1:1")
    col = {h: header.index(h) for h in need}
    out: dict[str, tuple[str, np.ndarray]] = {}
    for r, row in enumerate(rows[1:], start=1):
        if not row or row[col["landmark"]] in ("", None):
            continue
        try:
            xyz = np.array([float(row[col[k]]) for k in ("x_mm", "y_mm", "z_mm")])
        except (ValueError, TypeError, IndexError):
            raise WorkbookError("landmark coordinates must be numbers", path=str(path),
                                sheet="landmarks", cell=f"C{r + 1}:E{r + 1}") from None
        out[str(row[col["landmark"]]).strip()] = (str(row[col["body"]]).strip(), xyz)
    return out


def read_subject_workbook(path: str | Path, *, max_mb: float = 500.0,
                          allow_no_trials: bool = False) -> SubjectRecord:
    """A subject workbook (docs/workbooks.md), as the batch reads it.

    Parameters
    ----------
    path : str or Path
        The workbook, ``.xlsx`` or legacy ``.xls``.
    max_mb : float
        A larger file is refused before it is opened.
    allow_no_trials : bool
        Take a workbook without trial sheets (the recorder's, between digitisation and the
        first trial).

    Returns
    -------
    SubjectRecord
        Its subject info, meta, landmarks and trials; a trial sheet that cannot be read is
        listed in ``trial_errors`` with why, and the others are read.

    Raises
    ------
    WorkbookError
        For a problem with the workbook as a whole (not a workbook, too large, no ``meta`` or
        no trial sheet), naming the file and sheet.
    """
    return _read_subject(Path(path), max_mb=max_mb, allow_no_trials=allow_no_trials)


def read_subject_trial(path: str | Path, name: str, *, part: str | Path | None = None,
                       max_mb: float = 500.0) -> SubjectRecord:
    """A subject as :func:`read_subject_workbook` and ``mocaplab batch`` read it (its info, meta
    and landmarks) with trial ``name`` alone, at a cost that does not grow with the trials the
    workbook holds: what the recorder computes a trial it just saved from. ``part`` is the
    workbook of the subject's series that holds the trial (``S01.2.xlsx``), read with its own
    meta, its landmarks added where the first lacks them, as the batch merges a series. Raises
    :class:`WorkbookError`, or :class:`TrialError` for a trial sheet that cannot be read."""
    alone = part is None or Path(part) == Path(path)
    record = _read_subject(Path(path), max_mb=max_mb, allow_no_trials=True,
                           only=(name,) if alone else ())
    holder = record
    if part is not None and not alone:
        holder = _read_subject(Path(part), max_mb=max_mb, allow_no_trials=True, only=(name,))
        for mark, value in holder.landmarks.items():
            record.landmarks.setdefault(mark, value)
        for key, value in holder.meta.items():
            record.meta.setdefault(key, value)
        record.sources.append(str(part))
    for sheet, error in holder.trial_errors:
        if sheet == name:
            raise TrialError(error)      # already names the workbook, the sheet and the cell
    if not holder.trials:
        raise WorkbookError(f"no trial sheet {name!r}", path=str(part or path))
    record.trials = holder.trials
    return record


def _read_subject(path: Path, *, max_mb: float, allow_no_trials: bool,
                  only: tuple[str, ...] | None = None) -> SubjectRecord:
    """A subject workbook read whole, or with the trial sheets ``only`` names."""
    check_size(path, max_mb=max_mb)
    guard = SheetGuard(path, max_mb=max_mb)
    wb = _open(path)
    names = list(wb.sheet_names)
    if "meta" not in names:
        raise WorkbookError("no 'meta' sheet; a subject workbook needs one with schema_version",
                            path=str(path))
    meta = _key_values(_rows(wb, "meta", path, guard), path=path, sheet="meta")
    version = meta.get("schema_version")
    try:
        version_num = float(version)  # type: ignore[arg-type]  # None is refused below
    except (TypeError, ValueError):
        version_num = float("nan")
    if version_num != SCHEMA_VERSION:
        if isinstance(version, float) and version.is_integer():
            version = int(version)
        raise WorkbookError(f"schema_version {version!r} is not known to this reader (it reads "
                            f"version {SCHEMA_VERSION})", path=str(path), sheet="meta")
    info = _key_values(_rows(wb, "subject", path, guard), path=path, sheet="subject") \
        if "subject" in names else {}
    sid = check_subject_id(info.get("id", path.stem), where=str(path))
    record = SubjectRecord(subject_id=sid, info=info, meta=meta, sources=[str(path)])
    if "landmarks" in names:
        record.landmarks = _landmarks(_rows(wb, "landmarks", path, guard), path=path)
    for sheet in names:
        if sheet in SUBJECT_SHEETS or (only is not None and sheet not in only):
            continue
        try:
            record.trials.append(parse_trial(sheet, _rows(wb, sheet, path, guard), path=str(path),
                                             formulas=guard.formulas(sheet), meta=meta))
        except TrialError as exc:
            record.trial_errors.append((sheet, str(exc)))
    if not record.trials and not record.trial_errors and not allow_no_trials:
        raise WorkbookError("workbook holds no trial sheet", path=str(path))
    return record


def read_seed_file(path: str | Path, *, max_mb: float = 500.0) -> tuple[str, Trial]:
    """Read one of the paper's per-activity files (``gait001.xls``, ``.xlsx`` or ``.csv``).

    Returns the subject id and the trial, named after the activity. Raises :class:`WorkbookError`.
    """
    path = Path(path)
    m = SEED_NAME_RE.fullmatch(path.stem)
    if not m:
        raise WorkbookError("file name is not <activity><subject> (e.g. gait001.xls)",
                            path=str(path))
    sid = check_subject_id(m.group("subject"), where=str(path))
    activity = m.group("activity").rstrip("_-")
    check_size(path, max_mb=max_mb)
    if path.suffix.lower() == ".csv":
        try:
            with path.open(newline="", encoding="utf-8-sig") as fh:
                rows: list[list[Any]] = [row for row in csv.reader(fh)]
        except (OSError, UnicodeDecodeError) as exc:
            raise WorkbookError(f"cannot read CSV ({exc})", path=str(path)) from None
        sheet, formulas = activity, {}
    else:
        guard = SheetGuard(path, max_mb=max_mb)
        wb = _open(path)
        if not wb.sheet_names:
            raise WorkbookError("workbook has no sheet", path=str(path))
        sheet = wb.sheet_names[0]
        rows = _rows(wb, sheet, path, guard)
        formulas = guard.formulas(sheet)
    try:
        trial = parse_trial(activity, rows, path=str(path), formulas=formulas)
    except TrialError as exc:
        raise TrialError(exc.reason, path=str(path), sheet=sheet, cell=exc.cell) from None
    return sid, trial


def sheet_names(path: str | Path, *, max_mb: float = 500.0) -> list[str]:
    """The sheet names of a workbook (cheap: no sheet is parsed, and the file's size is checked
    before the reader opens it, since opening inflates its shared strings)."""
    check_size(Path(path), max_mb=max_mb)
    return list(_open(Path(path)).sheet_names)


def read_sheet_rows(path: str | Path, sheets: list[str], *, max_mb: float = 500.0
                    ) -> dict[str, list[list[Any]]]:
    """The rows of the named sheets that the workbook has (the others are not parsed): what
    adding a trial to a workbook needs to know of it, at a cost that does not grow with the
    trials it already holds."""
    path = Path(path)
    check_size(path, max_mb=max_mb)
    guard = SheetGuard(path, max_mb=max_mb)
    wb = _open(path)
    names = set(wb.sheet_names)
    return {s: _rows(wb, s, path, guard) for s in sheets if s in names}


def key_values(rows: list[list[Any]], *, path: str | Path, sheet: str) -> dict[str, Any]:
    """A ``key``/``value`` sheet's rows as a dict (raises :class:`WorkbookError`)."""
    return _key_values(rows, path=Path(path), sheet=sheet)


KINEMATICS_NON_TRIALS = KINEMATICS_SHEETS


@dataclass(frozen=True)
class KinematicsTrial:
    """One trial sheet of a kinematics workbook: ``time_s`` and the named columns."""

    name: str
    time_s: np.ndarray
    columns: tuple[str, ...]
    values: np.ndarray

    def angle_columns(self) -> list[int]:
        """The columns that are angles, ``<Joint>_<component>`` (not their velocities or
        accelerations, nor the joint moments ``<Joint>_moment_<component>`` of a trial with
        kinetics)."""
        ends = tuple(f"_{c}" for c in COMPONENTS)
        return [i for i, c in enumerate(self.columns) if c.endswith(ends) and "_moment_" not in c]


_IS_NUMBER = np.frompyfunc(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
                           1, 1)


def read_kinematics_workbook(path: str | Path, *, max_mb: float = 500.0
                             ) -> tuple[str, list[KinematicsTrial]]:
    """The subject id (from the file name, ``<subject>_kinematics.xlsx``) and the trial sheets of
    a kinematics workbook that ``mocaplab batch`` or the recorder wrote. Raises
    :class:`WorkbookError`."""
    path = Path(path)
    stem = path.stem
    if not stem.endswith(KINEMATICS_SUFFIX):
        raise WorkbookError("a kinematics workbook is named <subject>_kinematics.xlsx",
                            path=str(path))
    sid = check_subject_id(stem[:-len(KINEMATICS_SUFFIX)], where=str(path))
    check_size(path, max_mb=max_mb)
    guard = SheetGuard(path, max_mb=max_mb)
    wb = _open(path)
    if "settings" not in wb.sheet_names:
        raise WorkbookError("no 'settings' sheet; not a kinematics workbook", path=str(path))
    trials = []
    for sheet in wb.sheet_names:
        if sheet in KINEMATICS_NON_TRIALS:
            continue
        if not is_trial_name(sheet):      # it would become a file name: OUT/<subject>_<sheet>
            raise WorkbookError(f"a sheet named {sheet!r} is neither a trial ({TRIAL_NAME_RULE}) "
                                f"nor one of a kinematics workbook's own", path=str(path))
        rows = _rows(wb, sheet, path, guard)
        header = [str(h).strip() for h in rows[0]] if rows else []
        if not header or header[0] != "time_s":
            raise WorkbookError("a kinematics trial sheet starts with a 'time_s' column",
                                path=str(path), sheet=sheet, cell="A1")
        if guard.formulas(sheet):
            (r, c), _ = min(guard.formulas(sheet).items())
            raise WorkbookError("holds a formula; a kinematics sheet holds numbers",
                                path=str(path), sheet=sheet, cell=cell_name(r, c))
        body = [list(r[:len(header)]) + [""] * (len(header) - len(r)) for r in rows[1:]
                if any(v not in ("", None) for v in r)]
        grid = np.array(body, dtype=object).reshape(len(body), len(header))
        grid[(grid == "") | (grid == None)] = np.nan  # noqa: E711 - elementwise
        # a number is a number cell: numpy would read a text "12.5" (or "inf") as one, and
        # export would write it without a word
        text = ~_IS_NUMBER(grid).astype(bool) if grid.size else np.zeros(grid.shape, bool)
        if text.any():
            r, c = np.argwhere(text)[0]
            raise WorkbookError(f"{grid[r, c]!r} is not a number (a text cell in a column of "
                                f"numbers)", path=str(path), sheet=sheet,
                                cell=cell_name(int(r) + 1, int(c)))
        values = grid.astype(float)
        if len(values) == 0 or not np.isfinite(values[:, 0]).all():
            raise WorkbookError("time_s must be given in every row", path=str(path), sheet=sheet)
        trials.append(KinematicsTrial(sheet, values[:, 0], tuple(header[1:]), values[:, 1:]))
    return sid, trials
