"""The clinical gait report of one subject (docs/report.md): its kinematics workbook against a
reference population, as a self-contained HTML page and a PDF.

The figures are drawn once with matplotlib (Agg) and written twice: as inline SVG into the
HTML, which opens offline from a file (no script, no link, no font or image fetched), and as
the pages of the PDF, by matplotlib's own PDF backend.
"""

from __future__ import annotations

import html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..formats.names import kinematics_subject
from ..formats.reference import (
    SIDES,
    Reference,
    ReferenceError,
    score,
    subject_cycles,
)
from ..formats.workbook import read_kinematics_workbook, read_sheet_rows
from ..formats.xlsx import atomic_path
from .plots import _pyplot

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


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def report_data(path: str | Path, ref: Reference, *, info: dict | None = None,
                max_mb: float = 500.0) -> ReportData:
    """The report's content from ``<subject>_kinematics.xlsx`` scored against ``ref``.
    Raises :class:`ReferenceError` (one line) for a subject that cannot be scored."""
    path = Path(path)
    sid, means, spatio = subject_cycles(path, ref.trial_type, max_mb=max_mb)
    sheets = read_sheet_rows(path, ["cycle_curves", "gait_cycles", "events", "quality",
                                    "settings"], max_mb=max_mb)
    data = ReportData(sid, str(path), ref.trial_type, dict(info or {}))
    data.scores = score(means, ref, where=str(path))
    _, data.settings = _rows(sheets.get("settings"))
    ttype = ref.trial_type.lower()

    def of_type(trial: Any) -> bool:
        return str(trial).rstrip("0123456789").lower() == ttype

    header, rows = _rows(sheets.get("gait_cycles"))
    data.cycles = [r for r in rows if of_type(r[0])]
    col = {h: i for i, h in enumerate(header)}
    for side in SIDES:
        offs = [_num(r[col["foot_off_pct"]]) for r in data.cycles if r[1] == side]
        offs = [o for o in offs if math.isfinite(o)]
        if offs:
            data.foot_off[side] = float(np.mean(offs))
    _, events = _rows(sheets.get("events"))
    data.events = [r for r in events if of_type(r[0])]
    _, data.quality = _rows(sheets.get("quality"))
    header, rows = _rows(sheets.get("cycle_curves"))
    variables = header[4:]
    per: dict[tuple[str, str], list[list[float]]] = {}
    groups: dict[tuple, list[list[float]]] = {}
    for r in rows:
        if of_type(r[0]) and r[1] in SIDES:
            groups.setdefault((r[0], r[1], r[2]), []).append([_num(v) for v in r[4:]])
    for (_, side, _), pts in groups.items():
        arr = np.array(pts)
        for j, v in enumerate(variables):
            if np.isfinite(arr[:, j]).any():
                per.setdefault((v, side), []).append(arr[:, j])
    data.curves = {k: np.stack(v) for k, v in per.items()}
    for (p, side), value in sorted(spatio.items()):
        if (p, side) in ref.spatiotemporal:
            m, sd, _ = ref.spatiotemporal[(p, side)]
            data.spatio.append((p, side, value, m, sd, (value - m) / sd if sd > 0 else math.nan))
    data.kinetics = _kinetic_cycles(path, data, max_mb)
    return data


def _kinetic_cycles(path: Path, data: ReportData, max_mb: float
                    ) -> dict[tuple[str, str], np.ndarray]:
    """The flexion moment and power of each joint over each cycle whose foot strike a force
    plate gave (docs/kinetics.md), from the trial sheets."""
    plated = {(str(r[0]), r[1], round(_num(r[4]), 6)) for r in data.events
              if r[2] == "foot_strike" and r[5] == "force_plate"}
    if not plated:
        return {}
    _, trials = read_kinematics_workbook(path, max_mb=max_mb)
    by_name = {t.name: t for t in trials}
    out: dict[tuple[str, str], list[np.ndarray]] = {}
    x = np.linspace(0.0, 1.0, 101)
    for r in data.cycles:
        trial, side, start, end = str(r[0]), r[1], _num(r[3]), _num(r[4])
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

def _band(ref: Reference, template: str) -> tuple[np.ndarray, np.ndarray] | None:
    got = [ref.curves.get((template.replace("{S}", s), s)) for s in SIDES]
    got = [g for g in got if g is not None]
    if not got:
        return None
    return np.mean([g[0] for g in got], axis=0), np.mean([g[1] for g in got], axis=0)


def _foot_off(ax, data: ReportData) -> None:
    for side, pct in data.foot_off.items():
        ax.axvline(pct, color=COLOURS[side], lw=0.8, ls="--")


def _cycles(ax, x: np.ndarray, curves: np.ndarray | None, side: str) -> None:
    """Each cycle of one side as a thin line, drawn as one collection."""
    from matplotlib.collections import LineCollection

    if curves is None or not len(curves):
        return
    ax.add_collection(LineCollection([np.column_stack([x, c]) for c in curves],
                                     colors=COLOURS[side], linewidths=0.9))
    ax.autoscale_view()


def kinematics_figure(plt, data: ReportData, ref: Reference):
    x = np.arange(101)
    fig, axes = plt.subplots(len(GRID), 3, figsize=(8.27, 10.5))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.05, top=0.94, wspace=0.28, hspace=0.42)
    for row, (_, templates) in enumerate(GRID):
        for c, template in enumerate(templates):
            ax = axes[row, c]
            if template is None:
                ax.set_visible(False)
                continue
            band = _band(ref, template)
            if band is not None:
                ax.fill_between(x, band[0] - band[1], band[0] + band[1], color="0.82", lw=0)
            for side in SIDES:
                _cycles(ax, x, data.curves.get((template.replace("{S}", side), side)), side)
            _foot_off(ax, data)
            ax.axhline(0.0, color="0.5", lw=0.4)
            label = template.replace("{S}", "").replace("_", " ")
            ax.set_title(f"{label} ({PLANES[c]})", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.set_xlim(0, 100)
            if row == len(GRID) - 1 or templates[c] and row == len(GRID) - 2 and c < 2:
                ax.set_xlabel("% gait cycle", fontsize=7)
            if c == 0:
                ax.set_ylabel("degrees", fontsize=7)
    fig.suptitle(f"{data.subject}: kinematics over the gait cycle (left red, right green, "
                 f"reference mean +- 1 SD grey, foot off dashed)", fontsize=9)
    return fig


def kinetics_figure(plt, data: ReportData):
    x = np.arange(101)
    fig, axes = plt.subplots(2, 3, figsize=(8.27, 5.8))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.09, top=0.88, wspace=0.32, hspace=0.38)
    for c, joint in enumerate(KINETIC_JOINTS):
        for row, (q, unit) in enumerate((("moment_flexion", "N m/kg"), ("power", "W/kg"))):
            ax = axes[row, c]
            for side in SIDES:
                _cycles(ax, x, data.kinetics.get((f"{joint}_{q}", side)), side)
            _foot_off(ax, data)
            ax.axhline(0.0, color="0.5", lw=0.4)
            ax.set_title(f"{joint} {'flexion moment' if row == 0 else 'power'}", fontsize=8)
            ax.set_ylabel(unit, fontsize=7)
            ax.set_xlabel("% gait cycle", fontsize=7)
            ax.tick_params(labelsize=7)
            ax.set_xlim(0, 100)
    fig.suptitle(f"{data.subject}: kinetics on the cycles a force plate measured (internal "
                 f"moments, left red, right green)", fontsize=9)
    return fig


def map_figure(plt, data: ReportData):
    """The Movement Analysis Profile: each variable's GVS per side, then the GPS."""
    by = {(s, v): g for s, v, g, _ in data.scores}
    names = [v.replace("L", "{S}", 1) if v.startswith("L") else v
             for s, v, _, _ in data.scores if s == "L" and v != "GPS"]
    fig, ax = plt.subplots(figsize=(8.27, 3.6))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.32, top=0.9)
    idx = np.arange(len(names) + 1)
    for k, side in enumerate(SIDES):
        vals = [by.get((side, n.replace("{S}", side)), math.nan) for n in names]
        vals.append(by.get((side, "GPS"), math.nan))
        ax.bar(idx + (k - 0.5) * 0.38, vals, 0.38, color=COLOURS[side],
               label=SIDE_NAMES[side])
    overall = by.get(("both", "GPS_overall"), math.nan)
    ax.bar([len(names) + 1], [overall], 0.5, color="0.4", label="overall")
    labels = [n.replace("{S}", "").replace("_", " ") for n in names] + ["GPS", "GPS overall"]
    ax.set_xticks(list(idx) + [len(names) + 1], labels, rotation=35, ha="right", fontsize=7)
    ax.set_ylabel("degrees", fontsize=8)
    ax.set_title(f"Movement Analysis Profile: GVS per variable, GPS {overall:.1f} deg overall",
                 fontsize=9)
    ax.legend(fontsize=7)
    return fig


def _svg(fig) -> str:
    """The figure as inline SVG, its text as text (the browser's own sans-serif: nothing to
    fetch, and a fifth of the size of glyphs drawn as paths)."""
    import matplotlib

    buf = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig.savefig(buf, format="svg")
    text = buf.getvalue()
    return text[text.index("<svg"):]


# -- the documents ------------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return "" if v is None else str(v)


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


CSS = """body{font-family:sans-serif;margin:2em;max-width:60em}table{border-collapse:collapse;
font-size:0.85em;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}
th{background:#eee}figure{margin:1em 0}svg{max-width:100%;height:auto}h2{margin-top:1.5em}"""


def _sections(data: ReportData) -> dict[str, tuple[list[str], list[list[Any]]]]:
    trials = sorted({str(r[0]) for r in data.cycles})
    quality = [r for r in data.quality if any(_num(v) > 0 for v in r[2:])]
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


def write_report(data: ReportData, ref: Reference, out_dir: str | Path) -> tuple[Path, Path]:
    """``OUT/<subject>_report.html`` and ``OUT/<subject>_report.pdf``."""
    from matplotlib.backends.backend_pdf import PdfPages

    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sections = _sections(data)
    figures = [("map", map_figure(plt, data)), ("kinematics", kinematics_figure(plt, data, ref))]
    if data.kinetics:
        figures.append(("kinetics", kinetics_figure(plt, data)))
    parts = [f"<h1>Gait report: {html.escape(data.subject)}</h1>",
             "<h2>Subject and session</h2>", _table(*sections["subject"]),
             "<h2>Spatio-temporal parameters against the reference</h2>",
             _table(*sections["spatiotemporal"])]
    for name, fig in figures:
        titles = {"map": "Movement Analysis Profile and Gait Profile Score",
                  "kinematics": "Kinematics", "kinetics": "Kinetics"}
        parts += [f"<h2>{titles[name]}</h2>",
                  f'<figure id="figure-{name}" data-figure="{name}">{_svg(fig)}</figure>']
        if name == "map":
            parts.append(_table(*sections["scores"]))
    for key, title in (("events", "Gait events and their sources"),
                       ("quality", "Data quality: samples missing, removed or filled"),
                       ("settings", "Settings")):
        parts += [f"<h2>{title}</h2>", _table(*sections[key])]
    page = ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>Gait report {html.escape(data.subject)}</title><style>{CSS}</style></head>"
            f"<body>{''.join(parts)}</body></html>")
    html_path = out / f"{data.subject}_report.html"
    with atomic_path(html_path, ".html") as tmp:
        tmp.write_text(page, encoding="utf-8")
    pdf_path = out / f"{data.subject}_report.pdf"
    first = _text_page(plt, f"Gait report: {data.subject}", sections,
                       ("subject", "spatiotemporal", "scores"))
    last = _text_page(plt, f"{data.subject}: events, data quality and settings", sections,
                      ("events", "quality", "settings"))
    pages = [first, *(fig for _, fig in figures), last]
    with atomic_path(pdf_path, ".pdf") as tmp, PdfPages(tmp) as pdf:
        for fig in pages:
            pdf.savefig(fig)
    for fig in pages:
        plt.close(fig)
    return html_path, pdf_path


def _text_page(plt, title: str, sections: dict, keys: tuple[str, ...]):
    """An A4 page of tables, each cut at :data:`PAGE_ROWS` rows with a line saying how many
    more the HTML holds."""
    fig = plt.figure(figsize=(8.27, 11.69))
    fig.text(0.06, 0.965, title, fontsize=13, weight="bold")
    y = 0.94
    for key in keys:
        header, rows = sections[key]
        shown = rows[:PAGE_ROWS[key]]
        more = len(rows) - len(shown)
        name = key.replace("spatiotemporal", "spatio-temporal").capitalize()
        fig.text(0.06, y, name + (f" (the first {len(shown)} of {len(rows)}; all in the HTML "
                                  f"report)" if more else ""), fontsize=9, weight="bold")
        y -= 0.008
        height = 0.0135 * (len(shown) + 1)
        if shown:
            ax = fig.add_axes((0.06, y - height, 0.88, height))
            ax.axis("off")
            t = ax.table(cellText=[[_fmt(v) for v in r] for r in shown], colLabels=header,
                         loc="upper left", cellLoc="left", bbox=(0, 0, 1, 1))
            t.auto_set_font_size(False)
            t.set_fontsize(6)
        y -= height + 0.025
    return fig


def report(path: str | Path, ref: Reference, out_dir: str | Path, *, info: dict | None = None,
           max_mb: float = 500.0) -> tuple[Path, Path]:
    """The report of ``<subject>_kinematics.xlsx`` against ``ref`` into ``out_dir``."""
    if kinematics_subject(path) is None:
        raise ReferenceError("not a kinematics workbook (<subject>_kinematics.xlsx)",
                             path=str(path))
    return write_report(report_data(path, ref, info=info, max_mb=max_mb), ref, out_dir)

