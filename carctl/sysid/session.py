"""``carctl sysid`` from the recordings to the fitted constants, the replays and the files.

Each recording is read and checked, the car's motion is recovered from its scans, the
drive is cut into segments, a share of them is held out, the rest is fitted, and the
held-out ones are replayed with the fitted and the configured constants.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from carctl.config import CarConfig, Config
from carctl.sysid.data import DriveLog, SysidError, load_drive
from carctl.sysid.evaluate import Replay, replay, summary
from carctl.sysid.fit import FitOptions, FitResult, fit
from carctl.sysid.fragment import render_fragment, write_fragment
from carctl.sysid.model import PARAMS, current_values
from carctl.sysid.motion import Segment, cut_segments, track_motion
from carctl.sysid.report import render_report

MIN_SEGMENTS = 6  # segments to fit (1.5 s each) below which the fit is refused


@dataclass(frozen=True)
class SysidOptions:
    hold_out: float = 0.25  # share of the segments replayed, not fitted
    fit: FitOptions = field(default_factory=FitOptions)


@dataclass
class Identification:
    sources: list[Path]
    drives: list[DriveLog]
    car: CarConfig  # the recording's (the first one's)
    fitted_segments: list[Segment]
    held_segments: list[Segment]
    result: FitResult
    held: list[Replay]
    held_configured: list[Replay]
    fitted_figures: dict[str, float]
    held_figures: dict[str, float]


def split(segments: Sequence[Segment], share: float) -> tuple[list[Segment], list[Segment]]:
    """Every k-th segment held out (k = 1 / share), the rest to fit."""
    if share <= 0.0:
        return list(segments), []
    every = max(2, round(1.0 / share))
    held = [s for i, s in enumerate(segments) if i % every == every - 1]
    kept = [s for i, s in enumerate(segments) if i % every != every - 1]
    return kept, held


def identify(
    paths: Sequence[Path],
    config: Config,
    options: SysidOptions | None = None,
    say: Callable[[str], None] = lambda line: None,
) -> Identification:
    """Fit ``config``'s simulated car to the recordings (refused with the reason when they
    cannot show it: :class:`~carctl.sysid.data.SysidError`)."""
    opts = options or SysidOptions()
    if not 0.0 <= opts.hold_out <= 0.5:
        raise SysidError("--hold-out", str(opts.hold_out), "must be between 0 and 0.5")
    mount_x = config.lidar.mount_x
    drives = [load_drive(p, config.car) for p in paths]
    segments: list[Segment] = []
    for i, drive in enumerate(drives):
        say(f"{drive.source}: {drive.duration:.1f} s, {len(drive.scans)} scans; matching scans")
        motion = track_motion(drive)
        found = cut_segments(drive, motion, i, mount_x)
        lost = int((~motion.trusted).sum())
        say(
            f"  {len(found)} segments of {found[0].duration if found else 0:.1f} s; "
            f"{lost} scans not matched"
        )
        segments += found
    fit_segs, held_segs = split(segments, opts.hold_out)
    if len(fit_segs) < MIN_SEGMENTS:
        raise SysidError(
            ", ".join(str(p) for p in paths),
            "",
            f"only {len(fit_segs)} segments of usable driving (at least {MIN_SEGMENTS} needed: "
            "stretches of 1.5 s with the car moving, every scan matched and no gap in the "
            "commands or wheel speeds); drive the calibration (carctl calibrate)",
        )
    car = drives[0].car
    say(f"fitting {len(fit_segs)} segments ({len(held_segs)} held out)")
    result = fit(fit_segs, car, config.sim, mount_x, opts.fit)
    for drive in drives:
        result.notes += list(drive.notes)
    configured = current_values(car, config.sim)
    held = [replay(s, car, config.sim, result.values, mount_x) for s in held_segs]
    held_cfg = [replay(s, car, config.sim, configured, mount_x) for s in held_segs]
    fitted_replays = [replay(s, car, config.sim, result.values, mount_x) for s in fit_segs]
    return Identification(
        sources=list(paths),
        drives=drives,
        car=car,
        fitted_segments=fit_segs,
        held_segments=held_segs,
        result=result,
        held=held,
        held_configured=held_cfg,
        fitted_figures=summary(fitted_replays),
        held_figures=summary(held),
    )


def write_outputs(
    ident: Identification, config: Config, out: Path | None, report: Path | None
) -> str:
    """The fragment's text; written to ``out`` and the report to ``report`` when given."""
    text = render_fragment(ident.result, ident.car, config.sim, ident.sources)
    if out is not None:
        write_fragment(out, text)
    if report is not None:
        html = render_report(
            ident.result,
            ident.sources,
            ident.held,
            ident.held_configured,
            ident.fitted_figures,
            ident.held_figures,
        )
        write_fragment(report, html)
    return text


def summary_lines(ident: Identification) -> list[str]:
    """The table the command prints."""
    r = ident.result
    lines = [f"{'constant':34s} {'configured':>12s} {'fitted':>12s} {'± 1σ':>10s}"]
    for p in PARAMS:
        v, s = r.values[p.name], r.sigma.get(p.name, math.nan)
        shown = f"{v:12.6g} {s:10.2g}" if r.identified.get(p.name) else f"{'kept':>12s} {'':>10s}"
        lines.append(f"[{p.section}] {p.name:26s} {r.start[p.name]:12.6g} {shown}")
    f, h = ident.fitted_figures, ident.held_figures
    for name, fig, n in (
        ("fitted", f, len(ident.fitted_segments)),
        ("held out", h, len(ident.held)),
    ):
        if n:
            lines.append(
                f"{name}: {n} segments, wheel speed RMS {fig['wheel_speed_rms']:.3f} m/s, "
                f"scan-matched speed RMS {fig['speed_rms']:.3f} m/s, yaw rate RMS "
                f"{fig['yaw_rate_rms']:.3f} rad/s, path RMS {fig['path_rms'] * 100:.1f} cm"
            )
    lines += [f"note: {n}" for n in r.notes]
    return lines
