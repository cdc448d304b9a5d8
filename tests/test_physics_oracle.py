"""The simulator's friction is honest only if both hold: an oracle at 95 % of the
friction-limited speed profile laps cleanly, at 115 % it slides off."""

from __future__ import annotations

from pathlib import Path

import pytest

from carctl.config import Config
from carctl.sim.oracle import OraclePilot
from carctl.sim.profile import speed_profile
from carctl.sim.runner import RunResult, run_fast
from carctl.sim.track import Track, load_track
from carctl.sim.world import World

CFG = Config()


def _oracle(track: Track, factor: float, laps: int, mu: float) -> RunResult:
    prof = speed_profile(track, mu, CFG.car, CFG.sim)
    world = World(track, CFG, mu=mu)
    return run_fast(
        world, OraclePilot(prof, CFG.car, factor), laps, track_name=track.name, driver_name="oracle"
    )


@pytest.mark.parametrize("mu", [0.6, 0.9])
def test_seed_track_95_percent_laps_115_percent_slides(mu: float) -> None:
    track = load_track("seed")
    ok = _oracle(track, 0.95, 2, mu)
    assert ok.crashes == 0 and ok.completed == 2
    limit = speed_profile(track, mu, CFG.car, CFG.sim).lap_time
    assert limit < ok.laps[-1] < 1.25 * limit
    fast = _oracle(track, 1.15, 2, mu)
    assert fast.crashes == 1


def test_spielberg_95_percent_laps_115_percent_slides(f1tenth_tracks: Path) -> None:
    track = load_track(f1tenth_tracks / "Spielberg_centerline.csv")
    ok = _oracle(track, 0.95, 1, 0.9)
    assert ok.crashes == 0 and ok.completed == 1
    assert _oracle(track, 1.15, 1, 0.9).crashes == 1
