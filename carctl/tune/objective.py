"""The objective's arithmetic: simulated runs in, one cost in seconds out (no Optuna here).

A trial drives every (track, seed, μ) of the search. Each run costs its mean lap time plus
penalties, so a set that crashes, trips the car's e-stop or scrapes the walls can never
look better than one that laps cleanly:

* an incomplete run (crash, trip, stuck, time limit) costs the lap time its average speed
  would have given (track length / v_avg) plus ``incomplete_s``; a crash adds ``crash_s``
  and a trip ``trip_s`` on top;
* a footprint that came closer to a wall than ``margin_m`` adds ``clearance_s_per_m`` for
  every metre of the margin it ate (a scrape of 5 cm under a 10 cm margin: +2.5 s at the
  default 50 s/m).

The trial's cost is the mean over its runs. Lap times of different tracks add up as they
are: the objective is the mean lap time over the tracks as asked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Penalties:
    crash_s: float = 30.0
    trip_s: float = 30.0
    incomplete_s: float = 30.0
    margin_m: float = 0.10
    clearance_s_per_m: float = 50.0


@dataclass(frozen=True)
class RunSpec:
    """One simulated run of a trial or a validation."""

    track: str
    seed: int
    mu: float
    laps: int


@dataclass
class RunOutcome:
    """What one run did, in the terms the objective and the report need."""

    track: str
    seed: int
    mu: float
    laps_wanted: int
    laps: list[float] = field(default_factory=list)
    crashed: bool = False
    trips: int = 0
    trip_reason: str = ""
    ended: str = ""
    min_clearance_m: float = math.inf
    distance_m: float = 0.0
    track_length_m: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0

    @property
    def complete(self) -> bool:
        return len(self.laps) >= self.laps_wanted and not self.crashed and self.trips == 0

    @property
    def clean(self) -> bool:
        """What validation asks of a run: every lap, no crash, no trip."""
        return self.complete

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["laps"] = [round(x, 3) for x in self.laps]
        mc = self.min_clearance_m
        out["min_clearance_m"] = round(mc, 4) if math.isfinite(mc) else None
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunOutcome:
        data = dict(data)
        if data.get("min_clearance_m") is None:
            data["min_clearance_m"] = math.inf
        return cls(**data)


def lap_estimate(o: RunOutcome) -> float:
    """The run's mean lap time; for a run that ended before its laps, the lap time its
    average speed so far would give."""
    if o.complete or (o.laps and not (o.crashed or o.trips)):
        return sum(o.laps) / len(o.laps) if o.laps else math.inf
    if o.laps:
        return max(sum(o.laps) / len(o.laps), _by_speed(o))
    return _by_speed(o)


def _by_speed(o: RunOutcome) -> float:
    if o.distance_m <= 1.0 or o.sim_time_s <= 0.0 or o.track_length_m <= 0.0:
        return 10.0 * max(o.track_length_m, 1.0)  # hardly moved: 0.1 m/s
    return o.track_length_m * o.sim_time_s / o.distance_m


def run_cost(o: RunOutcome, p: Penalties) -> float:
    """Seconds: mean lap time plus what the run's failures and scrapes cost."""
    cost = lap_estimate(o)
    if not o.complete:
        cost += p.incomplete_s
    if o.crashed:
        cost += p.crash_s
    if o.trips:
        cost += p.trip_s
    if math.isfinite(o.min_clearance_m):
        cost += p.clearance_s_per_m * max(0.0, p.margin_m - o.min_clearance_m)
    return cost


def trial_cost(outcomes: Sequence[RunOutcome], p: Penalties) -> float:
    """The mean of the runs' costs (inf for no runs)."""
    if not outcomes:
        return math.inf
    return sum(run_cost(o, p) for o in outcomes) / len(outcomes)


def failed(o: RunOutcome) -> bool:
    """A run that stops the trial at once (and prunes it): the car crashed or its e-stop
    tripped."""
    return o.crashed or o.trips > 0


def min_clearance(outcomes: Sequence[RunOutcome]) -> float:
    return min((o.min_clearance_m for o in outcomes), default=math.inf)
