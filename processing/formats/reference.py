"""A reference population for gait scores (docs/scores.md): built from the batch results of
typical subjects or imported from a lab's normative CSV, kept as a versioned JSON file, and
read back validated, every error naming the file and the key at fault.

The reference of a variable (a curve column of ``cycle_curves``: ``LKnee_flexion``,
``Pelvis_tilt``) and side is, at each of the cycle's 101 points, the mean and sample SD over the
reference subjects of each subject's mean cycle, and n. Each reference subject is also scored
against the reference of the others (leave one out): the distribution a subject's scores are
read against as z.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocaplab.shared.errors import DataFileError, ReferencePopulationError
from mocaplab.shared.names import trial_type as type_of_trial

from ..analysis.stats import SPATIOTEMPORAL, mean_sd_n
from ..numerics.gait import cadence_steps_per_min
from ..numerics.scores import gps, gvs, leave_one_out
from .names import kinematics_subject
from .workbook import check_subject_id, read_sheet_rows
from .xlsx import regular_file_size

REFERENCE_SCHEMA = "mocaplab-reference"
VERSION = 1
MIN_SUBJECTS = 5                 # fewer typical walkers give no SD worth a z
POINTS = 101
MAX_REFERENCE_MB = 50.0
SIDES = ("L", "R")
# Baker's nine variables per side, in the default lab's names ({S}: the side's letter)
GPS_VARIABLES = ("Pelvis_tilt", "Pelvis_obliquity", "Pelvis_rotation", "{S}Hip_flexion",
                 "{S}Hip_abduction", "{S}Hip_rotation", "{S}Knee_flexion", "{S}Ankle_flexion",
                 "{S}Foot_progression")



def side_variables(templates: tuple[str, ...], side: str) -> list[str]:
    return [v.replace("{S}", side) for v in templates]


@dataclass
class Reference:
    """A reference population of one trial type (see the module's doc)."""

    lab: str
    trial_type: str
    gps_variables: tuple[str, ...]
    subjects: tuple[str, ...] = ()
    curves: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = \
        field(default_factory=dict)
    spatiotemporal: dict[tuple[str, str], tuple[float, float, int]] = field(default_factory=dict)
    loo_gvs: dict[tuple[str, str], list[float]] = field(default_factory=dict)
    loo_gps: dict[str, list[float]] = field(default_factory=dict)

    def scored(self, side: str) -> list[str]:
        return side_variables(self.gps_variables, side)


# -- a subject's mean cycles from its kinematics workbook -------------------------------------

def subject_cycles(path: Path, trial_type: str, *, max_mb: float = 500.0,
                   rows: dict[str, list[list[Any]]] | None = None
                   ) -> tuple[str, dict[tuple[str, str], np.ndarray], dict[tuple[str, str], float]]:
    """A subject's mean cycle ``(101,)`` of every variable and side over its cycles of
    ``trial_type`` (each joint of a side on that side's cycles), and its mean spatio-temporal
    parameters, from ``<subject>_kinematics.xlsx``'s ``cycle_curves`` and ``gait_cycles``
    (``rows``: those sheets already read)."""
    sid = kinematics_subject(path)
    if sid is None:
        raise ReferencePopulationError("not a kinematics workbook (<subject>_kinematics.xlsx)",
                             path=str(path))
    check_subject_id(sid, where=str(path))
    if rows is None:
        rows = read_sheet_rows(path, ["cycle_curves", "gait_cycles"], max_mb=max_mb)
    variables, stacks = cycle_rows(rows.get("cycle_curves"), trial_type, path)
    means = side_means(stacks, variables)
    if not means:
        raise ReferencePopulationError(f"no complete {trial_type} cycle", path=str(path))
    return sid, means, _spatiotemporal(rows.get("gait_cycles"), trial_type)


def cycle_rows(sheet: list[list[Any]] | None, trial_type: str, path: Path
               ) -> tuple[list[str], dict[str, list[np.ndarray]]]:
    """The ``cycle_curves`` sheet's variables, and each side's cycles ``(101, variables)`` of
    ``trial_type``, in the sheet's order; refused, naming the file, when the sheet is missing
    or not laid out as the batch writes it."""
    if not sheet or len(sheet) < 2:
        raise ReferencePopulationError("no gait cycles (its cycle_curves sheet is missing or empty)",
                             path=str(path))
    header = [str(h) for h in sheet[0]]
    if header[:4] != ["trial", "side", "cycle", "percent"]:
        raise ReferencePopulationError("cycle_curves does not start with trial, side, cycle, percent",
                             path=str(path), sheet="cycle_curves", cell="A1")
    variables = header[4:]
    width = len(variables)
    stacks: dict[str, list[np.ndarray]] = {s: [] for s in SIDES}
    body = [row for row in sheet[1:] if row and row[0] is not None]
    cells = [list(row[4:4 + width]) + [None] * (width - len(row[4:4 + width])) for row in body]
    kinds = set(map(type, (v for r in cells for v in r)))
    if kinds <= {float, int, type(None)}:  # numbers and blanks (None: NaN), all at once
        values = np.array(cells, dtype=float).reshape(len(body), width)
    else:                                  # a text or a flag is no number: NaN, as number()
        values = np.array([[number(v) for v in r] for r in cells], dtype=float).reshape(
            len(body), width)
    keys = [(row[0], row[1], row[2]) for row in body]
    starts = [i for i in range(len(keys)) if i == 0 or keys[i] != keys[i - 1]]
    for a, b in zip(starts, starts[1:] + [len(keys)]):
        trial, side, cycle = keys[a]
        if of_trial_type(trial, trial_type) and side in stacks:
            if b - a != POINTS:
                raise ReferencePopulationError(f"cycle {cycle} of trial {trial!r} has {b - a} points, "
                                     f"not {POINTS}", path=str(path), sheet="cycle_curves")
            stacks[side].append(values[a:b])
    return variables, stacks


def side_means(stacks: dict[str, list[np.ndarray]], names: list[str]
               ) -> dict[tuple[str, str], np.ndarray]:
    """Each side's mean cycle of each variable from its cycles ``(101, len(names))``, the
    variables with no value left out."""
    out: dict[tuple[str, str], np.ndarray] = {}
    for side, cycles in stacks.items():
        if not cycles:
            continue
        m = mean_sd_n(np.stack(cycles))[0]
        for j, v in enumerate(names):
            if np.isfinite(m[:, j]).any():
                out[(v, side)] = m[:, j]
    return out


def of_trial_type(trial: Any, kind: str) -> bool:
    """Whether the trial named ``trial`` is of type ``kind`` (as the batch groups trials)."""
    return type_of_trial(str(trial)).lower() == kind.lower()


def number(v: Any) -> float:
    """A sheet's cell as a number: NaN for a blank or text."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _spatiotemporal(rows: list[list[Any]] | None, trial_type: str) -> dict[tuple[str, str], float]:
    if not rows or len(rows) < 2:
        return {}
    header = [str(h) for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    values: dict[tuple[str, str], list[float]] = {}
    for row in rows[1:]:
        if not of_trial_type(row[col["trial"]], trial_type):
            continue
        side = row[col["side"]]
        stride = number(row[col["stride_time_s"]])
        derived = {"cadence_steps_per_min": cadence_steps_per_min(stride),
                   "stance_pct": number(row[col["foot_off_pct"]])}
        for name in SPATIOTEMPORAL:
            v = derived[name] if name in derived else number(row[col[name]])
            values.setdefault((name, side), []).append(v)
    return {k: float(mean_sd_n(np.array(v))[0]) for k, v in values.items()
            if np.isfinite(v).any()}


# -- building ----------------------------------------------------------------------------------

def build_reference(workbooks: list[Path], *, trial_type: str, lab: str,
                    gps_variables: tuple[str, ...] = GPS_VARIABLES, max_mb: float = 500.0
                    ) -> tuple[Reference, list[str]]:
    """The reference of the subjects of ``workbooks`` (kinematics workbooks), and the notes on
    those left out. Refused below :data:`MIN_SUBJECTS` subjects, or when the subjects do not
    share the variables the scores need (a reference from another lab's layout)."""
    subjects: list[tuple[str, dict, dict]] = []
    notes: list[str] = []
    for path in workbooks:
        try:
            subjects.append(subject_cycles(path, trial_type, max_mb=max_mb))
        except DataFileError as exc:
            notes.append(f"{exc}; left out")
    ids = [s for s, _, _ in subjects]
    dupes = sorted({s for s in ids if ids.count(s) > 1})
    if dupes:
        raise ReferencePopulationError(f"subject {dupes[0]!r} comes twice; a reference counts each "
                             f"subject once")
    if len(subjects) < MIN_SUBJECTS:
        raise ReferencePopulationError(
            f"{len(subjects)} subject(s) with {trial_type} cycles; a reference needs at least "
            f"{MIN_SUBJECTS} (a batch finds cycles only where its lab has a [gait] section "
            f"listing {trial_type!r} in gait.trial_types, docs/gait.md)")
    ref = Reference(lab, trial_type.lower(), tuple(gps_variables), tuple(ids))
    for side in SIDES:
        for v in ref.scored(side):
            lacking = [sid for sid, curves, _ in subjects if (v, side) not in curves]
            if lacking:
                raise ReferencePopulationError(f"variable {v!r} ({side} cycles) is missing for subject "
                                     f"{lacking[0]!r}: the reference's subjects do not share the "
                                     f"lab layout the scores need (gait.segments, the joints)")
    keys = sorted({k for _, curves, _ in subjects for k in curves})
    for key in keys:
        have = [curves[key] for _, curves, _ in subjects if key in curves]
        if len(have) < 2:
            continue
        ref.curves[key] = mean_sd_n(np.stack(have))
    # leave one out: every subject has every scored variable (checked above)
    scored = {side: [(v, side) for v in ref.scored(side)] for side in SIDES}
    for side, items in scored.items():
        per = np.stack([[curves[k] for k in items] for _, curves, _ in subjects])   # (n, v, 101)
        loo = leave_one_out(per)                                                   # (n, v)
        for k, key in enumerate(items):
            ref.loo_gvs[key] = loo[:, k].tolist()
        ref.loo_gps[side] = gps(loo).tolist()
    ref.loo_gps["overall"] = [overall_gps({k: ref.loo_gvs[k][i] for k in ref.loo_gvs},
                                          ref.gps_variables) for i in range(len(subjects))]
    for key in sorted({k for _, _, st in subjects for k in st}):
        given = np.array([st.get(key, math.nan) for _, _, st in subjects])
        given = given[np.isfinite(given)]
        if len(given) >= 2:
            ref.spatiotemporal[key] = (float(given.mean()), float(given.std(ddof=1)), len(given))
    return ref, notes


def overall_gps(scores: dict[tuple[str, str], float], templates: tuple[str, ...]) -> float:
    """The overall GPS: the root mean square of both sides' GVS with each variable shared by
    the sides (the pelvis's) counted once, as the mean square of its two sides' GVS."""
    squares = []
    for t in templates:
        sides = [scores[(t.replace("{S}", s), s)] for s in SIDES]
        if "{S}" in t:
            squares += [g * g for g in sides]
        else:
            squares.append(0.5 * (sides[0] ** 2 + sides[1] ** 2))
    return math.sqrt(sum(squares) / len(squares))


# -- scoring ------------------------------------------------------------------------------------

def score(curves: dict[tuple[str, str], np.ndarray], ref: Reference, *, where: str
          ) -> list[tuple[str, str, float, float]]:
    """A subject's scores against ``ref``: ``(side, variable, gvs_deg, z)`` for each scored
    variable and side, then ``GPS`` per side and ``GPS_overall`` (side ``both``). Raises
    :class:`ReferencePopulationError` naming the variable the subject or the reference lacks."""
    rows: list[tuple[str, str, float, float]] = []
    values: dict[tuple[str, str], float] = {}
    for side in SIDES:
        side_scores = []
        for v in ref.scored(side):
            key = (v, side)
            if key not in curves:
                raise ReferencePopulationError(f"no {side} cycle gives variable {v!r}", path=where)
            if key not in ref.curves:
                raise ReferencePopulationError(f"the reference has no variable {v!r} ({side} cycles)",
                                     path=where)
            g = float(gvs(curves[key], ref.curves[key][0]))
            values[key] = g
            side_scores.append(g)
            rows.append((side, v, g, _z(g, ref.loo_gvs.get(key))))
        total = float(gps(np.array(side_scores)))
        rows.append((side, "GPS", total, _z(total, ref.loo_gps.get(side))))
    overall = overall_gps(values, ref.gps_variables)
    rows.append(("both", "GPS_overall", overall, _z(overall, ref.loo_gps.get("overall"))))
    return rows


def result_cycles(result, trial_type: str) -> dict[tuple[str, str], np.ndarray]:
    """A subject's mean cycle of every variable and side from its batch result in memory, as
    :func:`subject_cycles` reads them from its kinematics workbook."""
    from ..config import COMPONENTS

    stacks: dict[str, list[np.ndarray]] = {s: [] for s in SIDES}
    names: list[str] = []
    for tr in result.trials:
        g = tr.gait
        if g is None or not g.cycles or tr.trial_type.lower() != trial_type.lower():
            continue
        joints = [f"{j}_{c}" for j in result.joints for c in COMPONENTS]
        seg = list(g.segment_names) if g.segment_curves is not None else []
        names = joints + seg
        for i, c in enumerate(g.cycles):
            parts = [g.curves[i].reshape(POINTS, -1)]
            if seg:
                parts.append(g.segment_curves[i])
            if c.side in stacks:
                stacks[c.side].append(np.concatenate(parts, axis=1))
    return side_means(stacks, names)


def score_subject(result, ref: Reference, *, where: str) -> None:
    """Score a subject's batch result against ``ref`` into ``result.scores`` (rows
    ``trial_type, side, variable, gvs_deg, z``); a subject that cannot be scored gets that as a
    failure of its trial type, one line."""
    curves = result_cycles(result, ref.trial_type)
    if not curves:
        result.failures.append((ref.trial_type, f"{where}: scores: no complete "
                                                f"{ref.trial_type} cycle to score"))
        return
    try:
        result.scores = [(ref.trial_type, *row) for row in score(curves, ref, where=where)]
    except ReferencePopulationError as exc:
        result.failures.append((ref.trial_type, f"scores: {exc}"))


def _z(value: float, distribution: list[float] | None) -> float:
    if not distribution or len(distribution) < 2:
        return math.nan
    d = np.asarray(distribution, dtype=float)
    sd = float(d.std(ddof=1))
    return (value - float(d.mean())) / sd if sd > 0 else math.nan


# -- the file -----------------------------------------------------------------------------------

def _floats(values: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, dtype=float)]


def write_reference(path: str | Path, ref: Reference) -> None:
    """The reference as JSON, written under a temporary name and moved into place."""
    doc = {
        "schema": REFERENCE_SCHEMA, "version": VERSION, "lab": ref.lab, "trial_type": ref.trial_type,
        "points": POINTS, "subjects": list(ref.subjects), "gps_variables": list(ref.gps_variables),
        "curves": [{"variable": v, "side": s, "mean": _floats(m), "sd": _floats(sd),
                    "n": [int(x) for x in n]} for (v, s), (m, sd, n) in ref.curves.items()],
        "spatiotemporal": [{"parameter": p, "side": s, "mean": m, "sd": sd, "n": n}
                           for (p, s), (m, sd, n) in ref.spatiotemporal.items()],
        "leave_one_out": {"gvs": [{"variable": v, "side": s, "values": vals}
                                  for (v, s), vals in ref.loo_gvs.items()],
                          "gps": ref.loo_gps},
    }
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(doc, allow_nan=False, indent=1), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:                 # no such folder, a file where a folder is, no room
        raise ReferencePopulationError(f"cannot write the reference "
                                       f"({getattr(exc, 'strerror', None) or exc})",
                                       path=str(path)) from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass                            # its folder is not there: nor is it


class _Doc:
    """Typed access to the reference JSON, errors naming the file and the key."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, why: str) -> ReferencePopulationError:
        return ReferencePopulationError(f"{key}: {why}", path=str(self.path))

    def get(self, obj: Any, key: str, kind: type | tuple, where: str) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            raise self.fail(f"{where}{key}", "is required")
        v = obj[key]
        if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
            raise self.fail(f"{where}{key}", f"must be {getattr(kind, '__name__', kind)}")
        return v

    def numbers(self, obj: Any, key: str, where: str, *, length: int | None = None,
                nullable: bool = False) -> np.ndarray:
        v = self.get(obj, key, list, where)
        if length is not None and len(v) != length:
            raise self.fail(f"{where}{key}", f"must hold {length} numbers, it holds {len(v)}")
        for x in v:
            if x is None and nullable:
                continue
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise self.fail(f"{where}{key}", f"{x!r} is not a finite number")
        return np.array([math.nan if x is None else x for x in v], dtype=float)


def read_reference(path: str | Path) -> Reference:
    """A reference file, validated (see :func:`write_reference`)."""
    path = Path(path)
    try:
        size = regular_file_size(path)
    except (OSError, ValueError) as exc:
        raise ReferencePopulationError(f"cannot read: {exc}", path=str(path)) from None
    if size > MAX_REFERENCE_MB * 1e6:
        raise ReferencePopulationError(f"is {size / 1e6:.0f} MB, above a reference's {MAX_REFERENCE_MB:g} MB",
                             path=str(path))
    def no_constant(name: str):
        raise ValueError(f"{name} is not a number a reference holds")

    try:
        raw = json.loads(path.read_text(encoding="utf-8"), parse_constant=no_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise ReferencePopulationError(f"not a reference file (not JSON: {exc})", path=str(path)) from None
    d = _Doc(path)
    if not isinstance(raw, dict) or raw.get("schema") != REFERENCE_SCHEMA:
        raise ReferencePopulationError(f"not a reference file (schema is not {REFERENCE_SCHEMA!r})",
                                       path=str(path))
    version = d.get(raw, "version", int, "")
    if version != VERSION:
        raise d.fail("version", f"{version} is not a version this mocaplab reads ({VERSION})")
    if d.get(raw, "points", int, "") != POINTS:
        raise d.fail("points", f"must be {POINTS}")
    templates = tuple(d.get(raw, "gps_variables", list, ""))
    if not templates or not all(isinstance(t, str) and t for t in templates):
        raise d.fail("gps_variables", "must list the scored variables")
    ref = Reference(str(d.get(raw, "lab", str, "")), str(d.get(raw, "trial_type", str, "")),
                    templates, tuple(str(s) for s in d.get(raw, "subjects", list, "")))
    for i, c in enumerate(d.get(raw, "curves", list, "")):
        where = f"curves[{i}]."
        v, s = d.get(c, "variable", str, where), d.get(c, "side", str, where)
        if s not in SIDES:
            raise d.fail(f"{where}side", f"{s!r} is not L or R")
        ref.curves[(v, s)] = (d.numbers(c, "mean", where, length=POINTS, nullable=True),
                              d.numbers(c, "sd", where, length=POINTS, nullable=True),
                              d.numbers(c, "n", where, length=POINTS).astype(int))
    for i, c in enumerate(d.get(raw, "spatiotemporal", list, "")):
        where = f"spatiotemporal[{i}]."
        ref.spatiotemporal[(d.get(c, "parameter", str, where), d.get(c, "side", str, where))] = (
            float(d.get(c, "mean", (int, float), where)), float(d.get(c, "sd", (int, float), where)),
            int(d.get(c, "n", int, where)))
    loo = d.get(raw, "leave_one_out", dict, "")
    for i, c in enumerate(d.get(loo, "gvs", list, "leave_one_out.")):
        where = f"leave_one_out.gvs[{i}]."
        ref.loo_gvs[(d.get(c, "variable", str, where), d.get(c, "side", str, where))] = \
            d.numbers(c, "values", where).tolist()
    for key, vals in d.get(loo, "gps", dict, "leave_one_out.").items():
        ref.loo_gps[str(key)] = d.numbers({"v": vals}, "v", f"leave_one_out.gps.{key}").tolist()
    for side in SIDES:
        for v in ref.scored(side):
            if (v, side) not in ref.curves:
                raise d.fail("curves", f"has no {v!r} ({side} cycles), which gps_variables scores")
    return ref


def import_normative(path: str | Path, *, lab: str, trial_type: str,
                     gps_variables: tuple[str, ...] = GPS_VARIABLES) -> Reference:
    """A reference from a lab's normative data in CSV (docs/scores.md): a header ``variable,
    side, percent, mean, sd, n`` and a row per variable, side and point (0 to 100 in steps of 1,
    or of 2: then interpolated to 1). Such a reference has no leave-one-out distribution, so its
    scores carry no z."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReferencePopulationError(f"cannot read: {exc}", path=str(path)) from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    want = ["variable", "side", "percent", "mean", "sd", "n"]
    if header is None or [h.strip() for h in header] != want:
        raise ReferencePopulationError(f"the header must be {','.join(want)}", path=str(path),
                             cell="row 1")
    table: dict[tuple[str, str], dict[float, tuple[float, float, int]]] = {}
    for r, row in enumerate(reader, start=2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            v, s, pct, mean, sd, n = (c.strip() for c in row)
            point = (float(pct), float(mean), float(sd), int(n))
        except ValueError:
            raise ReferencePopulationError("expected variable, side, percent, mean, sd, n", path=str(path),
                                 cell=f"row {r}") from None
        if s not in SIDES or not all(math.isfinite(x) for x in point[:3]):
            raise ReferencePopulationError(f"side {s!r} or a number is not valid", path=str(path),
                                 cell=f"row {r}")
        table.setdefault((v, s), {})[point[0]] = point[1:]
    ref = Reference(lab, trial_type.lower(), tuple(gps_variables), ())
    grid = np.arange(POINTS, dtype=float)
    for key, pts in table.items():
        percents = np.array(sorted(pts))
        if percents[0] != 0 or percents[-1] != 100 or len(percents) not in (51, 101):
            raise ReferencePopulationError(f"{key[0]} ({key[1]}): its points must run from 0 to 100 % in "
                                 f"steps of 1 or 2", path=str(path))
        vals = np.array([pts[p] for p in percents])
        ref.curves[key] = (np.interp(grid, percents, vals[:, 0]), np.interp(grid, percents, vals[:, 1]),
                           np.full(POINTS, int(vals[:, 2].min())))
    for side in SIDES:
        for v in ref.scored(side):
            if (v, side) not in ref.curves:
                raise ReferencePopulationError(f"has no {v!r} ({side}), which the scores need",
                                     path=str(path))
    return ref
