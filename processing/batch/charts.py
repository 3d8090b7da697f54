"""Line and bar charts for the gait report, laid out once and written two ways: as inline SVG
for the HTML and onto a ReportLab canvas for the PDF (docs/report.md).

A chart is laid out as primitives in points, origin top left: polylines, polygons, lines,
rectangles and text. The SVG writes them as they are; the PDF flips the y axis. Nothing here
knows about gait: the report says what to draw.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field

import numpy as np

from mocaplab.shared.errors import shown

FONT = "Helvetica"
Prim = tuple


@dataclass(frozen=True)
class Style:
    """Text sizes and margins of a medium, in its units: points on the PDF's page, CSS pixels
    on the HTML's (where the chart is laid out at the width it is shown at, so that its
    smallest text is 12 px at an 800 px window and larger on wider ones)."""

    title: float
    tick: float
    label: float
    heading: float
    left: float
    right: float
    top: float
    bottom: float
    bar_bottom: float
    line: float                 # a curve's stroke


PRINT = Style(title=8.0, tick=6.5, label=6.5, heading=9.5, left=34.0, right=9.0, top=13.0,
              bottom=23.0, bar_bottom=70.0, line=0.8)
SCREEN = Style(title=14.0, tick=12.0, label=12.0, heading=16.0, left=54.0, right=16.0, top=24.0,
               bottom=38.0, bar_bottom=118.0, line=1.3)


@dataclass
class Series:
    x: np.ndarray
    y: np.ndarray
    colour: str
    width: float = 0.8


@dataclass
class Panel:
    """One axes: lines over an optional band, vertical markers, a zero line."""

    title: str
    series: list[Series] = field(default_factory=list)
    band: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None    # x, low, high
    vlines: list[tuple[float, str]] = field(default_factory=list)     # x, colour (dashed)
    xlabel: str = ""
    ylabel: str = ""
    xlim: tuple[float, float] = (0.0, 100.0)
    ylim: tuple[float, float] | None = None       # fixed, widened only to hold what is drawn


@dataclass
class Bars:
    """Grouped bars: ``groups`` of (values per label, colour, legend)."""

    title: str
    labels: list[str]
    groups: list[tuple[list[float], str, str]]
    ylabel: str = ""


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values (1, 2 or 5 times a power of ten apart) covering ``[lo, hi]``."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else [0.0]
    raw = (hi - lo) / max(1, count - 1)
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    out = []
    v = first
    while v <= hi + 1e-9 * step:
        out.append(round(v, 10))
        v += step
    return out


def _range(panel: Panel) -> tuple[float, float]:
    """The y range: the panel's fixed one, widened to the next round tick where a curve or the
    band leaves it (nothing drawn is cut off); without one, the data's, padded."""
    values = [s.y for s in panel.series]
    if panel.band is not None:
        values += [panel.band[1], panel.band[2]]
    finite = np.concatenate([np.asarray(v, float)[np.isfinite(v)] for v in values]) \
        if values else np.empty(0)
    if panel.ylim is not None:
        lo, hi = panel.ylim
        if finite.size and (finite.min() < lo or finite.max() > hi):
            step = nice_ticks(lo, hi, 5)
            step_size = step[1] - step[0] if len(step) > 1 else 1.0
            lo = min(lo, math.floor(float(finite.min()) / step_size) * step_size)
            hi = max(hi, math.ceil(float(finite.max()) / step_size) * step_size)
        return float(lo), float(hi)
    if not finite.size:
        return -1.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def _label(v: float) -> str:
    return f"{v:g}" if abs(v) >= 1e-9 else "0"


def layout_panel(panel: Panel, x0: float, y0: float, w: float, h: float,
                 style: Style = PRINT) -> list[Prim]:
    """A panel's primitives in the box ``(x0, y0, w, h)``, origin top left."""
    st = style
    left, right, top, bottom = st.left, st.right, st.top, st.bottom
    px, py, pw, ph = x0 + left, y0 + top, w - left - right, h - top - bottom
    lo, hi = _range(panel)
    xa, xb = panel.xlim

    def sx(v):
        return px + (np.asarray(v, float) - xa) / (xb - xa) * pw

    def sy(v):
        return py + (1.0 - (np.asarray(v, float) - lo) / (hi - lo)) * ph

    out: list[Prim] = [("text", x0 + w / 2, y0 + st.title, panel.title, st.title, "middle", True,
                        0)]
    if panel.band is not None:
        bx, blo, bhi = panel.band
        ok = np.isfinite(blo) & np.isfinite(bhi)
        if ok.any():
            xs, low, high = sx(bx[ok]), sy(blo[ok]), sy(bhi[ok])
            out.append(("polygon", list(zip(xs, high)) + list(zip(xs[::-1], low[::-1])),
                        "#d3d3d3"))
    if lo < 0 < hi:
        out.append(("line", px, float(sy(0.0)), px + pw, float(sy(0.0)), "#888888", 0.4, False))
    for s in panel.series:
        y = np.asarray(s.y, float)
        ok = np.isfinite(y)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 2:
                # every other point of a long run (a cycle's 2 % steps): the same line at the
                # size of a page, half the drawing
                keep = np.arange(a, b, 2 if b - a > 60 else 1)
                if keep[-1] != b - 1:
                    keep = np.append(keep, b - 1)
                out.append(("polyline", list(zip(sx(s.x[keep]), sy(y[keep]))), s.colour,
                            s.width, False))
    for v, colour in panel.vlines:
        if xa <= v <= xb:
            out.append(("line", float(sx(v)), py, float(sx(v)), py + ph, colour, 0.7, True))
    out.append(("rect", px, py, pw, ph, None))
    for t in nice_ticks(lo, hi, 5):
        ty = float(sy(t))
        out += [("line", px - 2.5, ty, px, ty, "#000000", 0.4, False),
                ("text", px - 3.5, ty + 0.38 * st.tick, _label(t), st.tick, "end", False, 0)]
    for t in nice_ticks(xa, xb, 5):
        x = float(sx(t))
        out += [("line", x, py + ph, x, py + ph + 2.5, "#000000", 0.4, False),
                ("text", x, py + ph + 3.0 + st.tick, _label(t), st.tick, "middle", False, 0)]
    if panel.xlabel:
        out.append(("text", px + pw / 2, py + ph + 4.5 + 2 * st.label, panel.xlabel, st.label,
                    "middle", False, 0))
    if panel.ylabel:
        out.append(("text", x0 + st.label, py + ph / 2, panel.ylabel, st.label, "middle", False,
                    90))
    return out


def layout_bars(bars: Bars, x0: float, y0: float, w: float, h: float,
                style: Style = PRINT) -> list[Prim]:
    st = style
    left, right, top, bottom = st.left, st.right, st.top + 4.0, st.bar_bottom
    px, py, pw, ph = x0 + left, y0 + top, w - left - right, h - top - bottom
    values = [v for vals, _, _ in bars.groups for v in vals if math.isfinite(v)]
    hi = max(values + [1e-9]) * 1.1
    out: list[Prim] = [("text", x0 + w / 2, y0 + st.title, bars.title, st.title, "middle", True,
                        0)]
    n, k = len(bars.labels), len(bars.groups)
    slot = pw / max(n, 1)
    width = 0.8 * slot / max(k, 1)
    for g, (vals, colour, _) in enumerate(bars.groups):
        for i, v in enumerate(vals):
            if math.isfinite(v) and v > 0:
                bh = v / hi * ph
                out.append(("rect", px + i * slot + 0.1 * slot + g * width, py + ph - bh, width,
                            bh, colour))
    out.append(("rect", px, py, pw, ph, None))
    for t in nice_ticks(0.0, hi, 5):
        y = py + (1 - t / hi) * ph
        out += [("line", px - 2.5, y, px, y, "#000000", 0.4, False),
                ("text", px - 3.5, y + 0.38 * st.tick, _label(t), st.tick, "end", False, 0)]
    for i, label in enumerate(bars.labels):
        out.append(("text", px + (i + 0.5) * slot, py + ph + 4.0 + st.tick, label, st.tick,
                    "end", False, 40))
    for g, (_, colour, legend) in enumerate(bars.groups):
        lx = px + pw - 7.0 * st.label
        ly = py + 1.2 * st.label * (g + 1)
        out += [("rect", lx, ly - 0.8 * st.label, 0.8 * st.label, 0.8 * st.label, colour),
                ("text", lx + 1.2 * st.label, ly, legend, st.label, "start", False, 0)]
    if bars.ylabel:
        out.append(("text", x0 + st.label, py + ph / 2, bars.ylabel, st.label, "middle", False,
                    90))
    return out


def layout_grid(title: str, cells: list[list[Panel | None]], width: float, height: float,
                style: Style = PRINT) -> list[Prim]:
    """A figure: its title, then a grid of panels (None: an empty cell)."""
    head = 1.6 * style.heading
    out: list[Prim] = [("text", width / 2, style.heading, title, style.heading, "middle", True,
                        0)]
    rows, cols = len(cells), max(len(r) for r in cells)
    cw, ch = width / cols, (height - head) / rows
    for r, row in enumerate(cells):
        for c, panel in enumerate(row):
            if panel is not None:
                out += layout_panel(panel, c * cw, head + r * ch, cw, ch, style)
    return out


# -- writers ------------------------------------------------------------------------------------

def to_svg(prims: list[Prim], width: float, height: float) -> str:
    """The primitives as one inline SVG element (text as text, the browser's sans-serif)."""
    # no width or height of its own: it fills its figure's width (the page's CSS), and its text
    # grows with it
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width:.0f} {height:.0f}" '
             f'font-family="sans-serif" role="img">']
    for p in prims:
        kind = p[0]
        if kind == "polyline":
            pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in p[1])
            parts.append(f'<polyline points="{pts}" fill="none" stroke="{p[2]}" '
                         f'stroke-width="{p[3]}"/>')
        elif kind == "polygon":
            pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in p[1])
            parts.append(f'<polygon points="{pts}" fill="{p[2]}" stroke="none"/>')
        elif kind == "line":
            dash = ' stroke-dasharray="3,2"' if p[7] else ""
            parts.append(f'<line x1="{p[1]:.1f}" y1="{p[2]:.1f}" x2="{p[3]:.1f}" y2="{p[4]:.1f}" '
                         f'stroke="{p[5]}" stroke-width="{p[6]}"{dash}/>')
        elif kind == "rect":
            fill = f'fill="{p[5]}" stroke="none"' if p[5] else 'fill="none" stroke="#000000" ' \
                                                               'stroke-width="0.5"'
            parts.append(f'<rect x="{p[1]:.1f}" y="{p[2]:.1f}" width="{p[3]:.1f}" '
                         f'height="{p[4]:.1f}" {fill}/>')
        elif kind == "text":
            _, x, y, s, size, anchor, bold, rot = p
            weight = ' font-weight="bold"' if bold else ""
            turn = f' transform="rotate({-rot} {x:.1f} {y:.1f})"' if rot else ""
            parts.append(f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" '
                         f'text-anchor="{anchor}"{weight}{turn}>{html.escape(shown(s))}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _colour(c):
    from reportlab.lib.colors import HexColor

    return HexColor(c)


def draw_pdf(canvas, prims: list[Prim], x0: float, top: float) -> None:
    """Draw the primitives onto a ReportLab canvas, their origin at ``(x0, top)`` (the PDF's y
    runs up)."""
    from reportlab.lib.colors import black

    def fy(y: float) -> float:
        return top - y

    for p in prims:
        kind = p[0]
        if kind in ("polyline", "polygon"):
            # the path's operators written at once (a curve is hundreds of points; ReportLab's
            # path object formats them one call at a time)
            xy = np.asarray(p[1], dtype=float) * (1.0, -1.0) + (x0, top)
            ops = " ".join(f"{x:.2f} {y:.2f} l" for x, y in xy[1:].tolist())
            move = f"{xy[0, 0]:.2f} {xy[0, 1]:.2f} m {ops}"
            if kind == "polygon":
                canvas.setFillColor(_colour(p[2]))
                canvas.addLiteral(f"n {move} h f")
            else:
                canvas.setStrokeColor(_colour(p[2]))
                canvas.setLineWidth(p[3])
                canvas.setDash()
                canvas.addLiteral(f"n {move} S")
        elif kind == "line":
            canvas.setStrokeColor(_colour(p[5]))
            canvas.setLineWidth(p[6])
            canvas.setDash(3, 2) if p[7] else canvas.setDash()
            canvas.line(x0 + p[1], fy(p[2]), x0 + p[3], fy(p[4]))
            canvas.setDash()
        elif kind == "rect":
            x, y, w, h, fill = p[1:]
            if fill:
                canvas.setFillColor(_colour(fill))
                canvas.rect(x0 + x, fy(y + h), w, h, stroke=0, fill=1)
            else:
                canvas.setStrokeColor(black)
                canvas.setLineWidth(0.5)
                canvas.rect(x0 + x, fy(y + h), w, h, stroke=1, fill=0)
        elif kind == "text":
            _, x, y, s, size, anchor, bold, rot = p
            s = shown(s)
            canvas.setFillColor(black)
            canvas.setFont(f"{FONT}-Bold" if bold else FONT, size)
            draw = {"start": canvas.drawString, "middle": canvas.drawCentredString,
                    "end": canvas.drawRightString}[anchor]
            if not rot:
                draw(x0 + x, fy(y), s)
                continue
            canvas.saveState()
            canvas.translate(x0 + x, fy(y))
            canvas.rotate(rot)
            draw(0, 0, s)
            canvas.restoreState()


def paragraph_prims(text: str, x0: float, y0: float, width: float, size: float = 7.5
                    ) -> tuple[list[Prim], float]:
    """A paragraph's lines (wrapped at the width, Helvetica's mean letter about half its size)
    and the height they take."""
    import textwrap

    line = size * 1.4
    lines = textwrap.wrap(text, width=max(20, int(width / (0.5 * size))))
    return ([("text", x0, y0 + (i + 1) * line, t, size, "start", False, 0)
             for i, t in enumerate(lines)], line * len(lines) + 0.4 * line)


def table_prims(title: str, header: list[str], rows: list[list[str]], x0: float, y0: float,
                width: float, size: float = 7.5) -> tuple[list[Prim], float]:
    """A table's primitives and the height it takes: column widths by their longest text."""
    line = size * 1.45
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    total = sum(widths) or 1
    xs = [x0]
    for w in widths[:-1]:
        xs.append(xs[-1] + w / total * width)
    out: list[Prim] = [("text", x0, y0 + 11.0, title, 9.5, "start", True, 0)]
    y = y0 + 16.0
    out.append(("rect", x0, y, width, line, "#eeeeee"))
    for x, h in zip(xs, header):
        out.append(("text", x + 2.0, y + line - 2.6, h, size, "start", True, 0))
    for r in rows:
        y += line
        for x, v in zip(xs, r):
            out.append(("text", x + 2.0, y + line - 2.6, v, size, "start", False, 0))
    y += line
    out.append(("line", x0, y, x0 + width, y, "#999999", 0.4, False))
    return out, y - y0 + 6.0
