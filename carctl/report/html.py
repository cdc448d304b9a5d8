"""One self-contained HTML report for one or more runs: inline CSS and SVG, nothing fetched.

Per run (as the seed's reports had it, docs/recording.md#reports): speed over time t and
distance d, speed against the driver's speed limit over t and d, acceleration raw and
smoothed over t and d, steering over t, the trajectory when the simulator logged one, and
the summary figures. With several runs a
comparison table and overlaid plots follow (the seed's appendices O and T).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from datetime import UTC, datetime
from html import escape
from pathlib import Path

import numpy as np

from carctl.report.runs import FloatArray, Run, RunSummary, read_run, summarize
from carctl.report.style import BASE_CSS
from carctl.report.svg import PALETTE, Series, line_plot

_CSS = BASE_CSS

DEFAULT_SMOOTH = 10


def _num(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:.{digits}f}"


def _clock(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "–"
    minutes, rest = divmod(seconds, 60.0)
    return f"{int(minutes)}:{rest:05.2f}"


def moving_average(values: FloatArray, window: int) -> FloatArray:
    """Trailing mean over ``window`` samples (fewer at the start), NaN-tolerant."""
    window = max(1, window)
    finite = np.isfinite(values)
    sums = np.cumsum(np.where(finite, values, 0.0))
    counts = np.cumsum(finite)
    sums[window:] = sums[window:] - sums[:-window]
    counts[window:] = counts[window:] - counts[:-window]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _smooth_window(run: Run) -> int:
    values = run.column("AverageSmooth")
    finite = values[np.isfinite(values)]
    return int(finite[0]) if finite.size and finite[0] >= 1 else DEFAULT_SMOOTH


def summary_rows(summary: RunSummary) -> list[tuple[str, str, str]]:
    """(key, label, value) for the summary table; the key is the cell's class."""
    laps = summary.laps
    rows = [
        ("v_max", "v<sub>max</sub> (m/s)", _num(summary.v_max)),
        ("v_avg", "v<sub>avg</sub> (m/s)", _num(summary.v_avg)),
        ("distance", "distance (m)", _num(summary.distance, 1)),
        ("duration", "duration", f"{_clock(summary.duration)} ({_num(summary.duration, 1)} s)"),
        ("a_min", "a<sub>min</sub> (m/s²)", _num(summary.a_min)),
        ("a_max", "a<sub>max</sub> (m/s²)", _num(summary.a_max)),
        ("samples", "samples", str(summary.rows)),
        ("laps", "laps", str(len(laps))),
    ]
    if summary.v_max_measured is not None:
        rows.insert(2, ("v_max_measured", "v<sub>max</sub> measured", _num(summary.v_max_measured)))
        rows.insert(3, ("v_avg_measured", "v<sub>avg</sub> measured", _num(summary.v_avg_measured)))
    if laps:
        rows.append(("best_lap", "best lap", _clock(summary.best_lap)))
        rows.append(("mean_lap", "mean lap", _clock(summary.mean_lap)))
        rows.append(("lap_times", "lap times", ", ".join(_clock(t) for t in laps)))
    return rows


def _run_section(index: int, run: Run, summary: RunSummary) -> str:
    rid = f"run{index + 1}"
    table = "".join(
        f'<tr><th class="name">{label}</th><td class="{key}">{escape(value)}</td></tr>'
        for key, label, value in summary_rows(summary)
    )
    files = ", ".join(escape(p.name) for p in run.paths)
    return (
        f'<section class="run" id="{rid}"><h2>{escape(run.name)}</h2>'
        f'<p class="note">{files}</p><table class="summary">{table}</table>'
        + "".join(_run_plots(rid, run))
        + "</section>"
    )


def _run_plots(rid: str, run: Run) -> list[str]:
    """Each quantity over time and, beside it, over distance; the steering; the path."""
    t = run.column("Time")
    plots: list[str] = []
    for key, (t_title, d_title), ylabel, lines in _paired_series(run):
        d = run.column("Distance")
        over_d = [Series(s.label, d, s.y, s.color, s.width, s.opacity) for s in lines]
        plots.append(line_plot(f"{rid}-{key}-t", t_title, "t (s)", ylabel, lines, kind=f"{key}-t"))
        plots.append(line_plot(f"{rid}-{key}-d", d_title, "d (m)", ylabel, over_d, kind=f"{key}-d"))
    steering = [Series("steering", t, run.column("Angle"), PALETTE[5])]
    title = "Steering angle over t"
    plots.append(
        line_plot(f"{rid}-steering-t", title, "t (s)", "angle (°)", steering, kind="steering-t")
    )
    if run.has("SimX") and run.has("SimY"):
        path = [Series("path", run.column("SimX"), run.column("SimY"), PALETTE[0])]
        title = "Trajectory (simulator)"
        plots.append(
            line_plot(f"{rid}-path", title, "x (m)", "y (m)", path, kind="path", height=500,
                      equal_aspect=True)
        )  # fmt: skip
    return plots


def _paired_series(run: Run) -> list[tuple[str, tuple[str, str], str, list[Series]]]:
    """(key, (title over t, title over d), y label, series over t) of the paired plots."""
    t = run.column("Time")
    speed = run.column("Speed")
    speed_lines = [Series("v commanded", t, speed, PALETTE[0])]
    if run.has("SpeedMeasured"):
        speed_lines.append(Series("v measured", t, run.column("SpeedMeasured"), PALETTE[2]))
    if run.has("SimSpeed"):
        speed_lines.append(Series("v true (sim)", t, run.column("SimSpeed"), PALETTE[4]))
    limit = "Speed v and the driver's max speed over"
    accel = "Acceleration a over"
    smoothed = f"a smoothed ({_smooth_window(run)})"
    return [
        ("speed", ("Speed v over time t", "Speed v over distance d"), "v (m/s)", speed_lines),
        (
            "limit",
            (f"{limit} t", f"{limit} d"),
            "v (m/s)",
            [
                Series("v", t, speed, PALETTE[0]),
                Series("v_max (driver)", t, run.column("Maxspeed"), PALETTE[1]),
            ],
        ),
        (
            "accel",
            (f"{accel} t, raw and smoothed", f"{accel} d, raw and smoothed"),
            "a (m/s²)",
            [
                Series("a", t, run.column("Acceleration"), PALETTE[0], 1.0, 0.45),
                Series(smoothed, t, run.column("AccelerationSmooth"), PALETTE[3], 1.6),
            ],
        ),
    ]


def _comparison(runs: list[Run], summaries: list[RunSummary]) -> str:
    keys = [(key, label) for key, label, _ in summary_rows(summaries[0])[:8]]
    head = '<th class="name">run</th>' + "".join(f"<th>{label}</th>" for _, label in keys)
    head += "<th>best lap</th><th>mean lap</th>"
    body = []
    for run, summary in zip(runs, summaries, strict=True):
        values = {key: value for key, _, value in summary_rows(summary)}
        cells = "".join(f'<td class="{k}">{escape(values.get(k, "–"))}</td>' for k, _ in keys)
        cells += f'<td class="best_lap">{_clock(summary.best_lap)}</td>'
        cells += f'<td class="mean_lap">{_clock(summary.mean_lap)}</td>'
        body.append(f'<tr><td class="name">{escape(run.name)}</td>{cells}</tr>')

    def overlay(column: str, x_column: str, smooth: bool) -> list[Series]:
        out = []
        for i, run in enumerate(runs):
            y = run.column(column)
            if smooth:
                y = moving_average(y, _smooth_window(run))
            out.append(Series(run.name, run.column(x_column), y, PALETTE[i % len(PALETTE)]))
        return out

    specs: list[tuple[str, str, str, str, str, Callable[[], list[Series]]]] = [
        (
            "cmp-speed-t",
            "Comparison: speed v over t",
            "t (s)",
            "v (m/s)",
            "cmp-speed-t",
            lambda: overlay("Speed", "Time", False),
        ),
        (
            "cmp-speed-d",
            "Comparison: speed v over d, smoothed",
            "d (m)",
            "v (m/s)",
            "cmp-speed-d",
            lambda: overlay("Speed", "Distance", True),
        ),
        (
            "cmp-accel-t",
            "Comparison: acceleration a over t, smoothed",
            "t (s)",
            "a (m/s²)",
            "cmp-accel-t",
            lambda: overlay("AccelerationSmooth", "Time", False),
        ),
        (
            "cmp-accel-d",
            "Comparison: acceleration a over d, smoothed",
            "d (m)",
            "a (m/s²)",
            "cmp-accel-d",
            lambda: overlay("AccelerationSmooth", "Distance", False),
        ),
    ]
    plots = "".join(
        line_plot(pid, title, xl, yl, make(), kind=kind) for pid, title, xl, yl, kind, make in specs
    )
    return (
        '<section id="comparison"><h2>Comparison</h2><table class="comparison">'
        f"<tr>{head}</tr>{''.join(body)}</table>{plots}</section>"
    )


def render_report(runs: list[Run], generated: datetime | None = None) -> str:
    """The whole HTML document as a string."""
    summaries = [summarize(run) for run in runs]
    stamp = (generated or datetime.now(UTC)).strftime("%Y-%m-%d %H:%M:%S %Z")
    sections = [
        _run_section(i, run, s) for i, (run, s) in enumerate(zip(runs, summaries, strict=True))
    ]
    if len(runs) > 1:
        sections.append(_comparison(runs, summaries))
    title = "carctl telemetry report: " + ", ".join(run.name for run in runs)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>"
        f'<h1>{escape(title)}</h1><p class="note">Generated {escape(stamp)} by carctl report;'
        " speeds are commanded speeds unless marked measured.</p>"
        + "".join(sections)
        + "</body></html>\n"
    )


def generate_report(runs: list[Path], out: Path) -> None:
    """Read the runs and write the report to ``out`` atomically (temp file, then rename)."""
    if not runs:
        raise ValueError("no runs to report")
    loaded = [read_run(path) for path in runs]
    document = render_report(loaded)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.write_text(document, encoding="utf-8")
    tmp.replace(out)
