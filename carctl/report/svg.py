"""Line plots as inline SVG, generated in Python so a report needs no scripts or network.

A 30-minute run has 36,000 samples per series but a plot is ~900 pixels wide, so series
over a monotonic x (time, distance) are reduced per pixel column to first, min, max and
last (the M4 method): the drawn picture is the same as with every point, spikes included,
at a few thousand points per line. Other series (a trajectory) are thinned by stride.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

import numpy as np

from carctl.report.runs import FloatArray

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf")
_MARGIN_L, _MARGIN_R, _MARGIN_T, _MARGIN_B = 58, 14, 28, 40


@dataclass(frozen=True)
class Series:
    """One line: its legend label, data and style."""

    label: str
    x: FloatArray
    y: FloatArray
    color: str
    width: float = 1.2
    opacity: float = 1.0


def downsample(x: FloatArray, y: FloatArray, columns: int) -> tuple[FloatArray, FloatArray]:
    """At most 4 points per pixel column for a non-decreasing ``x``; NaN breaks survive."""
    keep = np.isfinite(x)
    x, y = x[keep], y[keep]
    n = x.size
    if n <= 4 * columns or n < 2:
        return x, y
    if np.any(np.diff(x) < 0):
        stride = math.ceil(n / (4 * columns))
        return x[::stride], y[::stride]
    span = x[-1] - x[0]
    if span <= 0:
        return x[[0, -1]], y[[0, -1]]
    pixel = np.minimum(((x - x[0]) / span * columns).astype(np.int64), columns - 1)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(pixel)) + 1))
    ends = np.concatenate((starts[1:], [n])) - 1
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(y, starts)
        hi = np.fmax.reduceat(y, starts)
    xs = np.empty(4 * starts.size)
    ys = np.empty(4 * starts.size)
    xs[0::4], xs[1::4], xs[2::4], xs[3::4] = x[starts], x[starts], x[ends], x[ends]
    ys[0::4], ys[1::4], ys[2::4], ys[3::4] = y[starts], lo, hi, y[ends]
    return xs, ys


def nice_ticks(lo: float, hi: float, count: int = 6) -> list[float]:
    """Round tick values (1, 2, 5 × 10^k steps) covering lo..hi."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(1, count - 1)
    magnitude = 10 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    value = first
    while value <= hi + step * 1e-9:
        ticks.append(0.0 if abs(value) < step * 1e-9 else value)
        value += step
    return ticks


def _fmt(value: float) -> str:
    return f"{value:.6g}"


def _limits(series: list[Series], axis: str) -> tuple[float, float]:
    lows, highs = [], []
    for s in series:
        data = s.x if axis == "x" else s.y
        finite = data[np.isfinite(data)]
        if finite.size:
            lows.append(float(finite.min()))
            highs.append(float(finite.max()))
    if not lows:
        return 0.0, 1.0
    lo, hi = min(lows), max(highs)
    if hi - lo < 1e-12:
        pad = abs(lo) * 0.05 or 0.5
        return lo - pad, hi + pad
    if axis == "y":
        pad = (hi - lo) * 0.04
        return lo - pad, hi + pad
    return lo, hi


def _path(px: FloatArray, py: FloatArray) -> str:
    parts: list[str] = []
    pen_down = False
    for a, b in zip(px.tolist(), py.tolist(), strict=True):
        if math.isnan(a) or math.isnan(b):
            pen_down = False
            continue
        parts.append(f"{'L' if pen_down else 'M'}{a:.1f} {b:.1f}")
        pen_down = True
    return "".join(parts)


def line_plot(
    plot_id: str,
    title: str,
    xlabel: str,
    ylabel: str,
    series: list[Series],
    *,
    width: int = 900,
    height: int = 270,
    kind: str = "",
    equal_aspect: bool = False,
) -> str:
    """An ``<svg>`` with axes, grid, ticks, legend and the series; ``id`` = ``plot_id``."""
    plot_w = width - _MARGIN_L - _MARGIN_R
    plot_h = height - _MARGIN_T - _MARGIN_B
    reduced = [
        Series(s.label, *downsample(s.x, s.y, plot_w), s.color, s.width, s.opacity) for s in series
    ]
    x0, x1 = _limits(reduced, "x")
    y0, y1 = _limits(reduced, "y")
    if equal_aspect:
        scale = max((x1 - x0) / plot_w, (y1 - y0) / plot_h)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        x0, x1 = cx - scale * plot_w / 2, cx + scale * plot_w / 2
        y0, y1 = cy - scale * plot_h / 2, cy + scale * plot_h / 2
    sx = plot_w / (x1 - x0)
    sy = plot_h / (y1 - y0)

    def to_px(x: float) -> float:
        return _MARGIN_L + (x - x0) * sx

    def to_py(y: float) -> float:
        return _MARGIN_T + plot_h - (y - y0) * sy

    cls = f"plot plot-{kind}" if kind else "plot"
    out = [
        f'<svg id="{escape(plot_id)}" class="{escape(cls)}" xmlns="http://www.w3.org/2000/svg"'
        f' viewBox="0 0 {width} {height}" width="{width}" height="{height}"'
        f' role="img" aria-label="{escape(title)}">',
        f'<text x="{width / 2:.0f}" y="17" class="title" text-anchor="middle">'
        f"{escape(title)}</text>",
        f'<rect x="{_MARGIN_L}" y="{_MARGIN_T}" width="{plot_w}" height="{plot_h}" class="frame"/>',
    ]
    for tx in nice_ticks(x0, x1, 10):
        p = to_px(tx)
        out.append(
            f'<line x1="{p:.1f}" y1="{_MARGIN_T}" x2="{p:.1f}" y2="{_MARGIN_T + plot_h}"'
            ' class="grid"/>'
            f'<text x="{p:.1f}" y="{_MARGIN_T + plot_h + 14}" text-anchor="middle">'
            f"{_fmt(tx)}</text>"
        )
    for ty in nice_ticks(y0, y1, 6):
        p = to_py(ty)
        out.append(
            f'<line x1="{_MARGIN_L}" y1="{p:.1f}" x2="{_MARGIN_L + plot_w}" y2="{p:.1f}"'
            ' class="grid"/>'
            f'<text x="{_MARGIN_L - 5}" y="{p + 4:.1f}" text-anchor="end">{_fmt(ty)}</text>'
        )
    out.append(
        f'<text x="{_MARGIN_L + plot_w / 2:.0f}" y="{height - 6}" text-anchor="middle">'
        f"{escape(xlabel)}</text>"
        f'<text transform="translate(14 {_MARGIN_T + plot_h / 2:.0f}) rotate(-90)"'
        f' text-anchor="middle">{escape(ylabel)}</text>'
    )
    out.append(
        f'<clipPath id="{escape(plot_id)}-clip"><rect x="{_MARGIN_L}" y="{_MARGIN_T}"'
        f' width="{plot_w}" height="{plot_h}"/></clipPath>'
        f'<g clip-path="url(#{escape(plot_id)}-clip)">'
    )
    for s in reduced:
        d = _path(_MARGIN_L + (s.x - x0) * sx, _MARGIN_T + plot_h - (s.y - y0) * sy)
        out.append(
            f'<path d="{d}" fill="none" stroke="{s.color}" stroke-width="{s.width}"'
            f' stroke-opacity="{s.opacity}" stroke-linejoin="round"/>'
        )
    out.append("</g>")
    if reduced:
        longest = max(len(s.label) for s in reduced)
        out.append(
            f'<rect x="{_MARGIN_L + 4}" y="{_MARGIN_T + 2}" width="{32 + 6.2 * longest:.0f}"'
            f' height="{14 * len(reduced) + 4}" fill="#fff" fill-opacity="0.85"/>'
        )
    for i, s in enumerate(reduced):
        lx = _MARGIN_L + 10
        ly = _MARGIN_T + 12 + 14 * i
        out.append(
            f'<line x1="{lx}" y1="{ly - 4}" x2="{lx + 18}" y2="{ly - 4}" stroke="{s.color}"'
            f' stroke-width="2.5"/><text x="{lx + 23}" y="{ly}" class="legend">'
            f"{escape(s.label)}</text>"
        )
    out.append("</svg>")
    return "".join(out)
