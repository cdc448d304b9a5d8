"""The objective's penalties on constructed results, the clearance geometry, and the rule
that validation never picks a set that crashed or tripped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.tune.clearance import WallDistance, rectangle_distance
from carctl.tune.objective import (
    Penalties,
    RunOutcome,
    failed,
    lap_estimate,
    run_cost,
    trial_cost,
)
from carctl.tune.search import Candidate, choose

P = Penalties(crash_s=30.0, trip_s=20.0, incomplete_s=10.0, margin_m=0.1, clearance_s_per_m=50.0)


def _run(**kw: object) -> RunOutcome:
    base: dict[str, object] = {
        "track": "t",
        "seed": 1,
        "mu": 0.9,
        "laps_wanted": 2,
        "laps": [20.0, 19.0],
        "min_clearance_m": 0.3,
        "distance_m": 200.0,
        "track_length_m": 100.0,
        "sim_time_s": 39.0,
    }
    base.update(kw)
    return RunOutcome(**base)  # type: ignore[arg-type]


def test_a_clean_run_costs_its_mean_lap() -> None:
    o = _run()
    assert o.clean and not failed(o)
    assert run_cost(o, P) == pytest.approx(19.5)


def test_a_crash_costs_the_lap_its_speed_would_give_plus_the_penalties() -> None:
    o = _run(laps=[], crashed=True, distance_m=50.0, sim_time_s=10.0, min_clearance_m=0.0)
    # 100 m at 5 m/s = 20 s, +10 incomplete, +30 crash, +50 * 0.1 clearance eaten
    assert lap_estimate(o) == pytest.approx(20.0)
    assert run_cost(o, P) == pytest.approx(20.0 + 10.0 + 30.0 + 5.0)
    assert failed(o) and not o.clean


def test_a_trip_is_penalised_and_fails_the_run() -> None:
    o = _run(laps=[20.0], trips=1, distance_m=120.0, sim_time_s=30.0)
    # the lap made (20 s) or the speed so far (100 * 30 / 120 = 25 s), whichever is slower
    assert run_cost(o, P) == pytest.approx(25.0 + 10.0 + 20.0)
    assert failed(o)


def test_scraping_a_wall_costs_per_metre_of_the_margin() -> None:
    assert run_cost(_run(min_clearance_m=0.04), P) == pytest.approx(19.5 + 50.0 * 0.06)
    assert run_cost(_run(min_clearance_m=0.1), P) == pytest.approx(19.5)


def test_a_car_that_hardly_moved_is_expensive_not_infinite() -> None:
    o = _run(laps=[], distance_m=0.2, sim_time_s=15.0, ended="stuck")
    cost = run_cost(o, P)
    assert math.isfinite(cost) and cost >= 1000.0 and not failed(o)


def test_the_trial_cost_is_the_mean_and_a_failure_never_beats_a_clean_set() -> None:
    clean = [_run(), _run(laps=[21.0, 21.0])]
    assert trial_cost(clean, P) == pytest.approx(20.25)
    fast_crash = [_run(laps=[15.0], crashed=True, distance_m=150.0, sim_time_s=15.0), _run()]
    assert trial_cost(fast_crash, P) > trial_cost(clean, P)
    assert trial_cost([], P) == math.inf


def test_outcomes_round_trip_through_json() -> None:
    o = _run(min_clearance_m=math.inf)
    assert RunOutcome.from_json(o.to_json()) == o


def test_validation_never_chooses_a_set_that_crashed_or_tripped() -> None:
    fast = Candidate("trial 3", 3, {"wall_following.max_speed": 15.0}, 30.0, expected=2)
    fast.outcomes = [_run(laps=[15.0, 15.0]), _run(laps=[15.0], crashed=True)]
    tripped = Candidate("trial 5", 5, {"wall_following.max_speed": 14.0}, 31.0, expected=2)
    tripped.outcomes = [_run(laps=[16.0, 16.0]), _run(laps=[16.0, 16.0], trips=1)]
    short = Candidate("trial 6", 6, {"wall_following.max_speed": 13.0}, 31.0, expected=2)
    short.outcomes = [_run(laps=[16.5, 16.5])]  # a run cancelled: not validated
    slow = Candidate("defaults", None, {}, 40.0, expected=2)
    slow.outcomes = [_run(), _run()]
    assert choose([fast, tripped, short, slow], P) is slow
    assert choose([fast, tripped, short], P) is None


def test_rectangle_distance_matches_the_geometry() -> None:
    # A wall along y = 1 and a car of 0.5 x 0.3 at the origin facing +x: 1 - 0.15.
    seg = np.array([[-5.0, 1.0, 5.0, 1.0]])
    assert rectangle_distance(seg, 0.0, 0.0, 0.0, 0.25, 0.15) == pytest.approx(0.85)
    # Turned 90 degrees, its half length faces the wall.
    assert rectangle_distance(seg, 0.0, 0.0, math.pi / 2, 0.25, 0.15) == pytest.approx(0.75)
    # A segment end poking toward a corner: the end's distance to the rectangle.
    stub = np.array([[1.25, 0.15, 3.0, 0.15]])
    assert rectangle_distance(stub, 0.0, 0.0, 0.0, 0.25, 0.15) == pytest.approx(1.0)
    # Touching: 0.
    assert rectangle_distance(np.array([[-1.0, 0.15, 1.0, 0.15]]), 0, 0, 0, 0.25, 0.15) == 0.0


def test_wall_distance_finds_the_nearest_of_many_and_caps_far_ones() -> None:
    xs = np.arange(-50.0, 50.0, 0.5)
    walls = np.column_stack((xs, np.full_like(xs, 0.6), xs + 0.5, np.full_like(xs, 0.6)))
    wd = WallDistance(walls, 0.25, 0.15)
    assert wd.at(3.0, 0.0, 0.0) == pytest.approx(0.45)
    assert wd.at(3.0, -30.0, 0.0) == 1.0  # beyond reach


def test_the_report_renders_offline_with_or_without_validation() -> None:
    from optuna.trial import TrialState

    from carctl.tune.report import CandidateRow, TrialPoint, TuneReport, render

    rep = TuneReport(
        study="s",
        command="carctl tune --driver wf5",
        driver="wf5",
        space=["wall_following.max_speed in [6, 16] step 0.1"],
        search_runs="seed; seeds [1]; μ [0.9]; 1 laps each",
        trials=[TrialPoint(0, TrialState.COMPLETE, 20.0), TrialPoint(1, TrialState.PRUNED, 80.0)],
        importances={"wall_following.max_speed": 1.0},
        defaults={"wall_following.max_speed": 9.0},
        best={"wall_following.max_speed": 9.0},
        best_trial=0,
        default_cost=20.0,
        best_cost=20.0,
        validation=[],
        validation_runs="1 laps on seeds 101..101",
        written="nothing (interrupted)",
    )
    html = render(rep)
    assert "No validation ran" in html and 'id="history"' in html and "<script" not in html
    rep.validation = [CandidateRow("defaults", None, 20.0, True, 20.1, [_run()], chosen=True)]
    html = render(rep)
    assert "defaults ← written" in html and "passes" in html
