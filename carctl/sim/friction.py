"""The simulated floor's friction where it is not uniform: round patches with their own μ.

A wet patch, a dusty corner, a rubbered-in line: regions of ``[sim] mu_patches`` (or
``carctl sim --mu-map FILE``) where the tyres grip differently from the rest of the floor.
The world asks for the μ under the car's centre before each advance (every 5-15 ms of
simulated time), so a patch takes effect within a few centimetres of its edge. A patch
may also hold only from ``start`` to ``end`` seconds of simulated time: one as large as
the track that starts at 60 s is rain beginning mid-run. Without patches the world never
asks, and a run is the same to the bit as it always was.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from pydantic import TypeAdapter, ValidationError

from carctl.config import MuPatch
from carctl.errors import UsageError


class MuMap:
    """Friction at a point: the last patch that holds it, else the floor's own μ."""

    def __init__(self, base: float, patches: Sequence[MuPatch]) -> None:
        self.base = base
        # Checked from the last: a later patch lies over an earlier one.
        self._patches = [
            (p.x, p.y, p.radius * p.radius, p.mu, p.start, math.inf if p.end is None else p.end)
            for p in reversed(patches)
        ]

    def at(self, x: float, y: float, t: float = 0.0) -> float:
        """μ at (x, y) at simulated time ``t``."""
        for px, py, r2, mu, start, end in self._patches:
            dx, dy = x - px, y - py
            if dx * dx + dy * dy <= r2 and start <= t < end:
                return mu
        return self.base


_PATCHES = TypeAdapter(list[MuPatch])


def read_mu_map(path: Path) -> list[MuPatch]:
    """A JSON list of ``{"x", "y", "radius", "mu"}`` (optionally ``"start"``, ``"end"``:
    seconds of simulated time); a bad file stops with the reason."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError("--mu-map", str(path), f"cannot read: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError("--mu-map", str(path), f"not valid JSON: {exc}") from None
    try:
        return _PATCHES.validate_python(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        raise UsageError(str(path), where, e["msg"]) from None
