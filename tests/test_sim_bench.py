"""The simulator benchmarks measure what they name: every component's entry point is
timed (a renamed seam would leave a component at zero calls), the shares add up to the
run, and the supervisor is stepped at every control tick."""

from __future__ import annotations

import pytest

from carctl.bench import SIM_COMPONENTS, component_profile, supervisor_tick_cost
from carctl.config import Config
from carctl.sim.track import load_track


def test_component_profile_times_every_component_of_a_run() -> None:
    out = component_profile(Config(), "wf5", 1, load_track("seed"))
    assert set(out["share"]) == {*SIM_COMPONENTS, "other"}
    assert sum(out["share"].values()) == pytest.approx(1.0)
    assert all(out["calls"][name] > 0 for name in SIM_COMPONENTS)
    # One scan per 25 ms and one control tick per 10 ms of the lap.
    sim_s = out["sim_time_s"]
    assert out["calls"]["driver"] == pytest.approx(sim_s * 40, abs=2)
    assert out["calls"]["control"] == pytest.approx(sim_s * 100, abs=2)


def test_supervisor_cost_is_taken_over_every_tick() -> None:
    out = supervisor_tick_cost(Config(), 1)
    assert out["us_per_tick"] > out["estop_us_per_tick"] > 0.0
    assert out["ms_per_sim_s"] == pytest.approx(out["us_per_tick"] / 10.0, rel=0.05)
