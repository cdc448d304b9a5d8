"""The fit's report: one HTML file (inline CSS and SVG, nothing fetched, opens offline).

What was fitted (each constant as configured and as fitted, with its uncertainty), how
well the fit replays the segments it was fitted to and those held out, and the held-out
segments themselves: speed, yaw rate and path of the recording beside the fitted
simulator's replay (and the configured one's, to show what the fit changed).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from html import escape
from pathlib import Path

import numpy as np

from carctl.messages import FloatArray
from carctl.report.style import BASE_CSS
from carctl.report.svg import PALETTE, Series, line_plot
from carctl.sysid.evaluate import Replay
from carctl.sysid.fit import FitResult
from carctl.sysid.model import PARAMS

_CSS = BASE_CSS + ".kept{color:#a60}\n"

RECORDED, FITTED, CONFIGURED = PALETTE[0], PALETTE[1], PALETTE[2]


def _fmt(value: float, sigma: float = math.nan) -> str:
    if not math.isfinite(value):
        return "–"
    if math.isfinite(sigma) and sigma > 0:
        digits = max(0, min(8, 1 - math.floor(math.log10(sigma))))
        return f"{value:.{digits}f} ± {sigma:.{min(digits, 8)}f}"
    return f"{value:.6g}"


def _table(result: FitResult) -> str:
    rows = [
        '<tr><th class="name">constant</th><th class="name">key</th><th>configured</th>'
        "<th>fitted ± 1σ</th><th>change</th></tr>"
    ]
    for p in PARAMS:
        start = result.start[p.name]
        value = result.values[p.name]
        ok = result.identified.get(p.name, False)
        change = (value - start) / start * 100.0 if start else math.nan
        fitted = _fmt(value, result.sigma.get(p.name, math.nan)) if ok else "kept (not shown)"
        cls = "" if ok else ' class="kept"'
        rows.append(
            f"<tr{cls}><td class=name>{escape(p.label)}</td><td class=name><code>"
            f"[{p.section}] {p.name}</code></td><td>{_fmt(start)}</td><td>{escape(fitted)}</td>"
            f"<td>{change:+.1f} %</td></tr>"
        )
    return "<table>" + "".join(rows) + "</table>"


def _gapped(parts: Sequence[tuple[FloatArray, FloatArray]]) -> tuple[FloatArray, FloatArray]:
    """Series of several segments joined with NaN, so the plot breaks between them."""
    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    for x, y in parts:
        xs += [x, np.array([math.nan])]
        ys += [y, np.array([math.nan])]
    if not xs:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(xs), np.concatenate(ys)


Pick = Callable[[Replay], tuple[FloatArray, FloatArray]]


def _lines(
    replays: Sequence[Replay],
    configured: Sequence[Replay] | None,
    recorded: Pick,
    modelled: Pick,
) -> list[Series]:
    """The recording, the fitted simulator and (when given) the configured one, each as
    one line over all segments."""
    out = [
        Series(
            "recording (scan matching)", *_gapped([recorded(r) for r in replays]), RECORDED, 1.6
        ),
        Series("fitted simulator", *_gapped([modelled(r) for r in replays]), FITTED),
    ]
    if configured:
        out.append(
            Series(
                "configured simulator",
                *_gapped([modelled(r) for r in configured]),
                CONFIGURED,
                1.0,
                0.7,
            )
        )
    return out


def _plots(replays: Sequence[Replay], configured: Sequence[Replay] | None, prefix: str) -> str:
    if not replays:
        return '<p class="note">No segments.</p>'

    def series(rec: str, model: str) -> list[Series]:
        return _lines(
            replays,
            configured,
            lambda r: (r.t, getattr(r, rec)),
            lambda r: (r.t, getattr(r, model)),
        )

    paths = _lines(
        replays,
        configured,
        lambda r: (r.path[:, 0], r.path[:, 1]),
        lambda r: (r.model_path[:, 0], r.model_path[:, 1]),
    )
    return "".join(
        (
            line_plot(
                f"{prefix}-speed", "Speed", "time (s)", "m/s", series("speed", "model_speed")
            ),
            line_plot(
                f"{prefix}-yaw",
                "Yaw rate",
                "time (s)",
                "rad/s",
                series("yaw_rate", "model_yaw_rate"),
            ),
            line_plot(
                f"{prefix}-path",
                "Path (each segment from where the recording has it)",
                "x (m)",
                "y (m)",
                paths,
                height=520,
                equal_aspect=True,
            ),
        )
    )


def _metrics(title: str, figures: dict[str, float], count: int) -> str:
    return (
        f"<tr><td class=name>{escape(title)}</td><td>{count}</td>"
        f"<td>{figures['wheel_speed_rms']:.3f}</td>"
        f"<td>{figures['speed_rms']:.3f}</td><td>{figures['yaw_rate_rms']:.3f}</td>"
        f"<td>{figures['path_rms'] * 100:.1f}</td></tr>"
    )


def render_report(
    result: FitResult,
    sources: Sequence[Path],
    held: Sequence[Replay],
    held_configured: Sequence[Replay],
    fitted_figures: dict[str, float],
    held_figures: dict[str, float],
    generated: datetime | None = None,
) -> str:
    stamp = (generated or datetime.now(UTC)).strftime("%Y-%m-%d %H:%M:%S %Z")
    title = "carctl sysid: " + ", ".join(p.name for p in sources)
    notes = "".join(f"<li>{escape(n)}</li>" for n in result.notes)
    table = (
        '<table><tr><th class="name">segments</th><th>count</th>'
        "<th>wheel speed RMS (m/s)</th><th>scan-matched speed RMS (m/s)</th>"
        "<th>yaw rate RMS (rad/s)</th><th>path RMS (cm)</th></tr>"
        + _metrics("fitted to", fitted_figures, result.segments)
        + _metrics("held out", held_figures, len(held))
        + "</table>"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{escape(title)}</h1>"
        f'<p class="note">Generated {escape(stamp)} by carctl sysid from '
        f"{escape(', '.join(str(s) for s in sources))}. Segments are replayed open-loop "
        "from the state their first scans show, with the recorded commands.</p>"
        f"<h2>Constants</h2>{_table(result)}"
        + (f"<ul class=note>{notes}</ul>" if notes else "")
        + f"<h2>Replay</h2>{table}"
        "<h2>Held-out segments</h2>"
        '<p class="note">Not used by the fit: the recording beside the fitted simulator '
        "and the simulator as configured before.</p>"
        + _plots(held, held_configured, "held")
        + "</body></html>\n"
    )
