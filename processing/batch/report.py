"""The clinical gait report of one subject (docs/report.md): its kinematics workbook against a
reference population, as a self-contained HTML page and a PDF.

The figures are laid out once (:mod:`.charts`) and written twice: as inline SVG into the HTML,
which opens offline from a file (no script, no link, no font or image fetched), and onto the
pages of the PDF, drawn by ReportLab.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocaplab.shared.errors import DataFileError, ReferencePopulationError, shown
from mocaplab.shared.names import SUBJECT_ID_RULE, is_subject_id

from ..formats.names import kinematics_subject
from ..formats.reference import SIDES, Reference, cycle_rows, number, of_trial_type, score, subject_cycles
from ..formats.workbook import read_kinematics_workbook, read_sheet_rows
from ..formats.xlsx import atomic_path
from .charts import Bars, Panel, Series, draw_pdf, layout_bars, layout_grid, table_prims, to_svg

COLOURS = {"L": "#d62728", "R": "#2ca02c"}      # left red, right green, as gait reports draw them
SIDE_NAMES = {"L": "left", "R": "right"}
# the kinematic grid: a row per level, a column per plane (sagittal, coronal, transverse)
GRID = (("Pelvis", ("Pelvis_tilt", "Pelvis_obliquity", "Pelvis_rotation")),
        ("Hip", ("{S}Hip_flexion", "{S}Hip_abduction", "{S}Hip_rotation")),
        ("Knee", ("{S}Knee_flexion", "{S}Knee_abduction", "{S}Knee_rotation")),
        ("Ankle", ("{S}Ankle_flexion", "{S}Ankle_abduction", "{S}Ankle_rotation")),
        ("Foot", (None, None, "{S}Foot_progression")))
PLANES = ("sagittal", "coronal", "transverse")
KINETIC_JOINTS = ("Hip", "Knee", "Ankle")
# the PDF: the tables of the subject, its spatio-temporal parameters and scores; the MAP; the
# kinematics; the kinetics where there are; events, data quality and settings
PAGES_WITHOUT_KINETICS = 4
PAGES_WITH_KINETICS = 5
PAGE_ROWS = {"subject": 16, "spatiotemporal": 14, "scores": 21, "events": 24, "quality": 16,
             "settings": 24}


@dataclass
class ReportData:
    """What the report shows of one subject, read from its kinematics workbook."""

    subject: str
    source: str
    trial_type: str
    info: dict = field(default_factory=dict)
    settings: list[list[Any]] = field(default_factory=list)
    cycles: list[list[Any]] = field(default_factory=list)         # gait_cycles rows
    events: list[list[Any]] = field(default_factory=list)         # events rows
    quality: list[list[Any]] = field(default_factory=list)        # quality rows
    curves: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)   # (k, 101)
    kinetics: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    scores: list[tuple[str, str, float, float]] = field(default_factory=list)
    spatio: list[tuple[str, str, float, float, float, float]] = field(default_factory=list)
    foot_off: dict[str, float] = field(default_factory=dict)


def _rows(sheet: list[list[Any]] | None) -> tuple[list[str], list[list[Any]]]:
    if not sheet:
        return [], []
    return [str(h) for h in sheet[0]], [list(r) for r in sheet[1:]]


REPORT_SHEETS = ["cycle_curves", "gait_cycles", "events", "quality", "settings"]


def report_data(path: str | Path, ref: Reference, *, info: dict | None = None,
                max_mb: float = 500.0, sheets: dict | None = None, trials: list | None = None
                ) -> ReportData:
    """The report's content from ``<subject>_kinematics.xlsx`` scored against ``ref``; the
    batch, which has just written that workbook, gives its ``sheets`` (:data:`REPORT_SHEETS`,
    header first) and its ``trials`` sheets instead of their being read back. Raises
    :class:`ReferencePopulationError` (one line) for a subject that cannot be scored."""
    path = Path(path)
    if sheets is None:
        sheets = read_sheet_rows(path, REPORT_SHEETS, max_mb=max_mb)
    sid, means, spatio = subject_cycles(path, ref.trial_type, max_mb=max_mb, rows=sheets)
    data = ReportData(sid, str(path), ref.trial_type, dict(info or {}))
    data.scores = score(means, ref, where=str(path))
    _, data.settings = _rows(sheets.get("settings"))
    header, rows = _rows(sheets.get("gait_cycles"))
    data.cycles = [r for r in rows if of_trial_type(r[0], ref.trial_type)]
    col = {h: i for i, h in enumerate(header)}
    for side in SIDES:
        offs = [number(r[col["foot_off_pct"]]) for r in data.cycles if r[1] == side]
        offs = [o for o in offs if math.isfinite(o)]
        if offs:
            data.foot_off[side] = float(np.mean(offs))
    _, events = _rows(sheets.get("events"))
    data.events = [r for r in events if of_trial_type(r[0], ref.trial_type)]
    _, data.quality = _rows(sheets.get("quality"))
    variables, stacks = cycle_rows(sheets.get("cycle_curves"), ref.trial_type, path)
    for side, cycles in stacks.items():
        for j, v in enumerate(variables):
            have = [c[:, j] for c in cycles if np.isfinite(c[:, j]).any()]
            if have:
                data.curves[(v, side)] = np.stack(have)
    for (p, side), value in sorted(spatio.items()):
        if (p, side) in ref.spatiotemporal:
            m, sd, _ = ref.spatiotemporal[(p, side)]
            data.spatio.append((p, side, value, m, sd, (value - m) / sd if sd > 0 else math.nan))
    data.kinetics = _kinetic_cycles(path, data, max_mb, trials)
    return data


def _kinetic_cycles(path: Path, data: ReportData, max_mb: float, trials: list | None
                    ) -> dict[tuple[str, str], np.ndarray]:
    """The flexion moment and power of each joint over each cycle whose foot strike a force
    plate gave (docs/kinetics.md), from the trial sheets."""
    plated = {(str(r[0]), r[1], round(number(r[4]), 6)) for r in data.events
              if r[2] == "foot_strike" and r[5] == "force_plate"}
    if not plated:
        return {}
    if trials is None:
        _, trials = read_kinematics_workbook(path, max_mb=max_mb)
    by_name = {t.name: t for t in trials}
    out: dict[tuple[str, str], list[np.ndarray]] = {}
    x = np.linspace(0.0, 1.0, 101)
    for r in data.cycles:
        trial, side, start, end = str(r[0]), r[1], number(r[3]), number(r[4])
        if (trial, side, round(start, 6)) not in plated or trial not in by_name:
            continue
        t = by_name[trial]
        cols = {c: i for i, c in enumerate(t.columns)}
        grid = start + x * (end - start)
        for joint in KINETIC_JOINTS:
            for q in ("moment_flexion", "power"):
                name = f"{side}{joint}_{q}"
                if name in cols:
                    out.setdefault((f"{joint}_{q}", side), []).append(
                        np.interp(grid, t.time_s, t.values[:, cols[name]]))
    return {k: np.stack(v) for k, v in out.items()}


# -- figures ------------------------------------------------------------------------------------

A4 = (595.0, 842.0)                        # points
MARGIN = 36.0


def _band(ref: Reference, template: str) -> tuple[np.ndarray, np.ndarray] | None:
    found = [ref.curves.get((template.replace("{S}", s), s)) for s in SIDES]
    got = [g for g in found if g is not None]
    if not got:
        return None
    return np.mean([g[0] for g in got], axis=0), np.mean([g[1] for g in got], axis=0)


def _lines(curves: np.ndarray | None, side: str) -> list[Series]:
    x = np.arange(101, dtype=float)
    return [] if curves is None else [Series(x, c, COLOURS[side]) for c in curves]


def _offs(data: ReportData) -> list[tuple[float, str]]:
    return [(pct, COLOURS[side]) for side, pct in data.foot_off.items()]


def kinematics_figure(data: ReportData, ref: Reference) -> tuple[str, list, float, float]:
    """The kinematic grid: a row per level, a column per plane."""
    x = np.arange(101, dtype=float)
    cells = []
    for r, (_, templates) in enumerate(GRID):
        row: list[Panel | None] = []
        for c, template in enumerate(templates):
            if template is None:
                row.append(None)
                continue
            band = _band(ref, template)
            series = [s for side in SIDES
                      for s in _lines(data.curves.get((template.replace("{S}", side), side)), side)]
            row.append(Panel(f"{template.replace('{S}', '').replace('_', ' ')} ({PLANES[c]})",
                             series, None if band is None else (x, band[0] - band[1],
                                                                band[0] + band[1]),
                             _offs(data), "% gait cycle" if r >= len(GRID) - 2 else "",
                             "degrees" if c == 0 else ""))
        cells.append(row)
    title = (f"{data.subject}: kinematics over the gait cycle (left red, right green, reference "
             f"mean +- 1 SD grey, foot off dashed)")
    w, h = A4[0] - 2 * MARGIN, A4[1] - 2 * MARGIN
    return title, cells, w, h


def kinetics_figure(data: ReportData) -> tuple[str, list, float, float]:
    cells = []
    for q, unit, what in (("moment_flexion", "N m/kg", "flexion moment"),
                          ("power", "W/kg", "power")):
        cells.append([Panel(f"{joint} {what}",
                            [s for side in SIDES
                             for s in _lines(data.kinetics.get((f"{joint}_{q}", side)), side)],
                            None, _offs(data), "% gait cycle", unit)
                      for joint in KINETIC_JOINTS])
    title = (f"{data.subject}: kinetics on the cycles a force plate measured (internal moments, "
             f"left red, right green)")
    return title, cells, A4[0] - 2 * MARGIN, 420.0


def map_figure(data: ReportData) -> Bars:
    """The Movement Analysis Profile: each variable's GVS per side, then the GPS."""
    by = {(s, v): g for s, v, g, _ in data.scores}
    names = [v[1:] if v[:1] == "L" else v for s, v, _, _ in data.scores
             if s == "L" and v != "GPS"]

    def value(side: str, name: str) -> float:
        return by.get((side, name), by.get((side, side + name), math.nan))

    overall = by.get(("both", "GPS_overall"), math.nan)
    labels = [n.replace("_", " ") for n in names] + ["GPS", "GPS overall"]
    groups = [([value(side, n) for n in names] + [by.get((side, "GPS"), math.nan), math.nan],
               COLOURS[side], SIDE_NAMES[side]) for side in SIDES]
    groups.append(([math.nan] * (len(names) + 1) + [overall], "#666666", "overall"))
    return Bars(f"Movement Analysis Profile: GVS per variable (degrees), GPS {overall:.2f} deg "
                f"overall", labels, groups, "degrees")


def _grid_svg(figure: tuple[str, list, float, float]) -> str:
    title, cells, w, h = figure
    return to_svg(layout_grid(title, cells, w, h), w, h)


# -- the documents ------------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return "" if v is None else str(v)


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{_html(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_html(_fmt(v))}</td>" for v in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


CSS = """body{font-family:sans-serif;margin:2em;max-width:60em}table{border-collapse:collapse;
font-size:0.85em;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}
th{background:#eee}figure{margin:1em 0}svg{max-width:100%;height:auto}h2{margin-top:1.5em}"""


def _sections(data: ReportData) -> dict[str, tuple[list[str], list[list[Any]]]]:
    trials = sorted({str(r[0]) for r in data.cycles})
    quality = [r for r in data.quality if any(number(v) > 0 for v in r[2:])]
    info = [[k, v] for k, v in sorted(data.info.items()) if not isinstance(v, (dict, list))]
    return {
        "subject": (["key", "value"], [["subject", data.subject], *info,
                                       ["trial type", data.trial_type],
                                       ["trials", ", ".join(trials)],
                                       ["cycles", f"{sum(r[1] == 'L' for r in data.cycles)} left, "
                                                  f"{sum(r[1] == 'R' for r in data.cycles)} right"]]),
        "spatiotemporal": (["parameter", "side", "subject", "reference mean", "reference SD", "z"],
                           [list(r) for r in data.spatio]),
        "scores": (["side", "variable", "GVS (deg)", "z"], [list(r) for r in data.scores]),
        "events": (["trial", "side", "event", "frame", "time_s", "source"], data.events),
        "quality": (["trial", "marker", "missing", "error points", "rigid fit", "spline",
                     "left missing"], quality),
        "settings": (["key", "value"], data.settings),
    }


def _html(text: object) -> str:
    """Text of a workbook, as the page shows it: escaped, on one line, no bidi control."""
    return html.escape(shown(text))


def write_report(data: ReportData, ref: Reference, out_dir: str | Path) -> tuple[Path, Path]:
    """``OUT/<subject>_report.html`` and ``OUT/<subject>_report.pdf``."""
    out = Path(out_dir)
    if not is_subject_id(data.subject):    # the name checked is the name the files get
        raise DataFileError(f"subject {data.subject!r} is not a subject id ({SUBJECT_ID_RULE}); "
                            f"no report is written for it", path=str(out))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:                 # a file where the folder is, or in its path
        raise DataFileError(f"cannot make the report folder here "
                            f"({getattr(exc, 'strerror', None) or exc})", path=str(out)) from None
    sections = _sections(data)
    bars = map_figure(data)
    bars_size = (A4[0] - 2 * MARGIN, 300.0)
    figures = [("map", to_svg(layout_bars(bars, 0, 0, *bars_size), *bars_size)),
               ("kinematics", _grid_svg(kinematics_figure(data, ref)))]
    if data.kinetics:
        figures.append(("kinetics", _grid_svg(kinetics_figure(data))))
    titles = {"map": "Movement Analysis Profile and Gait Profile Score",
              "kinematics": "Kinematics", "kinetics": "Kinetics"}
    parts = [f"<h1>Gait report: {_html(data.subject)}</h1>",
             "<h2>Subject and session</h2>", _table(*sections["subject"]),
             "<h2>Spatio-temporal parameters against the reference</h2>",
             _table(*sections["spatiotemporal"])]
    for name, svg in figures:
        parts += [f"<h2>{titles[name]}</h2>",
                  f'<figure id="figure-{name}" data-figure="{name}">{svg}</figure>']
        if name == "map":
            parts.append(_table(*sections["scores"]))
    for key, title in (("events", "Gait events and their sources"),
                       ("quality", "Data quality: samples missing, removed or filled"),
                       ("settings", "Settings")):
        parts += [f"<h2>{title}</h2>", _table(*sections[key])]
    page = ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>Gait report {_html(data.subject)}</title><style>{CSS}</style></head>"
            f"<body>{''.join(parts)}</body></html>")
    html_path = out / f"{data.subject}_report.html"
    with atomic_path(html_path, ".html") as tmp:
        tmp.write_text(page, encoding="utf-8")
    pdf_path = out / f"{data.subject}_report.pdf"
    with atomic_path(pdf_path, ".pdf") as tmp:
        _pdf(tmp, data, ref, sections, bars, bars_size)
    return html_path, pdf_path


def _pdf(path: Path, data: ReportData, ref: Reference, sections: dict, bars: Bars,
         bars_size: tuple[float, float]) -> None:
    """The PDF's pages (docs/report.md), drawn with ReportLab."""
    from reportlab.pdfgen.canvas import Canvas

    c = Canvas(str(path), pagesize=A4, pageCompression=1)
    c.setTitle(f"Gait report {shown(data.subject)}")
    c.setCreator("mocaplab")
    top = A4[1] - MARGIN
    _table_page(c, f"Gait report: {data.subject}", sections,
                ("subject", "spatiotemporal", "scores"))
    draw_pdf(c, layout_bars(bars, 0, 0, *bars_size), MARGIN, top)
    c.showPage()
    title, cells, w, h = kinematics_figure(data, ref)
    draw_pdf(c, layout_grid(title, cells, w, h), MARGIN, top)
    c.showPage()
    if data.kinetics:
        title, cells, w, h = kinetics_figure(data)
        draw_pdf(c, layout_grid(title, cells, w, h), MARGIN, top)
        c.showPage()
    _table_page(c, f"{data.subject}: events, data quality and settings", sections,
                ("events", "quality", "settings"))
    c.save()


def _table_page(c, title: str, sections: dict, keys: tuple[str, ...]) -> None:
    """An A4 page of tables, each cut at :data:`PAGE_ROWS` rows with a line saying how many
    more the HTML holds."""
    width = A4[0] - 2 * MARGIN
    prims = [("text", 0.0, 14.0, title, 13.0, "start", True, 0)]
    y = 28.0
    for key in keys:
        header, rows = sections[key]
        shown = rows[:PAGE_ROWS[key]]
        more = len(rows) - len(shown)
        name = key.replace("spatiotemporal", "spatio-temporal").capitalize()
        if more:
            name += f" (the first {len(shown)} of {len(rows)}; all in the HTML report)"
        table, height = table_prims(name, header, [[_fmt(v) for v in r] for r in shown],
                                    0.0, y, width)
        prims += table
        y += height
    draw_pdf(c, prims, MARGIN, A4[1] - MARGIN)
    c.showPage()


def report(path: str | Path, ref: Reference, out_dir: str | Path, *, info: dict | None = None,
           max_mb: float = 500.0) -> tuple[Path, Path]:
    """The report of ``<subject>_kinematics.xlsx`` against ``ref`` into ``out_dir``."""
    if kinematics_subject(path) is None:
        raise ReferencePopulationError("not a kinematics workbook (<subject>_kinematics.xlsx)",
                             path=str(path))
    return write_report(report_data(path, ref, info=info, max_mb=max_mb), ref, out_dir)


def result_report(path: str | Path, result, config, version: str, ref: Reference,
                  out_dir: str | Path, *, info: dict | None = None) -> tuple[Path, Path]:
    """The report of a subject the batch has just computed and written to ``path``, from its
    result in memory: the same tables, not read back."""
    from ..formats.books import table_headers, trial_rows
    from ..formats.results import settings_rows, trial_columns, trial_matrix, trial_settings_rows
    from ..formats.workbook import KinematicsTrial

    headers = table_headers(config, result.joints)
    rows: dict[str, list] = {k: [] for k in REPORT_SHEETS}
    for tr in result.trials:
        for key, values in trial_rows(tr, result.joints, config).items():
            if key in rows:
                rows[key] += values
    sheets = {k: [headers[k], *v] for k, v in rows.items() if k in headers}
    settings = settings_rows(config, version) + [
        row for tr in result.trials for row in trial_settings_rows(tr)]
    sheets["settings"] = [["key", "value"], *map(list, settings)]
    trials = [KinematicsTrial(tr.name, tr.time_s, tuple(trial_columns(result.joints, tr)[1:]),
                              trial_matrix(tr)[:, 1:]) for tr in result.trials
              if tr.kinetics is not None]
    return write_report(report_data(path, ref, info=info, sheets=sheets, trials=trials), ref,
                        out_dir)

