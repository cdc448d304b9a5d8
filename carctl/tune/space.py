"""The search space, built from the live-parameter schema (no Optuna here).

Each searched parameter becomes a :class:`Dimension` with the schema's range, step and
choices; a ``log`` hint in the schema (the PID gains) samples it on a log scale. The
driver's own default is always inside, on the step grid, because it is enqueued as the
first trial: a search must first show what the defaults do.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

from carctl.errors import UsageError
from carctl.params import GROUPS, ParamError, resolve, schema

FIXED = frozenset({"general.driver"})
"""Never searched: ``--driver`` names the driver."""

WF5_LINE_AND_SPEED = (
    "wall_following.max_speed",
    "wall_following.min_speed",
    "wall_following.brake_safety_margin",
    "wall_following.max_predicted_distance",
    "wall_following.radius_curve_entry_proportion",
    "wall_following.advanced_trajectory",
    "wall_following.advanced_trajectory_distance",
    "wall_following.min_possible_steering_angle",
    "wall_following.max_steering_angle",
    "wall_following.safety_wall_distance",
    "wall_following.target_method",
    "wall_following.pid_p",
    "wall_following.pid_i",
    "wall_following.pid_d",
    "wall_following.anti_windup",
    "general.dynamic_friction",
)
"""WF5's parameters that shape its speed and line. The rest of its group switches sensor
windows and whole stages (``use_voxel``, ``use_obstacle_avoidance``): name them with
``--groups``/``--params-only`` to search them too."""

DRIVER_DEFAULTS: dict[str, tuple[str, ...]] = {
    "wf5": WF5_LINE_AND_SPEED,
    "ql": WF5_LINE_AND_SPEED,  # WF5 underneath, the learned deltas on top
    "imitation": ("wall_following.max_speed", "general.dynamic_friction"),
    "wf2": tuple(f"wf2.{n}" for n in GROUPS["wf2"].model_fields),
    "disparity": tuple(f"disparity.{n}" for n in GROUPS["disparity"].model_fields),
}
"""What is searched without ``--groups`` or ``--params-only``."""


class Kind(Enum):
    FLOAT = "float"
    INT = "int"
    CHOICE = "choice"  # enums and booleans


@dataclass(frozen=True)
class Dimension:
    """One searched parameter: ``key`` is ``group.name``."""

    key: str
    kind: Kind
    default: Any
    low: float = 0.0
    high: float = 0.0
    step: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    def value(self, raw: Any) -> Any:
        """A sampled value as the parameter store takes it (ints as int, floats on the
        step grid without floating-point dust)."""
        if self.kind is Kind.INT:
            return int(raw)
        if self.kind is Kind.FLOAT:
            return round(float(raw), 10)
        return raw

    def describe(self) -> str:
        if self.kind is Kind.CHOICE:
            return f"{self.key} in {list(self.choices)}"
        scale = ", log" if self.log else ""
        step = f" step {self.step:g}" if self.step and not self.log else ""
        return f"{self.key} in [{self.low:g}, {self.high:g}]{step}{scale}"


@dataclass(frozen=True)
class SpaceRequest:
    """What the command line asked for."""

    driver: str
    groups: tuple[str, ...] = ()
    names: tuple[str, ...] = ()
    ranges: Mapping[str, tuple[float, float]] | None = None  # key or name -> (low, high)


def _entries() -> dict[str, dict[str, Any]]:
    return {f"{e['group']}.{e['name']}": e for e in schema()}


def _selected(req: SpaceRequest) -> list[str]:
    if req.groups and req.names:
        raise UsageError("--params-only", ",".join(req.names), "give --groups or it, not both")
    if req.names:
        keys = []
        for name in req.names:
            try:
                g, p = resolve(name, "--params-only")
            except ParamError as exc:
                raise UsageError("--params-only", name, exc.reason) from None
            keys.append(f"{g}.{p}")
        return keys
    if req.groups:
        keys = []
        for g in req.groups:
            if g not in GROUPS:
                known = ", ".join(GROUPS)
                raise UsageError("--groups", g, f"unknown group (known: {known})")
            keys.extend(f"{g}.{p}" for p in GROUPS[g].model_fields)
        return keys
    if req.driver not in DRIVER_DEFAULTS:
        raise UsageError(
            "--driver", req.driver, "no default search space: name --groups or --params-only"
        )
    return list(DRIVER_DEFAULTS[req.driver])


def _grid(default: float, low: float, high: float, step: float) -> tuple[float, float]:
    """``low``/``high`` moved inward onto the step grid through ``default``."""
    lo = default - math.floor((default - low) / step + 1e-9) * step
    hi = default + math.floor((high - default) / step + 1e-9) * step
    return round(lo, 10), round(hi, 10)


def _numeric(key: str, e: dict[str, Any], rng: tuple[float, float] | None) -> Dimension:
    kind = Kind.INT if e["type"] == "int" else Kind.FLOAT
    default = e["default"]
    low, high = float(e["min"]), float(e["max"])
    if rng is not None:
        lo, hi = rng
        if not low <= lo < hi <= high:
            raise UsageError("--range", key, f"needs {low:g} <= LOW < HIGH <= {high:g}")
        if not lo <= default <= hi:
            raise UsageError(
                "--range", key, f"must hold the default {default} (the first trial runs it)"
            )
        low, high = lo, hi
    step = e.get("step")
    log = bool(e.get("log"))
    if log:
        # A log scale cannot reach 0: it starts one step above (the smallest setting the
        # HUD offers that is not "off"), and spans ratios rather than steps.
        low = max(low, float(step) if step else high * 1e-3)
        return Dimension(key, kind, default, low, high, None, True)
    if step:
        low, high = _grid(float(default), low, high, float(step))
    return Dimension(key, kind, default, low, high, float(step) if step else None)


def build_space(req: SpaceRequest) -> list[Dimension]:
    """The dimensions to search, in schema order; unknown or fixed names stop with why."""
    entries = _entries()
    ranges = {}
    for name, rng in (req.ranges or {}).items():
        try:
            g, p = resolve(name, "--range")
        except ParamError as exc:
            raise UsageError("--range", name, exc.reason) from None
        ranges[f"{g}.{p}"] = rng
    keys = _selected(req)
    for key in keys if req.names else ():
        if key in FIXED:
            raise UsageError("--params-only", key, "the driver is chosen with --driver")
    wanted = [k for k in entries if k in set(keys) and k not in FIXED]
    for key in ranges:
        if key not in wanted:
            raise UsageError("--range", key, "not in the search space")
        if entries[key]["type"] not in ("int", "float"):
            raise UsageError("--range", key, "has choices, not a range")
    out: list[Dimension] = []
    for key in wanted:
        e = entries[key]
        if e["type"] == "enum":
            out.append(Dimension(key, Kind.CHOICE, e["default"], choices=tuple(e["choices"])))
        elif e["type"] == "bool":
            out.append(Dimension(key, Kind.CHOICE, e["default"], choices=(False, True)))
        else:
            out.append(_numeric(key, e, ranges.get(key)))
    if not out:
        raise UsageError("--params-only", ",".join(keys), "nothing left to search")
    return out


def defaults(space: Sequence[Dimension]) -> dict[str, Any]:
    """The first trial: every searched parameter at its default."""
    return {d.key: d.default for d in space}


def changes(space: Iterable[Dimension], values: Mapping[str, Any]) -> dict[str, Any]:
    """A trial's sampled values as ``{"group.name": value}`` for :meth:`ParamStore.update`."""
    return {d.key: d.value(values[d.key]) for d in space if d.key in values}


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``NAME=LOW:HIGH`` -> (name, (low, high))."""
    name, sep, rest = text.partition("=")
    lo, sep2, hi = rest.partition(":")
    try:
        if not (sep and sep2 and name.strip()):
            raise ValueError
        return name.strip(), (float(lo), float(hi))
    except ValueError:
        raise UsageError("--range", text, "expected NAME=LOW:HIGH, e.g. max_speed=6:14") from None
