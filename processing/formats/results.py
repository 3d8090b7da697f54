"""The batch stage's result files (docs/workbooks.md, "Results"): per-subject kinematics workbooks,
``population.xlsx`` and the tidy ``results.csv``."""

from __future__ import annotations

import io
import logging
import re
from pathlib import Path

import numpy as np

from ..analysis.pipeline import SubjectResult, TrialResult
from ..analysis.stats import Population, percent_axis
from ..config import COMPONENTS, LabConfig
from ..numerics.signal import MAX_CUTOFF_FRACTION
from .xlsx import SheetWriter, atomic_path

log = logging.getLogger(__name__)

CSV_HEADER = "subject,trial,frame,time_s,joint,component,angle,velocity,acceleration\n"
KINETICS_CSV_HEADER = "subject,trial,frame,time_s,joint,quantity,value\n"
KINETIC_QUANTITIES = tuple(f"moment_{c}" for c in COMPONENTS) + ("power",)
_NAN_FIELD = re.compile(r"(?<=,)nan(?=[,\n])")


def settings_rows(config: LabConfig, version: str) -> list[tuple[str, object]]:
    """What was used: convention, signs, filter, differentiation, gap limits, lab, version. A
    filter is applied where a trial's rate allows it (at most 40 % of the rate,
    :func:`~mocaplab.processing.numerics.signal.cutoff_problem`); the trials it was not are
    each named by a row of their own (:func:`trial_settings_rows`)."""
    f = config.filter
    rule = f"where at most {MAX_CUTOFF_FRACTION:.0%} of a trial's frame rate, else see filter_<trial>"
    rows: list[tuple[str, object]] = [
        ("convention", config.convention),
        ("filter", f"butterworth zero-lag order {f.order} cutoff {f.cutoff_hz:g} Hz, {rule}"
         if f.enabled else "none"),
        ("differentiation", config.derivatives.method),
        ("max_gap_s", config.preprocessing.max_gap_s),
        ("rigidity_tol_mm", config.preprocessing.rigidity_tol_mm),
        ("error_points", config.preprocessing.error_points),
        ("lab", config.name),
        ("lab_source", config.source),
        ("software", f"mocaplab {version}"),
    ]
    rows += [(f"signs_{j.name}", " ".join(f"{s:+g}" for s in j.signs)) for j in config.joints]
    rows += [(f"hip_offset_mm_{s.name}", " ".join(f"{v:g}" for v in s.hip_offset_mm))
             for s in config.anthropometry.sides]
    k = config.kinetics
    if k is not None:              # docs/kinetics.md section 5
        rows += [("kinetics_threshold_n", k.threshold_n),
                 ("kinetics_filter", f"butterworth zero-lag order 4 cutoff {k.cutoff_hz:g} Hz, "
                                     f"markers and forces, where at most "
                                     f"{MAX_CUTOFF_FRACTION:.0%} of their rate, else see "
                                     f"kinetics_filter_<trial>"),
                 ("kinetics_resolution", k.resolution), ("kinetics_up", k.up),
                 ("kinetics_table", "de Leva 1996 " + " ".join(
                     f"{s.name}={s.table}" for s in k.segments))]
    return rows


def trial_settings_rows(tr: TrialResult) -> list[tuple[str, object]]:
    """The settings a trial had otherwise than the lab asks: each filter its rate left out,
    ``<setting>_<trial>`` and why."""
    return [(f"{key}_{tr.name}", why) for key, why in tr.unfiltered.items()]


def trial_columns(joints: tuple[str, ...], tr: TrialResult | None = None) -> list[str]:
    """A trial sheet's header: ``time_s``, angle, velocity and acceleration per joint and
    component, then the trial's kinetics where it has them (docs/kinetics.md)."""
    cols = ["time_s"]
    for j in joints:
        for c in COMPONENTS:
            cols += [f"{j}_{c}", f"{j}_{c}_vel", f"{j}_{c}_acc"]
    if tr is not None and tr.kinetics is not None:
        cols += tr.kinetics.columns()
    return cols


def trial_matrix(tr: TrialResult) -> np.ndarray:
    """The numbers under :func:`trial_columns`."""
    n = len(tr.time_s)
    stacked = np.stack([tr.angles, tr.velocity, tr.acceleration], axis=-1)  # (n, J, 3, 3)
    parts = [tr.time_s, stacked.reshape(n, -1)]
    if tr.kinetics is not None:
        parts.append(tr.kinetics.matrix())
    return np.column_stack(parts)


def _lines(fmt: str, block: np.ndarray) -> str:
    """``block``'s rows as lines of ``fmt``: what ``np.savetxt`` writes, character for
    character, formatted in one operation rather than row by row (three times faster)."""
    return ((fmt + "\n") * len(block)) % tuple(block.ravel().tolist())


def csv_rows(result: SubjectResult) -> str:
    """The subject's part of ``results.csv`` (no header); missing values are empty fields.

    Subject, trial and joint names are validated identifiers, so they need no quoting and cannot
    start a formula.
    """
    buf = io.StringIO()
    for tr in result.trials:
        for j, joint in enumerate(result.joints):
            for c, comp in enumerate(COMPONENTS):
                block = np.column_stack([tr.frame, tr.time_s, tr.angles[:, j, c],
                                         tr.velocity[:, j, c], tr.acceleration[:, j, c]])
                buf.write(_lines(f"{result.subject_id},{tr.name},%d,%.6f,{joint},{comp},"
                                 f"%.6f,%.5f,%.4f", block))
    return _NAN_FIELD.sub("", buf.getvalue())


def kinetics_csv_rows(result: SubjectResult) -> str:
    """The subject's part of ``kinetics.csv`` (no header): per trial with kinetics, frame and
    joint, its moment components (N m/kg) and power (W/kg), one quantity a row."""
    buf = io.StringIO()
    for tr in result.trials:
        k = tr.kinetics
        if k is None:
            continue
        for joint, moment in k.moments.items():
            values = np.column_stack([moment, k.powers[joint]])
            for q, quantity in enumerate(KINETIC_QUANTITIES):
                block = np.column_stack([tr.frame, tr.time_s, values[:, q]])
                buf.write(_lines(f"{result.subject_id},{tr.name},%d,%.6f,{joint},"
                                 f"{quantity},%.6g", block))
    return _NAN_FIELD.sub("", buf.getvalue())


def write_csv_part(path: str | Path, result: SubjectResult) -> Path | None:
    """The subject's part of ``results.csv`` at ``path``, and of ``kinetics.csv`` beside it
    (returned; None for a subject without kinetics)."""
    with atomic_path(path, ".csv") as tmp:
        tmp.write_text(csv_rows(result), encoding="utf-8")
    rows = kinetics_csv_rows(result)
    if not rows:
        return None
    kin = Path(path).with_name(f"{Path(path).stem}.kinetics.csv")
    with atomic_path(kin, ".csv") as tmp:
        tmp.write_text(rows, encoding="utf-8")
    return kin


def join_csv(path: str | Path, parts: list[Path], header: str = CSV_HEADER) -> None:
    """``results.csv`` (or, with its ``header``, ``kinetics.csv``) from the subjects' parts, in
    the order given."""
    with atomic_path(path, ".csv") as tmp, tmp.open("w", encoding="utf-8", newline="") as out:
        out.write(header)
        for p in parts:
            with p.open("r", encoding="utf-8") as fh:
                while chunk := fh.read(1 << 20):
                    out.write(chunk)


def curves_sheet(trial_type: str) -> str:
    """The ``population.xlsx`` sheet of a trial type's whole-trial curves (types are named in
    lower case there; a trial type has room for the prefix: ``mocaplab.shared.names.MAX_TRIAL_TYPE``)."""
    return f"curves_{trial_type.lower()}"


def kinetic_curve_names(joints: tuple[str, ...]) -> list[str]:
    """The kinetic curves of a ``cycles_<type>`` sheet, in its order: each joint's moments,
    then its power."""
    return [f"{j}_{q}" for j in joints for q in KINETIC_QUANTITIES]


def cycles_sheet(trial_type: str) -> str:
    """The ``population.xlsx`` sheet of a trial type's gait-cycle curves."""
    return f"cycles_{trial_type.lower()}"


def band_columns(curve: str) -> tuple[str, str, str]:
    """The mean, SD and n columns of one curve (``RKnee_flexion``) in a band sheet."""
    return f"{curve}_mean", f"{curve}_sd", f"{curve}_n"


def _band_sheet(w: SheetWriter, name: str, joints: tuple[str, ...], mean: np.ndarray,
                sd: np.ndarray, n: np.ndarray, more: tuple | None = None) -> None:
    """A ``percent`` column, then ``<Joint>_<component>_mean``, ``_sd``, ``_n`` of curves
    ``(101, joints, 3)``: the sheets of the whole-trial and the gait-cycle curves; ``more``
    ``(names, mean, sd, n)`` appends further curves ``(101, len(names))`` (a gait cycle's
    moments and powers)."""
    header = ["percent"]
    cols = [percent_axis()]
    for j, joint in enumerate(joints):
        for c, comp in enumerate(COMPONENTS):
            header += band_columns(f"{joint}_{comp}")
            cols += [mean[:, j, c], sd[:, j, c], n[:, j, c]]
    if more is not None:
        for k, curve in enumerate(more[0]):
            header += band_columns(curve)
            cols += [more[1][:, k], more[2][:, k], more[3][:, k]]
    w.numeric_sheet(name, header, np.column_stack(cols))


def read_bands(path: str | Path, sheet: str, curves: list[str], *, max_mb: float = 500.0
               ) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """The mean and SD over the percent axis of each of ``curves`` that a band sheet of
    ``population.xlsx`` holds; None when the sheet is not there. Raises
    :class:`~mocaplab.shared.errors.WorkbookError` for a file that cannot be read."""
    from .workbook import read_sheet_rows

    rows = read_sheet_rows(path, [sheet], max_mb=max_mb).get(sheet)
    if not rows:
        return None
    header = [str(h) for h in rows[0]]
    out = {}
    for curve in curves:
        mean, sd, _ = band_columns(curve)
        if mean in header and sd in header:
            try:
                out[curve] = (_numbers(rows, header.index(mean)), _numbers(rows, header.index(sd)))
            except ValueError as exc:      # a band that cannot be read is left out, said why
                log.warning("%s: sheet %r: the band of %s is left out: %s", path, sheet, curve,
                            exc)
    return out


def _numbers(rows: list, col: int) -> np.ndarray:
    """Column ``col`` of a sheet's data rows as numbers (a blank NaN); raises ``ValueError``
    naming the first cell that holds text."""
    out = np.full(len(rows) - 1, np.nan)
    for i, row in enumerate(rows[1:]):
        v = row[col] if col < len(row) else None
        if v in ("", None):
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"row {i + 2}, column {col + 1} holds {str(v)[:40]!r}, not a number")
        out[i] = v
    return out


def write_population(path: str | Path, pop: Population, failures: list[tuple[str, str, str]],
                     subjects: list[dict], config: LabConfig, version: str) -> None:
    """``population.xlsx``: peak_flexion (Fig. 7), statistics, per_subject, curves_<type>,
    subjects, failures and settings."""
    w = SheetWriter()
    w.sheet("peak_flexion", ["trial_type", "joint", "mean_deg", "sd_deg", "n"], pop.peak_flexion)
    w.sheet("statistics", ["trial_type", "joint", "component", "measure", "mean_deg", "sd_deg",
                           "n"], pop.statistics)
    w.sheet("per_subject", ["subject", "trial_type", "joint", "component", "peak_deg", "min_deg",
                            "rom_deg"], pop.per_subject)
    for t in pop.trial_types:
        _band_sheet(w, curves_sheet(t), pop.joints, pop.curves_mean[t], pop.curves_sd[t],
                    pop.curves_n[t])
    for t in sorted(pop.cycles_mean):
        more = None
        if t in pop.kinetics_mean:        # the moments and powers of the cycles on a plate
            names = kinetic_curve_names(pop.kinetic_joints)
            more = (names, *(a[t].reshape(101, -1) for a in (pop.kinetics_mean, pop.kinetics_sd,
                                                             pop.kinetics_n)))
        _band_sheet(w, cycles_sheet(t), pop.joints, pop.cycles_mean[t], pop.cycles_sd[t],
                    pop.cycles_n[t], more)
    if pop.scores:
        w.sheet("scores", ["subject", "trial_type", "side", "variable", "gvs_deg", "z"],
                pop.scores)
    if pop.spatiotemporal:
        w.sheet("spatiotemporal", ["trial_type", "parameter", "side", "mean", "sd", "n"],
                pop.spatiotemporal)
    keys: list[str] = []
    for s in subjects:
        keys += [k for k in s if k not in keys]
    w.sheet("subjects", keys, ([s.get(k) for k in keys] for s in subjects))
    w.sheet("failures", ["subject", "trial", "error"], failures)
    w.sheet("settings", ["key", "value"], settings_rows(config, version))
    w.save(path)
