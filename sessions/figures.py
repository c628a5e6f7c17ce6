"""The Fig. 6 analogue as plain drawing primitives, rendered to SVG (HTML report) or into a PDF (fpdf2).

Drawing it directly (rather than through matplotlib) keeps the report fast (`kneetune bench
report`) and the SVG small and self-contained. One function lays the figure out
(`fig6_primitives`); two small back-ends draw the same primitives.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from fpdf import FPDF

    from .analysis import NormativeBand

Point = tuple[float, float]
RGB = tuple[int, int, int]

#: Figure size in drawing units (px in the SVG; scaled to mm in the PDF).
WIDTH, HEIGHT = 640.0, 360.0
_L, _R, _T, _B = 52.0, 12.0, 28.0, 72.0
MODE_COLOURS = {1: (31, 78, 156), 2: (200, 80, 30)}
GREY = (205, 205, 205)


@dataclass(frozen=True)
class Prim:
    """One primitive: ``poly`` (closed, filled), ``line`` (open polyline), ``text``."""

    kind: str
    points: tuple[Point, ...] = ()
    colour: RGB = (0, 0, 0)
    opacity: float = 1.0
    width: float = 1.0
    dash: bool = False
    text: str = ""
    size: float = 10.0
    anchor: str = "start"   # start | middle | end


def _nice_range(lo: float, hi: float) -> tuple[float, float, float]:
    step = 10.0 if hi - lo <= 80 else 20.0
    return math.floor(lo / step) * step, math.ceil(hi / step) * step, step


#: The figure's words (English); a report in another language passes its own.
LABELS = {"condition": "Condition {condition}", "band": "normative ±1 SD (Schwartz 2008, {band})",
          "mode": "mode {slot}: {mode} (mean ± SD; dashed: toe off)", "reference": "reference (mean)",
          "x": "gait cycle (%)", "y": "knee angle (°)"}


def fig6_primitives(condition: str, curves: dict[int, dict[str, Any]], normative: NormativeBand,
                    mode_labels: dict[str, str], labels: dict[str, str] | None = None) -> list[Prim]:
    """Lay out the knee angle over the gait cycle for one condition.

    Parameters
    ----------
    curves : dict
        ``{slot: {"mode", "mean", "sd", "ref", "toe_off_pct"}}`` (arrays of 101 points, deg).
    normative : sessions.analysis.NormativeBand
    labels : dict
        The words of `LABELS` (default English).
    """
    lb = labels or LABELS
    pct = np.linspace(0, 100, 101)
    arrays = [normative.minus_sd_deg, normative.plus_sd_deg]
    for c in curves.values():
        arrays += [c["mean"] - c["sd"], c["mean"] + c["sd"], c["ref"]]
    finite = np.concatenate([a[np.isfinite(a)] for a in arrays])
    y0, y1, ystep = _nice_range(float(finite.min()), float(finite.max()))
    pw, ph = WIDTH - _L - _R, HEIGHT - _T - _B

    def xy(x: float, y: float) -> Point:
        return (_L + pw * x / 100.0, _T + ph * (1 - (y - y0) / (y1 - y0)))

    def band(lo: np.ndarray, hi: np.ndarray) -> tuple[Point, ...]:
        return tuple(xy(x, y) for x, y in zip(pct, lo, strict=True)) + \
            tuple(xy(x, y) for x, y in zip(pct[::-1], hi[::-1], strict=True))

    def curve(y: np.ndarray) -> tuple[Point, ...]:
        return tuple(xy(x, v) for x, v in zip(pct, y, strict=True) if math.isfinite(v))

    out = [Prim("text", (((_L + WIDTH - _R) / 2, 16.0),), text=lb["condition"].format(condition=condition), size=12,
                anchor="middle")]
    out += _grid(xy, y0, y1, ystep)
    out.append(Prim("poly", band(normative.minus_sd_deg, normative.plus_sd_deg), colour=GREY, opacity=0.8))
    legend = [("band", GREY, lb["band"].format(band=normative.band))]
    ref_done = False
    for slot in (1, 2):
        cv = curves.get(slot)
        if cv is None:
            continue
        col = MODE_COLOURS[slot]
        out.append(Prim("poly", band(cv["mean"] - cv["sd"], cv["mean"] + cv["sd"]), colour=col, opacity=0.18))
        out.append(Prim("line", curve(cv["mean"]), colour=col, width=1.8))
        out.append(Prim("line", (xy(cv["toe_off_pct"], y0), xy(cv["toe_off_pct"], y1)), colour=col, width=0.8,
                        dash=True))
        legend.append(("line", col, lb["mode"].format(slot=slot, mode=mode_labels[cv["mode"]])))
        if not ref_done:
            out.append(Prim("line", curve(cv["ref"]), colour=(0, 0, 0), width=1.1, dash=True))
            legend.append(("dash", (0, 0, 0), lb["reference"]))
            ref_done = True
    out.append(Prim("line", (xy(0, y1), xy(0, y0), xy(100, y0)), width=1.0))
    out += _legend(legend, pw)
    out.append(Prim("text", ((_L + pw / 2, _T + ph + 30),), text=lb["x"], size=10, anchor="middle"))
    out.append(Prim("text", ((13, _T + ph / 2),), text=lb["y"], size=10, anchor="vertical"))
    return out


def _grid(xy: Callable[[float, float], Point], y0: float, y1: float, ystep: float) -> list[Prim]:
    """Grid lines with the y ticks (deg) and the x ticks (every 20 % of the cycle)."""
    out = []
    for k in range(round((y1 - y0) / ystep) + 1):
        y = y0 + k * ystep
        out.append(Prim("line", (xy(0, y), xy(100, y)), colour=(230, 230, 230), width=0.6))
        out.append(Prim("text", ((xy(0, y)[0] - 5, xy(0, y)[1] + 3.5),), text=f"{y:g}", size=9, anchor="end"))
    for x in range(0, 101, 20):
        out.append(Prim("line", (xy(x, y0), xy(x, y1)), colour=(230, 230, 230), width=0.6))
        out.append(Prim("text", ((xy(x, y0)[0], xy(x, y0)[1] + 14),), text=str(x), size=9, anchor="middle"))
    return out


def _legend(legend: list[tuple[str, RGB, str]], pw: float) -> list[Prim]:
    """The legend entries ``(kind, colour, label)`` in two columns below the axes (plot width ``pw``)."""
    out = []
    for i, (kind, col, label) in enumerate(legend):
        lx, ly = _L + (i % 2) * (pw / 2), HEIGHT - 36 + 13 * (i // 2)
        if kind == "band":
            out.append(Prim("poly", ((lx, ly - 4), (lx + 18, ly - 4), (lx + 18, ly + 3), (lx, ly + 3)), colour=col))
        else:
            out.append(Prim("line", ((lx, ly), (lx + 18, ly)), colour=col, width=1.8 if kind == "line" else 1.1,
                            dash=kind == "dash"))
        out.append(Prim("text", ((lx + 23, ly + 3.5),), text=label, size=8.5))
    return out


def _rgb(c: RGB) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def to_svg(prims: list[Prim]) -> str:
    """The primitives as one inline ``<svg>`` element."""
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH:g} {HEIGHT:g}" width="{WIDTH:g}" '
             f'height="{HEIGHT:g}" font-family="sans-serif" role="img">']
    for p in prims:
        pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in p.points)
        if p.kind == "poly":
            parts.append(f'<polygon points="{pts}" fill="{_rgb(p.colour)}" fill-opacity="{p.opacity:g}" '
                         'stroke="none"/>')
        elif p.kind == "line":
            dash = ' stroke-dasharray="5,3"' if p.dash else ""
            parts.append(f'<polyline points="{pts}" fill="none" stroke="{_rgb(p.colour)}" stroke-width="{p.width:g}"'
                         f'{dash}/>')
        else:
            (x, y), t = p.points[0], html.escape(p.text)
            if p.anchor == "vertical":
                parts.append(f'<text transform="translate({x:.1f},{y:.1f}) rotate(-90)" text-anchor="middle" '
                             f'font-size="{p.size:g}">{t}</text>')
            else:
                parts.append(f'<text x="{x:.1f}" y="{y:.1f}" text-anchor="{p.anchor}" '
                             f'font-size="{p.size:g}">{t}</text>')
    parts.append("</svg>")
    return "".join(parts)


def draw_pdf(pdf: FPDF, prims: list[Prim], x_mm: float, y_mm: float, width_mm: float, font: str) -> float:
    """Draw the primitives into an fpdf2 page at (x_mm, y_mm) in ``font``; returns the height used, mm."""
    k = width_mm / WIDTH

    def P(pt: Point) -> Point:
        return (x_mm + pt[0] * k, y_mm + pt[1] * k)

    for p in prims:
        if p.kind == "poly":
            with pdf.local_context(fill_opacity=p.opacity):
                pdf.set_fill_color(*p.colour)
                pdf.polygon([P(q) for q in p.points], style="F")
        elif p.kind == "line":
            pdf.set_draw_color(*p.colour)
            pdf.set_line_width(p.width * k)
            if p.dash:
                pdf.set_dash_pattern(dash=1.2, gap=0.8)
            pdf.polyline([P(q) for q in p.points])
            if p.dash:
                pdf.set_dash_pattern()
        else:
            pdf.set_font(font, "", p.size * k * 72 / 25.4)
            x, y = P(p.points[0])
            text = p.text
            w = pdf.get_string_width(text)
            if p.anchor == "vertical":
                with pdf.rotation(90, x, y):
                    pdf.text(x - w / 2, y, text)
                continue
            dx = {"start": 0.0, "middle": -w / 2, "end": -w}[p.anchor]
            pdf.text(x + dx, y, text)
    pdf.set_draw_color(0, 0, 0)
    pdf.set_line_width(0.2)
    return HEIGHT * k
