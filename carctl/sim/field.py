"""Several cars on one track: a world per car, advanced together.

Each car keeps its own :class:`~carctl.sim.world.World` (vehicle, LiDAR noise, lap timer,
collisions with the walls and boxes), so a car alone runs exactly as it always did. The
field joins them: every car's LiDAR sees the others' bodies (boxes of the car's length and
width where they are at the scan), and after each advance the field looks for contacts
between cars, a crash for both, with who ran into whom, where and how fast they closed.
A crashed car stops where it is and stays there, an obstacle for the others.

The :class:`Scoreboard` keeps the race: each car's distance along the track, positions,
passes, the smallest gap between two cars and how closely one followed another.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from carctl.messages import CONTROL_DT, FloatArray
from carctl.sim import footprint as fp
from carctl.sim.laptimer import LapEvent
from carctl.sim.runner import EventClock, Pilot, Referee, RunResult
from carctl.sim.track import Track
from carctl.sim.world import Crash, World

SEARCH = 60
"""Centre-line samples searched either side of a car's last one (3 m at 5 cm spacing)."""

CLOSE_BEHIND_S = 3.0
"""A car whose front is within this time (at its speed) of the car ahead's rear follows it."""

EVENTS_SHOWN = 50
"""Passes and contacts listed in full in a result (all are counted)."""


def footprint_of(world: World) -> fp.Footprint:
    s = world.state
    car = world.config.car
    return fp.Footprint(s.x, s.y, s.yaw, car.length / 2.0, car.width / 2.0)


def ground_velocity(world: World) -> tuple[float, float]:
    s = world.state
    c, si = math.cos(s.yaw), math.sin(s.yaw)
    return c * s.vx - si * s.vy, si * s.vx + c * s.vy


@dataclass(frozen=True)
class Contact:
    """Two cars touched: ``striker`` ran into ``struck`` (its own velocity pointed more
    toward the other car than the other's did toward it)."""

    time: float
    x: float
    y: float
    striker: str
    struck: str
    closing_speed: float
    striker_speed: float
    struck_speed: float

    def to_json(self) -> dict[str, object]:
        return {
            "time": round(self.time, 3),
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "striker": self.striker,
            "struck": self.struck,
            "closing_speed": round(self.closing_speed, 3),
            "striker_speed": round(self.striker_speed, 3),
            "struck_speed": round(self.struck_speed, 3),
        }


@dataclass(frozen=True)
class Pass:
    """``passer`` got ahead of ``passed`` by a car length, in its own lap ``lap``."""

    time: float
    passer: str
    passed: str
    lap: int
    s: float
    x: float
    y: float

    def to_json(self) -> dict[str, object]:
        return {
            "time": round(self.time, 3),
            "passer": self.passer,
            "passed": self.passed,
            "lap": self.lap,
            "s": round(self.s, 2),
            "x": round(self.x, 3),
            "y": round(self.y, 3),
        }


class Progress:
    """A car's distance along the centre line since the start, laps included."""

    def __init__(self, track: Track, x: float, y: float, start: float) -> None:
        self.track = track
        self.n = len(track.centerline)
        self.ds = track.length / self.n
        d = track.centerline - np.array([x, y])
        self.index = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        self.distance = start

    def update(self, x: float, y: float) -> float:
        idx = (self.index + np.arange(-SEARCH, SEARCH + 1)) % self.n
        d = self.track.centerline[idx] - np.array([x, y])
        k = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        if k in (0, 2 * SEARCH):  # moved farther than the window (a teleport): look everywhere
            d = self.track.centerline - np.array([x, y])
            new = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        else:
            new = int(idx[k])
        step = (new - self.index + self.n // 2) % self.n - self.n // 2
        self.index = new
        self.distance += step * self.ds
        return self.distance

    @property
    def s(self) -> float:
        return self.index * self.ds


@dataclass
class PairStats:
    """Two cars' race against each other; ``a`` is the one listed first."""

    a: int
    b: int
    ahead: int  # +1 while a leads b by a car length, -1 while it trails by one
    passes_a: int = 0
    passes_b: int = 0
    time_a_ahead: float = 0.0
    time_b_ahead: float = 0.0
    min_gap: float = math.inf
    follow_time: list[float] = field(default_factory=lambda: [0.0, 0.0])
    follow_gap_sum: list[float] = field(default_factory=lambda: [0.0, 0.0])


class Scoreboard:
    """Positions, passes, gaps and contacts of the cars of a field."""

    def __init__(self, names: list[str], worlds: list[World], starts: list[float]) -> None:
        self.names = names
        self.worlds = worlds
        track = worlds[0].track
        self.progress = [
            Progress(track, w.state.x, w.state.y, s0) for w, s0 in zip(worlds, starts, strict=True)
        ]
        self.car_length = worlds[0].config.car.length
        n = len(worlds)
        self.position_time = [[0.0] * n for _ in range(n)]
        self.passes: list[Pass] = []
        self.contacts: list[Contact] = []
        self.pairs = [
            PairStats(i, j, 1 if starts[i] > starts[j] else -1)
            for i in range(n)
            for j in range(i + 1, n)
        ]

    def distances(self) -> list[float]:
        return [p.distance for p in self.progress]

    def update(self, dt: float, time: float) -> None:
        d = [
            p.update(w.state.x, w.state.y) if w.crash is None else p.distance
            for p, w in zip(self.progress, self.worlds, strict=True)
        ]
        order = sorted(range(len(d)), key=lambda i: -d[i])
        for place, i in enumerate(order):
            self.position_time[i][place] += dt
        feet = [footprint_of(w) for w in self.worlds]
        for pair in self.pairs:
            self._update_pair(pair, d, feet, dt, time)

    def _update_pair(
        self, pair: PairStats, d: list[float], feet: list[fp.Footprint], dt: float, time: float
    ) -> None:
        a, b = pair.a, pair.b
        lead = d[a] - d[b]
        if lead > 0:
            pair.time_a_ahead += dt
        else:
            pair.time_b_ahead += dt
        if lead > self.car_length and pair.ahead < 0:
            pair.ahead = 1
            pair.passes_a += 1
            self._record_pass(a, b, time)
        elif lead < -self.car_length and pair.ahead > 0:
            pair.ahead = -1
            pair.passes_b += 1
            self._record_pass(b, a, time)
        fa, fb = feet[a], feet[b]
        centres = math.hypot(fa.x - fb.x, fa.y - fb.y)
        if centres - fa.reach - fb.reach < pair.min_gap:
            pair.min_gap = min(pair.min_gap, fp.gap(fa, fb))
        # Following: the one behind, its front within CLOSE_BEHIND_S of the other's rear.
        behind, k = (b, 1) if lead > 0 else (a, 0)
        v = self.worlds[behind].state.speed
        bumper_gap = abs(lead) - self.car_length
        if v > 1.0 and 0.0 < bumper_gap < CLOSE_BEHIND_S * v:
            pair.follow_time[k] += dt
            pair.follow_gap_sum[k] += dt * bumper_gap / v

    def _record_pass(self, passer: int, passed: int, time: float) -> None:
        w = self.worlds[passer]
        self.passes.append(
            Pass(
                time,
                self.names[passer],
                self.names[passed],
                len(w.timer.laps) + 1,
                self.progress[passer].s,
                w.state.x,
                w.state.y,
            )
        )

    def to_json(self) -> dict[str, object]:
        """The field's figures: per car, per pair of cars, and totals."""
        n = len(self.worlds)
        cars = []
        for i, (name, w) in enumerate(zip(self.names, self.worlds, strict=True)):
            mine = [p for p in self.pairs if i in (p.a, p.b)]
            cars.append(
                {
                    "name": name,
                    "laps": [round(x, 3) for x in w.timer.laps],
                    "completed": len(w.timer.laps),
                    "distance_m": round(self.progress[i].distance, 2),
                    "crash": None if w.crash is None else w.crash.to_json(),
                    "position_time_s": {
                        str(k + 1): round(self.position_time[i][k], 3) for k in range(n)
                    },
                    "passes": sum(1 for p in self.passes if p.passer == name),
                    "passed_by_others": sum(1 for p in self.passes if p.passed == name),
                    "min_gap_m": _rounded(min((p.min_gap for p in mine), default=math.inf)),
                    "contacts": sum(1 for c in self.contacts if name in (c.striker, c.struck)),
                }
            )
        return {
            "cars": cars,
            "pairs": [self._pair_json(p) for p in self.pairs],
            "passes": [p.to_json() for p in self.passes[:EVENTS_SHOWN]],
            "contacts": [c.to_json() for c in self.contacts[:EVENTS_SHOWN]],
            "totals": {
                "passes": len(self.passes),
                "contacts": len(self.contacts),
                "min_gap_m": _rounded(min((p.min_gap for p in self.pairs), default=math.inf)),
            },
        }

    def _pair_json(self, p: PairStats) -> dict[str, object]:
        na, nb = self.names[p.a], self.names[p.b]
        following = {}
        for k, name in ((0, na), (1, nb)):
            t = p.follow_time[k]
            following[name] = {
                "time_s": round(t, 3),
                "mean_time_gap_s": round(p.follow_gap_sum[k] / t, 3) if t > 0 else None,
            }
        return {
            "cars": [na, nb],
            "passes": {na: p.passes_a, nb: p.passes_b},
            "time_ahead_s": {na: round(p.time_a_ahead, 3), nb: round(p.time_b_ahead, 3)},
            "min_gap_m": _rounded(p.min_gap),
            "following": following,
        }


def _rounded(x: float) -> float | None:
    return round(x, 3) if math.isfinite(x) else None


class Field:
    """The worlds of the cars on one track, advanced together; car 0 is ours.

    ``starts``: each car's distance along the track ahead of car 0's start (0 for car 0).
    """

    def __init__(self, worlds: list[World], names: list[str], starts: list[float]) -> None:
        if not worlds or len(worlds) != len(names) or len(names) != len(starts):
            raise ValueError("a field needs one name and one start per world")
        if len(set(names)) != len(names):
            raise ValueError(f"car names must differ: {names}")
        self.worlds = worlds
        self.names = names
        self._bodies: list[FloatArray] = []
        self._bodies_time = math.nan
        for i, w in enumerate(worlds):
            w.others = self._others_of(i)
        self.scoreboard = Scoreboard(names, worlds, starts)

    @property
    def time(self) -> float:
        return self.worlds[0].time

    @property
    def contacts(self) -> list[Contact]:
        return self.scoreboard.contacts

    def _others_of(self, i: int) -> Callable[[], FloatArray]:
        def others() -> FloatArray:
            rest = [b for k, b in enumerate(self.bodies()) if k != i]
            out: FloatArray = np.vstack(rest) if rest else np.zeros((0, 4))
            return out

        return others

    def bodies(self) -> list[FloatArray]:
        """Every car's outline now (kept for the scans all cars take at one time)."""
        now = self.time
        if now != self._bodies_time:
            self._bodies = [footprint_of(w).segments() for w in self.worlds]
            self._bodies_time = now
        return self._bodies

    def advance(self, dt: float) -> list[list[LapEvent]]:
        """Every car moves ``dt`` (a crashed one no more), then contacts are looked for and
        the scoreboard updated. Returns each car's lap events."""
        events = [w.advance(dt) for w in self.worlds]
        self._contacts()
        self.scoreboard.update(dt, self.time)
        return events

    def _contacts(self) -> None:
        worlds = self.worlds
        feet = [footprint_of(w) for w in worlds]
        for i in range(len(worlds)):
            for j in range(i + 1, len(worlds)):
                if worlds[i].crash is not None and worlds[j].crash is not None:
                    continue  # both stopped already: nothing new can happen between them
                if fp.touch(feet[i], feet[j]):
                    self._contact(i, j, feet[i], feet[j])

    def _contact(self, i: int, j: int, fi: fp.Footprint, fj: fp.Footprint) -> None:
        wi, wj = self.worlds[i], self.worlds[j]
        vi = (0.0, 0.0) if wi.crash is not None else ground_velocity(wi)
        vj = (0.0, 0.0) if wj.crash is not None else ground_velocity(wj)
        dx, dy = fj.x - fi.x, fj.y - fi.y
        norm = max(math.hypot(dx, dy), 1e-9)
        nx, ny = dx / norm, dy / norm
        toward_i = vi[0] * nx + vi[1] * ny  # i's speed toward j
        toward_j = -(vj[0] * nx + vj[1] * ny)  # j's speed toward i
        closing = toward_i + toward_j
        striker, struck = (i, j) if toward_i >= toward_j else (j, i)
        x, y = fp.contact_point(fi, fj)
        now = self.time
        speeds = (abs(self.worlds[striker].state.speed), abs(self.worlds[struck].state.speed))
        contact = Contact(
            now, x, y, self.names[striker], self.names[struck], closing, speeds[0], speeds[1]
        )
        self.scoreboard.contacts.append(contact)
        for me, other in ((i, j), (j, i)):
            w = self.worlds[me]
            if w.crash is None:
                s = w.state
                w.crash = Crash(now, s.x, s.y, s.speed, self.names[other], me == striker, closing)


class FieldSession:
    """A run of several cars, advanced event by event like
    :class:`~carctl.sim.runner.SimSession`: all cars scan at the LiDAR rate and tick every
    10 ms at the same times; car 0's referee ends the run."""

    def __init__(
        self,
        field: Field,
        pilots: list[Pilot],
        laps: int,
        *,
        track_name: str,
        driver_name: str,
        max_sim_time: float | None = None,
        observer: Callable[[Field], None] | None = None,
    ) -> None:
        if len(pilots) != len(field.worlds):
            raise ValueError("one pilot per car")
        self.field = field
        self.pilots = pilots
        self.observer = observer
        world = field.worlds[0]
        self.world = world
        self.referee = Referee(
            world, laps, track_name=track_name, driver_name=driver_name, max_sim_time=max_sim_time
        )
        self._events = EventClock.starting(world)

    @property
    def done(self) -> bool:
        return self.referee.done

    @property
    def ended(self) -> str:
        return self.referee.ended

    def _moving(self) -> list[tuple[World, Pilot]]:
        return [
            (w, p) for w, p in zip(self.field.worlds, self.pilots, strict=True) if w.crash is None
        ]

    def step(self) -> list[LapEvent]:
        """The events due now for every car still moving, then one advance of the field.
        Returns car 0's lap events."""
        clock = self._events
        now = self.world.time
        cars = self._moving()
        if clock.scan_due(now):
            for w, p in cars:
                p.on_scan(w)
        if clock.tick_due(now):
            for w, p in cars:
                w.command(p.on_tick(w, CONTROL_DT))
            if self.observer is not None:
                self.observer(self.field)
        events = self.field.advance(clock.until_next(now))
        self.referee.check()
        return events[0]

    def result(self) -> RunResult:
        out = self.referee.result()
        out.field_figures = self.field.scoreboard.to_json()
        return out
