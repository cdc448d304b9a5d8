"""The progress line of a search: trials done, best so far, ETA (no Optuna here)."""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO


def clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    s = round(seconds)
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def line(
    done: int, total: int, best: float | None, best_trial: int | None, pruned: int, eta_s: float
) -> str:
    width = 20
    filled = min(width, round(width * done / total)) if total else width
    bar = "#" * filled + "." * (width - filled)
    best_txt = f"best {best:.3f} s (trial {best_trial})" if best is not None else "best -"
    return f"[{bar}] {done}/{total} trials, {pruned} pruned, {best_txt}, ETA {clock(eta_s)}"


class Progress:
    """Redraws one line on a terminal; on a pipe or a log file, one line per trial."""

    def __init__(self, total: int, done: int = 0, out: TextIO | None = None) -> None:
        self.total = total
        self.start_done = done
        self.out = out or sys.stderr
        self.t0 = time.perf_counter()
        self.tty = self.out.isatty()

    def eta(self, done: int) -> float:
        new = done - self.start_done
        if new <= 0:
            return math.inf
        rate = new / (time.perf_counter() - self.t0)
        return max(0, self.total - done) / rate

    def show(self, done: int, best: float | None, best_trial: int | None, pruned: int) -> None:
        text = line(done, self.total, best, best_trial, pruned, self.eta(done))
        if self.tty:
            print("\r" + text, end="", file=self.out, flush=True)
        else:
            print(text, file=self.out, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.out, flush=True)
