"""The tuning report: one HTML file with inline CSS and SVG, nothing fetched (no Optuna here).

Optimisation history (every trial's cost and the best so far), parameter importances,
the best against the defaults, the validation table and the command that made it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from html import escape
from typing import Any

from optuna.trial import TrialState

from carctl.report.style import BASE_CSS
from carctl.tune.objective import RunOutcome

_CSS = BASE_CSS + (
    "tr.pass td{background:#eefbea}tr.fail td{background:#fdecec}\n"
    "svg{display:block;margin:.8em 0;font-size:11px;background:#fff}\n"
    "pre{background:#f6f6f6;padding:.6em;white-space:pre-wrap}\n"
)
_W, _H, _L, _R, _T, _B = 900, 300, 60, 14, 14, 40
BEST_COLOR = "#d62728"


COLORS = {TrialState.COMPLETE: "#1f77b4", TrialState.PRUNED: "#bbbbbb"}


@dataclass(frozen=True)
class TrialPoint:
    number: int
    state: TrialState
    value: float | None  # the cost (PRUNED: the last reported one)
    duration_s: float | None = None


@dataclass
class CandidateRow:
    label: str
    trial: int | None
    search_cost: float | None
    passed: bool
    mean_lap: float
    outcomes: list[RunOutcome] = field(default_factory=list)
    chosen: bool = False


@dataclass
class TuneReport:
    study: str
    command: str
    driver: str
    space: list[str]
    search_runs: str
    trials: list[TrialPoint]
    importances: dict[str, float]
    defaults: dict[str, Any]
    best: dict[str, Any]
    best_trial: int | None
    default_cost: float | None
    best_cost: float | None
    validation: list[CandidateRow]
    validation_runs: str
    written: str
    notes: list[str] = field(default_factory=list)
    generated: datetime = field(default_factory=lambda: datetime.now(UTC))


def _fmt(v: float | None, digits: int = 3) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / max(1, n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def history_svg(trials: Sequence[TrialPoint]) -> str:
    """Each trial's cost as a dot (pruned ones grey) and the best so far as a red step line;
    costs above three times the defaults' are drawn at the top edge."""
    pts = [t for t in trials if t.value is not None and math.isfinite(t.value)]
    if not pts:
        return '<p class="note">No trial has finished yet.</p>'
    values = sorted(float(t.value) for t in pts if t.value is not None)
    cap = values[0] * 3.0 if values[0] > 0 else values[-1]
    y0, y1 = values[0], min(values[-1], cap)
    if y1 - y0 < 1e-9:
        y0, y1 = y0 - 1.0, y1 + 1.0
    pad = (y1 - y0) * 0.05
    y0, y1 = y0 - pad, y1 + pad
    x0, x1 = -0.5, max(t.number for t in trials) + 0.5
    pw, ph = _W - _L - _R, _H - _T - _B

    def px(x: float) -> float:
        return _L + (x - x0) / (x1 - x0) * pw

    def py(y: float) -> float:
        return _T + ph - (min(y, y1) - y0) / (y1 - y0) * ph

    out = [
        f'<svg id="history" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {_W} {_H}" '
        f'width="{_W}" height="{_H}" role="img" aria-label="optimisation history">',
        f'<rect x="{_L}" y="{_T}" width="{pw}" height="{ph}" class="frame"/>',
    ]
    for ty in _ticks(y0, y1):
        out.append(
            f'<line x1="{_L}" x2="{_L + pw}" y1="{py(ty):.1f}" y2="{py(ty):.1f}" class="grid"/>'
            f'<text x="{_L - 5}" y="{py(ty) + 4:.1f}" text-anchor="end">{ty:g}</text>'
        )
    for tx in _ticks(max(0.0, x0), x1, 10):
        out.append(f'<text x="{px(tx):.1f}" y="{_T + ph + 14}" text-anchor="middle">{tx:g}</text>')
    for t in pts:
        color = COLORS.get(t.state, "#999")
        out.append(
            f'<circle cx="{px(t.number):.1f}" cy="{py(float(t.value or 0)):.1f}" r="3" '
            f'fill="{color}"><title>trial {t.number} {t.state.name}: '
            f"{_fmt(t.value)} s</title></circle>"
        )
    best = math.inf
    path: list[str] = []
    for t in sorted(pts, key=lambda t: t.number):
        if t.state is TrialState.COMPLETE and t.value is not None and t.value < best:
            if path:
                path.append(f"H{px(t.number):.1f}")
            best = t.value
            path.append(f"{'L' if path else 'M'}{px(t.number):.1f} {py(best):.1f}")
    if path:
        path.append(f"H{px(x1):.1f}")
        out.append(
            f'<path d="{"".join(path)}" fill="none" stroke="{BEST_COLOR}" stroke-width="2"/>'
        )
    out.append(
        f'<text x="{_L + pw / 2}" y="{_H - 6}" text-anchor="middle">trial</text>'
        f'<text transform="translate(14 {_T + ph / 2}) rotate(-90)" text-anchor="middle">'
        "cost (s): mean lap time + penalties</text></svg>"
    )
    return "".join(out)


def importance_svg(importances: dict[str, float]) -> str:
    if not importances:
        return '<p class="note">Too few complete trials to rank the parameters.</p>'
    items = sorted(importances.items(), key=lambda kv: -kv[1])
    row, label_w, bar_w = 20, 300, 520
    h = row * len(items) + 10
    out = [
        f'<svg id="importances" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {_W} {h}" '
        f'width="{_W}" height="{h}" role="img" aria-label="parameter importances">'
    ]
    top = max(v for _, v in items) or 1.0
    for i, (name, v) in enumerate(items):
        y = 5 + i * row
        w = bar_w * v / top
        out.append(
            f'<text x="{label_w - 6}" y="{y + 13}" text-anchor="end">{escape(name)}</text>'
            f'<rect x="{label_w}" y="{y + 2}" width="{w:.1f}" height="{row - 6}" fill="#1f77b4"/>'
            f'<text x="{label_w + w + 5:.1f}" y="{y + 13}">{v:.3f}</text>'
        )
    out.append("</svg>")
    return "".join(out)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], classes: Sequence[str] = ()) -> str:
    th = "".join(
        f'<th class="{"name" if i == 0 else ""}">{escape(h)}</th>' for i, h in enumerate(head)
    )
    body = []
    for r, cells in enumerate(rows):
        cls = f' class="{classes[r]}"' if r < len(classes) and classes[r] else ""
        tds = "".join(
            f'<td class="{"name" if i == 0 else ""}">{escape(c)}</td>' for i, c in enumerate(cells)
        )
        body.append(f"<tr{cls}>{tds}</tr>")
    return f"<table><tr>{th}</tr>{''.join(body)}</table>"


def best_vs_default(rep: TuneReport) -> str:
    rows = [["cost (s)", _fmt(rep.default_cost), _fmt(rep.best_cost)]]
    for key in rep.defaults:
        d, b = rep.defaults[key], rep.best.get(key, rep.defaults[key])
        rows.append([key, f"{d}", f"{b}" if b != d else f"{b} (same)"])
    head = ["", "defaults (trial 0)", f"best (trial {rep.best_trial})"]
    return _table(head, rows)


def validation_table(rows: Sequence[CandidateRow]) -> str:
    if not rows:
        return '<p class="note">No validation ran (the search was interrupted).</p>'
    head = [
        "candidate",
        "search cost",
        "track",
        "seed",
        "μ",
        "laps",
        "mean lap (s)",
        "crash",
        "trips",
        "min clearance (m)",
    ]
    cells: list[list[str]] = []
    classes: list[str] = []
    for c in rows:
        label = c.label + (" ← written" if c.chosen else "")
        for o in c.outcomes:
            mean = sum(o.laps) / len(o.laps) if o.laps else math.nan
            cells.append(
                [
                    label,
                    _fmt(c.search_cost),
                    o.track,
                    str(o.seed),
                    f"{o.mu:g}",
                    f"{len(o.laps)}/{o.laps_wanted}",
                    _fmt(mean),
                    "yes" if o.crashed else "no",
                    str(o.trips),
                    _fmt(o.min_clearance_m),
                ]
            )
            classes.append("pass" if o.clean else "fail")
        if not c.outcomes:
            cells.append([label, _fmt(c.search_cost), "–", "", "", "", "", "", "", ""])
            classes.append("")
    summary = [[c.label, "passes" if c.passed else "fails", _fmt(c.mean_lap)] for c in rows]
    return _table(["candidate", "verdict", "mean lap (s)"], summary) + _table(head, cells, classes)


def render(rep: TuneReport) -> str:
    done = [t for t in rep.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    pruned = sum(t.state is TrialState.PRUNED for t in rep.trials)
    notes = "".join(f"<li>{escape(n)}</li>" for n in rep.notes)
    space = "".join(f"<li><code>{escape(s)}</code></li>" for s in rep.space)
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>carctl tune: {escape(rep.study)}</title><style>{_CSS}</style></head><body>",
        f"<h1>carctl tune: study {escape(rep.study)} ({escape(rep.driver)})</h1>",
        f"<p class='note'>Generated {rep.generated:%Y-%m-%d %H:%M} UTC. "
        f"{len(done)} trials finished, {pruned} of them pruned.</p>",
        "<h2>Command</h2>",
        f"<pre id='command'>{escape(rep.command)}</pre>",
        f"<p>Search runs: {escape(rep.search_runs)}. Validation runs: "
        f"{escape(rep.validation_runs)}. Written: <code>{escape(rep.written)}</code>.</p>",
        f"<ul>{notes}</ul>" if notes else "",
        "<h2>Optimisation history</h2>",
        history_svg(rep.trials),
        "<h2>Parameter importances</h2>",
        "<p class='note'>fANOVA over the complete trials: the share of the cost's variance "
        "each parameter explains.</p>",
        importance_svg(rep.importances),
        "<h2>Best against the defaults</h2>",
        best_vs_default(rep),
        "<h2>Validation on seeds the search never drove</h2>",
        validation_table(rep.validation),
        "<h2>Search space</h2>",
        f"<ul>{space}</ul>",
        "</body></html>",
    ]
    return "\n".join(parts)
