"""The reward-per-episode curve as a small standalone SVG (no plotting dependency)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol
from xml.sax.saxutils import escape

W, H = 760, 340
LEFT, RIGHT, TOP, BOTTOM = 60, 20, 30, 45


class Logged(Protocol):
    @property
    def reward(self) -> float: ...

    @property
    def phase(self) -> str: ...


def moving_average(values: Sequence[float], window: int) -> list[float]:
    out: list[float] = []
    acc = 0.0
    for i, v in enumerate(values):
        acc += v
        if i >= window:
            acc -= values[i - window]
        out.append(acc / min(i + 1, window))
    return out


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo if hi > lo else 1.0
    raw = span / n
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step) + 1)]


def render_curve(history: Sequence[Logged], title: str = "Q-learning: reward per episode") -> str:
    """SVG text: each episode's reward (dots), its 20-episode mean (line), the phases."""
    rewards = [h.reward for h in history]
    n = len(rewards)
    lo = min(rewards, default=0.0)
    hi = max(rewards, default=1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    pw, ph = W - LEFT - RIGHT, H - TOP - BOTTOM

    def sx(i: float) -> float:
        return LEFT + pw * (i / max(1, n - 1))

    def sy(v: float) -> float:
        return TOP + ph * (1.0 - (v - lo) / (hi - lo))

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
        f'viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="11">',
        f'<rect width="{W}" height="{H}" fill="white"/>',
        f'<text x="{W / 2}" y="18" text-anchor="middle" font-size="13">{escape(title)}</text>',
        f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>',
    ]
    for v in _ticks(lo, hi):
        y = sy(v)
        parts.append(
            f'<line x1="{LEFT}" x2="{LEFT + pw}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>'
        )
        parts.append(f'<text x="{LEFT - 5}" y="{y + 4:.1f}" text-anchor="end">{v:g}</text>')
    for v in _ticks(0.0, float(max(1, n - 1))):
        x = sx(v)
        parts.append(f'<text x="{x:.1f}" y="{TOP + ph + 15}" text-anchor="middle">{v:g}</text>')
    parts.append(
        f'<text x="{LEFT + pw / 2}" y="{H - 8}" text-anchor="middle">episode</text>'
        f'<text x="14" y="{TOP + ph / 2}" text-anchor="middle" '
        f'transform="rotate(-90 14 {TOP + ph / 2})">reward</text>'
    )
    for i in range(1, n):
        if history[i].phase != history[i - 1].phase:
            x = sx(i)
            parts.append(
                f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{TOP}" y2="{TOP + ph}" '
                f'stroke="#999" stroke-dasharray="4 3"/>'
            )
    starts = [0] + [i for i in range(1, n) if history[i].phase != history[i - 1].phase]
    for i in starts:
        parts.append(f'<text x="{sx(i) + 4:.1f}" y="{TOP + 12}">{escape(history[i].phase)}</text>')
    dots = "".join(
        f'<circle cx="{sx(i):.1f}" cy="{sy(v):.1f}" r="1.3"/>' for i, v in enumerate(rewards)
    )
    parts.append(f'<g fill="#9bb8d8">{dots}</g>')
    mean = moving_average(rewards, 20)
    path = " ".join(f"{sx(i):.1f},{sy(v):.1f}" for i, v in enumerate(mean))
    parts.append(f'<polyline points="{path}" fill="none" stroke="#c0392b" stroke-width="1.6"/>')
    parts.append(
        f'<text x="{LEFT + pw - 4}" y="{TOP + ph - 6}" text-anchor="end" fill="#c0392b">'
        "20-episode mean</text>"
    )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def write_curve(path: Path, history: Sequence[Logged]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_curve(history))
