"""The gait report's figures (docs/report.md), laid out for a medium (:mod:`.charts`): the
Movement Analysis Profile, the kinematic grid and the kinetics page, each variable by its plain
name over its fixed range (:mod:`.labels`), and the legend of the scores.
"""

from __future__ import annotations

import math

import numpy as np

from ..formats.reference import SIDES, Reference
from ..normative import curve
from .charts import PRINT, SCREEN, Bars, Panel, Series, Style, layout_grid, to_svg
from .content import ReportData
from .labels import KINETIC_RANGES, angle_name, angle_range

COLOURS = {"L": "#d62728", "R": "#2ca02c"}      # left red, right green, as gait reports draw them
LEGEND_SIDES = {"L": "left", "R": "right"}
# the kinematic grid: a row per level, a column per plane (sagittal, coronal, transverse)
GRID = (("Pelvis", ("Pelvis_tilt", "Pelvis_obliquity", "Pelvis_rotation")),
        ("Hip", ("{S}Hip_flexion", "{S}Hip_abduction", "{S}Hip_rotation")),
        ("Knee", ("{S}Knee_flexion", "{S}Knee_abduction", "{S}Knee_rotation")),
        ("Ankle", ("{S}Ankle_flexion", "{S}Ankle_abduction", "{S}Ankle_rotation")),
        ("Foot", (None, None, "{S}Foot_progression")))
KINETIC_JOINTS = ("Hip", "Knee", "Ankle")
A4 = (595.0, 842.0)                        # points
MARGIN = 36.0
SCREEN_WIDTH = 760.0                       # the HTML's charts, CSS px at an 800 px window
KINETIC_PANELS = (("moment_flexion", "moment", "N m/kg"), ("power", "power", "W/kg"))
# the published normative kinetics (processing/normative.py) in mocaplab's signs: its moments
# are extensor and plantarflexor positive, mocaplab's flexor and dorsiflexor (docs/kinetics.md)
NORMAL_KINETICS = {"Hip_moment_flexion": ("hip_extensor_moment", -1.0),
                   "Knee_moment_flexion": ("knee_extensor_moment", -1.0),
                   "Ankle_moment_flexion": ("ankle_plantarflexor_moment", -1.0),
                   "Hip_power": ("hip_power", 1.0), "Knee_power": ("knee_power", 1.0),
                   "Ankle_power": ("ankle_power", 1.0)}
SIGNS = ("Internal moments about each joint's flexion axis, divided by body mass: flexor "
         "(at the ankle dorsiflexor) moments positive, extensor (plantarflexor) negative. "
         "Power generated positive, absorbed negative.")


def _band(ref: Reference, template: str) -> tuple[np.ndarray, np.ndarray] | None:
    found = [ref.curves.get((template.replace("{S}", s), s)) for s in SIDES]
    got = [g for g in found if g is not None]
    if not got:
        return None
    return np.mean([g[0] for g in got], axis=0), np.mean([g[1] for g in got], axis=0)


def _lines(curves: np.ndarray | None, side: str, width: float) -> list[Series]:
    x = np.arange(101, dtype=float)
    return [] if curves is None else [Series(x, c, COLOURS[side], width) for c in curves]


def _offs(data: ReportData) -> list[tuple[float, str]]:
    return [(pct, COLOURS[side]) for side, pct in data.foot_off.items()]


def kinematics_figure(data: ReportData, ref: Reference, style: Style = PRINT
                      ) -> tuple[str, list, float, float]:
    """The kinematic grid: a row per level, a column per plane, each panel over its fixed
    range (:mod:`.labels`)."""
    x = np.arange(101, dtype=float)
    cells = []
    for r, (_, templates) in enumerate(GRID):
        row: list[Panel | None] = []
        for c, template in enumerate(templates):
            if template is None:
                row.append(None)
                continue
            band = _band(ref, template)
            series = [s for side in SIDES for s in
                      _lines(data.curves.get((template.replace("{S}", side), side)), side, style.line)]
            row.append(Panel(angle_name(template.replace("{S}", ""), unit=False),
                             series, None if band is None else (x, band[0] - band[1],
                                                                band[0] + band[1]),
                             _offs(data), "% gait cycle" if r >= len(GRID) - 2 else "",
                             "deg" if c == 0 else "", ylim=angle_range(template)))
        cells.append(row)
    if style is PRINT:
        title = (f"{data.subject}: kinematics (left red, right green; reference mean +- 1 SD "
                 f"grey, n = {len(ref.subjects)}; foot off dashed)")
        w, h = A4[0] - 2 * MARGIN, A4[1] - 2 * MARGIN
    else:
        title = f"{data.subject}: kinematics over the gait cycle"
        w, h = SCREEN_WIDTH, 1000.0
    return title, cells, w, h


def _normal_band(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    key, sign = NORMAL_KINETICS[name]
    c = curve(key)
    low, high = sign * (c.mean - c.sd), sign * (c.mean + c.sd)
    return c.percent, np.minimum(low, high), np.maximum(low, high)


def kinetics_figure(data: ReportData, style: Style = PRINT) -> tuple[str, list, float, float]:
    """Each joint's flexion moment and power over the cycles a force plate measured, over the
    published normative band (Schwartz et al. 2008, in mocaplab's signs)."""
    cells = []
    for q, what, unit in KINETIC_PANELS:
        cells.append([Panel(f"{joint} {what}",
                            [s for side in SIDES for s in
                             _lines(data.kinetics.get((f"{joint}_{q}", side)), side, style.line)],
                            _normal_band(f"{joint}_{q}"), _offs(data), "% gait cycle", unit,
                            ylim=KINETIC_RANGES[f"{joint}_{q}"])
                      for joint in KINETIC_JOINTS])
    title = (f"{data.subject}: kinetics on the cycles a force plate measured" if style is SCREEN
             else f"{data.subject}: kinetics on the cycles a force plate measured (left red, "
                  f"right green; published normal mean +- 1 SD grey)")
    if style is PRINT:
        return title, cells, A4[0] - 2 * MARGIN, 540.0
    return title, cells, SCREEN_WIDTH, 500.0


def map_figure(data: ReportData, ref: Reference) -> Bars:
    """The Movement Analysis Profile: each variable's GVS per side, then the GPS."""
    by = {(s, v): g for s, v, g, _ in data.scores}
    names = [v[1:] if v[:1] == "L" else v for s, v, _, _ in data.scores
             if s == "L" and v != "GPS"]

    def value(side: str, name: str) -> float:
        return by.get((side, name), by.get((side, side + name), math.nan))

    overall = by.get(("both", "GPS_overall"), math.nan)
    labels = [angle_name(n, unit=False) for n in names] + ["GPS", "GPS both sides"]
    groups = [([value(side, n) for n in names] + [by.get((side, "GPS"), math.nan), math.nan],
               COLOURS[side], LEGEND_SIDES[side]) for side in SIDES]
    groups.append(([math.nan] * (len(names) + 1) + [overall], "#666666", "both sides"))
    return Bars(f"Movement Analysis Profile: GVS per variable, GPS {overall:.2f} deg "
                f"(reference n = {len(ref.subjects)})", labels, groups, "deg")


def legend(ref: Reference) -> list[str]:
    """What the scores mean, as the report says it under its profile (docs/scores.md)."""
    n = len(ref.subjects)
    return [
        f"Reference: {n} typical walkers' {ref.trial_type} trials (lab {ref.lab}); its band is "
        f"their mean +- 1 SD at each % of the cycle.",
        "GVS, Gait Variable Score (deg): the root mean square difference, over the cycle, "
        "between the subject's mean curve of one variable and the reference's mean.",
        "GPS, Gait Profile Score (deg): the root mean square of one side's GVS; both sides': of "
        "every variable's, the pelvis's counted once.",
        "MAP, Movement Analysis Profile: the GVS of each variable and side as bars, with the "
        "GPS.",
        "z: how many of the reference's SDs a value lies from the reference's mean (for a "
        "score, against the reference subjects' own scores); beyond +-2 is unusual.",
    ]


def grid_svg(figure: tuple[str, list, float, float], style: Style) -> str:
    title, cells, w, h = figure
    return to_svg(layout_grid(title, cells, w, h, style), w, h)
