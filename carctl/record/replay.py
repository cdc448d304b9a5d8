"""``carctl replay FILE``: the recorded scans through the pipeline again, and what changed.

Each recorded step carries the scan and the vehicle estimate the runtime passed with it,
so the replay calls the driver exactly as the car did (:class:`ScanStepper`: the per-scan
step :class:`carctl.runtime.core.CarCore` runs in every mode, driver swaps and faults
included) with the parameters the car had at that moment: the snapshot from
the start of the recording, then each recorded change at its place in the file. With
nothing overridden a replay therefore reproduces the recorded requests bit for bit; with
``--params``/``--set``/``--driver`` it shows where and how much the new outputs differ.
Overridden parameters stay fixed: recorded changes to them are skipped.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from pydantic import ValidationError

from carctl.config import CarConfig
from carctl.errors import UsageError
from carctl.messages import DriveRequest
from carctl.params import GROUPS, ParamError, ParamStore, resolve
from carctl.pipeline.grip import with_friction
from carctl.pipeline.step import ScanStepper
from carctl.record.reader import ParamEvent, Recording, Step

WINDOW_S = 1.0  # width of the "over time" windows
MAX_LINES = 30  # window lines printed (the JSON has all)


@dataclass
class _Stat:
    max_abs: float = 0.0
    sum_abs: float = 0.0

    def add(self, d: float) -> None:
        a = abs(d)
        self.max_abs = max(self.max_abs, a)
        self.sum_abs += a


@dataclass
class Window:
    """The differences within one ``WINDOW_S`` slice of the recording."""

    start: float
    scans: int = 0
    differing: int = 0
    steering_max: float = 0.0
    speed_max: float = 0.0


@dataclass
class ReplayReport:
    """Where the replayed outputs differ from the recorded ones; ``to_json`` for --json."""

    file: str
    drivers: list[str] = field(default_factory=list)
    recorded_drivers: list[str] = field(default_factory=list)
    scans: int = 0
    compared: int = 0
    differing: int = 0
    presence_mismatch: int = 0  # a request on one side, a fault on the other
    first_divergence_s: float | None = None
    first_divergence_step: int | None = None
    duration_s: float = 0.0
    steering: _Stat = field(default_factory=_Stat)
    speed: _Stat = field(default_factory=_Stat)
    windows: list[Window] = field(default_factory=list)
    overrides: dict[str, Any] = field(default_factory=dict)
    skipped_changes: int = 0
    notes: list[str] = field(default_factory=list)
    complete: bool = True

    @property
    def identical(self) -> bool:
        return self.compared > 0 and self.differing == 0

    def to_json(self) -> dict[str, Any]:
        n = max(self.compared, 1)
        return {
            "file": self.file,
            "drivers": self.drivers,
            "recorded_drivers": self.recorded_drivers,
            "scans": self.scans,
            "compared": self.compared,
            "differing": self.differing,
            "identical": self.identical,
            "presence_mismatch": self.presence_mismatch,
            "first_divergence_s": self.first_divergence_s,
            "first_divergence_step": self.first_divergence_step,
            "duration_s": self.duration_s,
            "steering": {"max_abs": self.steering.max_abs, "mean_abs": self.steering.sum_abs / n},
            "speed": {"max_abs": self.speed.max_abs, "mean_abs": self.speed.sum_abs / n},
            "windows": [
                {
                    "t": w.start,
                    "scans": w.scans,
                    "differing": w.differing,
                    "steering_max": w.steering_max,
                    "speed_max": w.speed_max,
                }
                for w in self.windows
            ],
            "overrides": self.overrides,
            "skipped_changes": self.skipped_changes,
            "complete": self.complete,
            "notes": self.notes,
        }


def _delta(new: float, old: float) -> float:
    """Difference that treats equal non-finite values as equal and others as infinite."""
    if new == old or (math.isnan(new) and math.isnan(old)):
        return 0.0
    d = new - old
    return d if math.isfinite(d) else math.inf


StepSink = Callable[[Step, DriveRequest | None], None]


class Replayer:
    """Feeds one recording through a :class:`ScanStepper` step by step."""

    def __init__(
        self, rec: Recording, car: CarConfig, overrides: dict[str, Any] | None = None
    ) -> None:
        self.rec = rec
        self.report = ReplayReport(str(rec.path), complete=rec.complete)
        self.overrides = {self._key(k): v for k, v in (overrides or {}).items()}
        self.report.overrides = dict(self.overrides)
        snapshot = rec.snapshot
        if snapshot is None:
            raise UsageError(str(rec.path), "", "no parameter snapshot: not a carctl recording")
        self.store = ParamStore()
        self._apply(snapshot, "recording", snapshot=True)
        try:
            self.store.update(self.overrides, "override")
        except ParamError as exc:
            raise UsageError("override", exc.key, exc.reason) from None
        self.stepper = ScanStepper(car, self.store.current.general.driver)
        self._t0: float | None = None
        if rec.problem:
            self.report.notes.append(rec.problem)
        if rec.dropped:
            self.report.notes.append(
                f"{rec.dropped} messages were dropped while recording: the driver's state "
                "after a gap may differ"
            )
        if rec.metadata.get("carctl", {}).get("driver_fresh") == "false":
            self.report.notes.append(
                "recording started mid-run: the driver's controller state (PID) at its start "
                "is unknown, so the first outputs may differ"
            )

    @staticmethod
    def _key(name: str) -> str:
        g, p = resolve(name, "override")
        return f"{g}.{p}"

    def _apply(self, values: dict[str, Any], source: str, *, snapshot: bool) -> None:
        known: dict[str, Any] = {}
        for name, value in values.items():
            g, _, p = name.partition(".")
            if g in GROUPS and p in GROUPS[g].model_fields:
                if name in self.overrides:  # the override stays fixed
                    if not snapshot:
                        self.report.skipped_changes += 1
                    continue
                known[name] = value
            elif snapshot:
                self.report.notes.append(f"recorded parameter {name} is unknown here: ignored")
        if known:
            try:
                self.store.update(known, source)
            except ParamError as exc:
                self.report.notes.append(f"recorded parameters not accepted here: {exc}")

    def feed(self, event: Step | ParamEvent) -> DriveRequest | None:
        """Apply a parameter event, or replay one step and compare it; returns the request."""
        if isinstance(event, ParamEvent):
            if event.kind != "snapshot":  # the snapshot was applied at construction
                self._apply(event.values, "recording", snapshot=False)
            return None
        out = event.output
        if out is None:
            self.report.notes.append(f"scan {event.step} has no recorded output: skipped")
            return None
        if self._t0 is None:
            self._t0 = event.time
        params = self.store.current
        if out.friction is not None and "general.dynamic_friction" not in self.overrides:
            params = with_friction(params, out.friction)  # what adapt_friction gave it
        outcome = self.stepper.step(event.scan, params, out.estimate)
        self._compare(event, out.driver, out.request, outcome.driver, outcome.request)
        return outcome.request

    def _compare(
        self,
        event: Step,
        rec_driver: str,
        old: DriveRequest | None,
        new_driver: str,
        new: DriveRequest | None,
    ) -> None:
        r = self.report
        for names, name in ((r.recorded_drivers, rec_driver), (r.drivers, new_driver)):
            if name not in names:
                names.append(name)
        r.scans += 1
        t = event.time - (self._t0 or 0.0)
        r.duration_s = max(r.duration_s, t)
        start = math.floor(t / WINDOW_S) * WINDOW_S
        if not r.windows or r.windows[-1].start != start:
            r.windows.append(Window(start))
        w = r.windows[-1]
        w.scans += 1
        if old is None and new is None:
            r.compared += 1
            return
        if old is None or new is None:
            r.compared += 1
            r.presence_mismatch += 1
            self._diverged(event, t, w)
            return
        ds, dv = _delta(new.steering, old.steering), _delta(new.speed, old.speed)
        r.compared += 1
        r.steering.add(ds)
        r.speed.add(dv)
        w.steering_max = max(w.steering_max, abs(ds))
        w.speed_max = max(w.speed_max, abs(dv))
        if ds != 0.0 or dv != 0.0:
            self._diverged(event, t, w)

    def _diverged(self, event: Step, t: float, w: Window) -> None:
        r = self.report
        r.differing += 1
        w.differing += 1
        if r.first_divergence_s is None:
            r.first_divergence_s = t
            r.first_divergence_step = event.step


def car_of(rec: Recording, fallback: CarConfig) -> CarConfig:
    """The car constants the recording was made with (drivers use them), else ``fallback``."""
    text = rec.metadata.get("carctl", {}).get("car")
    if not text:
        return fallback
    try:
        return CarConfig.model_validate_json(text)
    except ValidationError:
        return fallback


def replay(
    rec: Recording,
    car: CarConfig,
    overrides: dict[str, Any] | None = None,
    on_step: StepSink | None = None,
) -> ReplayReport:
    """As fast as the CPU allows."""
    return run_through(Replayer(rec, car, overrides), on_step)


def run_through(rp: Replayer, on_step: StepSink | None = None) -> ReplayReport:
    for event in rp.rec.events:
        req = rp.feed(event)
        if on_step is not None and isinstance(event, Step):
            on_step(event, req)
    return rp.report


async def replay_paced(
    rp: Replayer, on_step: StepSink | None = None, *, realtime: bool = True
) -> ReplayReport:
    """In the event loop (for the HUD), paced to the recorded scan times if ``realtime``."""
    wall0 = time.monotonic()
    t0: float | None = None
    for event in rp.rec.events:
        if isinstance(event, Step):
            t0 = event.time if t0 is None else t0
            delay = (event.time - t0) - (time.monotonic() - wall0)
            await asyncio.sleep(max(delay, 0.0) if realtime else 0.0)
        req = rp.feed(event)
        if on_step is not None and isinstance(event, Step):
            on_step(event, req)
    return rp.report


def format_report(r: ReplayReport) -> str:
    n = max(r.compared, 1)
    lines = [
        f"Replay of {r.file}: {r.scans} scans over {r.duration_s:.2f} s, driver "
        f"{', '.join(r.drivers) or '-'} (recorded: {', '.join(r.recorded_drivers) or '-'})",
    ]
    if r.overrides:
        lines.append("overrides: " + ", ".join(f"{k}={v!r}" for k, v in r.overrides.items()))
    if r.identical:
        lines.append(f"identical: all {r.compared} outputs reproduce the recorded ones exactly")
    elif r.compared == 0:
        lines.append("nothing to compare: the recording holds no scans with outputs")
    else:
        mismatch = r.presence_mismatch
        both = f", {mismatch} with a request on one side only" if mismatch else ""
        st, sp = r.steering, r.speed
        lines += [
            f"differ: {r.differing} of {r.compared} outputs, first at "
            f"t={r.first_divergence_s:.3f} s (scan {r.first_divergence_step}){both}",
            f"steering: max |d| {st.max_abs:.5f} rad, mean |d| {st.sum_abs / n:.5f} rad",
            f"speed:    max |d| {sp.max_abs:.4f} m/s, mean |d| {sp.sum_abs / n:.4f} m/s",
            f"over time ({WINDOW_S:g} s windows with differences):",
            "   t [s]  scans  differ  max|d steer| [rad]  max|d speed| [m/s]",
        ]
        shown = [w for w in r.windows if w.differing]
        for w in shown[:MAX_LINES]:
            lines.append(
                f"{w.start:8.1f} {w.scans:6d} {w.differing:7d} {w.steering_max:19.5f}"
                f" {w.speed_max:19.4f}"
            )
        if len(shown) > MAX_LINES:
            lines.append(f"   ... {len(shown) - MAX_LINES} more windows (see --json)")
    if r.skipped_changes:
        lines.append(f"{r.skipped_changes} recorded changes to overridden parameters skipped")
    lines += [f"note: {n_}" for n_ in r.notes]
    return "\n".join(lines)


def print_report(r: ReplayReport, as_json: bool, out: TextIO | None = None) -> None:
    out = out or sys.stdout
    if as_json:
        print(json.dumps(r.to_json()), file=out, flush=True)
    else:
        print(format_report(r), file=out, flush=True)
