"""The clinical gait report of one subject (docs/report.md): its kinematics workbook against a
reference population, as a self-contained HTML page and a PDF.

The figures are laid out once (:mod:`.charts`) and written twice: as inline SVG into the HTML,
which opens offline from a file (no script, no link, no font or image fetched), and onto the
pages of the PDF, drawn by ReportLab.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from mocaplab.shared.errors import DataFileError, ReferencePopulationError, shown
from mocaplab.shared.names import SUBJECT_ID_RULE, is_subject_id

from ..formats.names import kinematics_subject
from ..formats.reference import SIDES, Reference, cycle_rows, number, of_trial_type, score, subject_cycles
from ..formats.workbook import read_kinematics_workbook, read_sheet_rows
from ..formats.xlsx import atomic_path
from .charts import (
    PRINT,
    SCREEN,
    Bars,
    draw_pdf,
    layout_bars,
    layout_grid,
    paragraph_prims,
    table_prims,
    to_svg,
)
from .content import ReportData
from .figures import (
    A4,
    KINETIC_JOINTS,
    MARGIN,
    SCREEN_WIDTH,
    SIGNS,
    grid_svg,
    kinematics_figure,
    kinetics_figure,
    legend,
    map_figure,
)
from .labels import PLAIN_SIDES, parameter_name, score_name

# the PDF: the tables of the subject and its spatio-temporal parameters with the legend; the MAP
# and the scores; the kinematics; the kinetics where there are; events, data quality, settings
PAGES_WITHOUT_KINETICS = 4
PAGES_WITH_KINETICS = 5
PAGE_ROWS = {"subject": 16, "spatiotemporal": 14, "scores": 21, "events": 24, "quality": 16,
             "settings": 24}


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


CSS = """body{font-family:sans-serif;font-size:16px;margin:1em auto;padding:0 1em;
max-width:1140px}table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}
td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}th{background:#eee}
figure{margin:1em 0}svg{display:block;width:100%;height:auto}figcaption{font-size:0.9em;
margin:0.3em 0}h2{margin-top:1.5em}.legend{font-size:0.9em;max-width:60em}
.legend p{margin:0.3em 0}"""


def _sections(data: ReportData) -> dict[str, tuple[list[str], list[list[Any]]]]:
    trials = sorted({str(r[0]) for r in data.cycles})
    quality = [r for r in data.quality if any(number(v) > 0 for v in r[2:])]
    info = [[k, v] for k, v in sorted(data.info.items()) if not isinstance(v, (dict, list))]
    return {
        "subject": (["Key", "Value"], [["subject", data.subject], *info,
                                       ["trial type", data.trial_type],
                                       ["trials", ", ".join(trials)],
                                       ["cycles", f"{sum(r[1] == 'L' for r in data.cycles)} left, "
                                                  f"{sum(r[1] == 'R' for r in data.cycles)} right"]]),
        "spatiotemporal": (["Parameter", "Side", "Subject", "Reference mean", "Reference SD",
                            "z"],
                           [[parameter_name(p), PLAIN_SIDES.get(side, side), *rest]
                            for p, side, *rest in data.spatio]),
        "scores": (["Side", "Variable", "GVS (deg)", "z"],
                   [[PLAIN_SIDES.get(side, side), score_name(v), g, z]
                    for side, v, g, z in data.scores]),
        "events": (["Trial", "Side", "Event", "Frame", "Time (s)", "Source"], data.events),
        "quality": (["Trial", "Marker", "Missing", "Error points", "Rigid fit", "Spline",
                     "Left missing"], quality),
        "settings": (["Key", "Value"], data.settings),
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
    bars = map_figure(data, ref)
    bars_screen = (SCREEN_WIDTH, 460.0)
    figures = [("map", to_svg(layout_bars(bars, 0, 0, *bars_screen, SCREEN), *bars_screen)),
               ("kinematics", grid_svg(kinematics_figure(data, ref, SCREEN), SCREEN))]
    if data.kinetics:
        figures.append(("kinetics", grid_svg(kinetics_figure(data, SCREEN), SCREEN)))
    titles = {"map": "Movement Analysis Profile and Gait Profile Score",
              "kinematics": "Kinematics", "kinetics": "Kinetics"}
    captions = {
        "map": "Left red, right green, both sides grey.",
        "kinematics": (f"Every cycle of the subject, left red and right green, over the "
                       f"reference's mean +- 1 SD in grey (n = {len(ref.subjects)}); each side's "
                       f"mean foot off dashed. Each panel's range is fixed (docs/report.md)."),
        "kinetics": ("The cycles whose foot strike a force plate measured, left red and right "
                     "green, over the published normal mean +- 1 SD in grey (Schwartz et al. "
                     "2008, typically developing children at free speed). " + SIGNS)}
    parts = [f"<h1>Gait report: {_html(data.subject)}</h1>",
             "<h2>Subject and session</h2>", _table(*sections["subject"]),
             "<h2>Spatio-temporal parameters against the reference</h2>",
             _table(*sections["spatiotemporal"])]
    for name, svg in figures:
        parts += [f"<h2>{titles[name]}</h2>",
                  f'<figure id="figure-{name}" data-figure="{name}">{svg}'
                  f"<figcaption>{_html(captions[name])}</figcaption></figure>"]
        if name == "map":
            parts.append('<div class="legend">' + "".join(
                f"<p>{_html(t)}</p>" for t in legend(ref)) + "</div>")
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
        _pdf(tmp, data, ref, sections, bars)
    return html_path, pdf_path


def _pdf(path: Path, data: ReportData, ref: Reference, sections: dict, bars: Bars) -> None:
    """The PDF's pages (docs/report.md), drawn with ReportLab."""
    from reportlab.pdfgen.canvas import Canvas

    c = Canvas(str(path), pagesize=A4, pageCompression=1)
    c.setTitle(f"Gait report {shown(data.subject)}")
    c.setCreator("mocaplab")
    top = A4[1] - MARGIN
    width = A4[0] - 2 * MARGIN
    _table_page(c, f"Gait report: {data.subject}", sections, ("subject", "spatiotemporal"),
                notes=["What the scores mean", *legend(ref)])
    prims = layout_bars(bars, 0, 0, width, 380.0, PRINT)
    table, _ = _page_table(sections, "scores", 392.0, width)
    draw_pdf(c, prims + table, MARGIN, top)
    c.showPage()
    title, cells, w, h = kinematics_figure(data, ref)
    draw_pdf(c, layout_grid(title, cells, w, h), MARGIN, top)
    c.showPage()
    if data.kinetics:
        title, cells, w, h = kinetics_figure(data)
        prims = layout_grid(title, cells, w, h)
        text, _ = paragraph_prims(SIGNS, 0.0, h + 8.0, width)
        draw_pdf(c, prims + text, MARGIN, top)
        c.showPage()
    _table_page(c, f"{data.subject}: events, data quality and settings", sections,
                ("events", "quality", "settings"))
    c.save()


def _page_table(sections: dict, key: str, y: float, width: float) -> tuple[list, float]:
    """Table ``key`` at ``y`` on a PDF page, cut at :data:`PAGE_ROWS` rows with a line saying
    how many more the HTML holds, and the height it takes."""
    header, rows = sections[key]
    shown = rows[:PAGE_ROWS[key]]
    name = key.replace("spatiotemporal", "spatio-temporal").capitalize()
    if len(rows) > len(shown):
        name += f" (the first {len(shown)} of {len(rows)}; all in the HTML report)"
    return table_prims(name, header, [[_fmt(v) for v in r] for r in shown], 0.0, y, width)


def _table_page(c, title: str, sections: dict, keys: tuple[str, ...],
                notes: list[str] | None = None) -> None:
    """An A4 page of tables, each cut at :data:`PAGE_ROWS` rows with a line saying how many
    more the HTML holds, then ``notes`` (a heading and its paragraphs)."""
    width = A4[0] - 2 * MARGIN
    prims = [("text", 0.0, 14.0, title, 13.0, "start", True, 0)]
    y = 28.0
    for key in keys:
        table, height = _page_table(sections, key, y, width)
        prims += table
        y += height
    if notes:
        prims.append(("text", 0.0, y + 16.0, notes[0], 9.5, "start", True, 0))
        y += 20.0
        for text in notes[1:]:
            lines, height = paragraph_prims(text, 0.0, y, width, 8.0)
            prims += lines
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

