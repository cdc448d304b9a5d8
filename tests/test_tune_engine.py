"""The Optuna glue in one process (no Dask): defaults first, a report per lap, a crash
prunes, every sampler runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from optuna.trial import TrialState

from carctl.config import Config
from carctl.sim.track import load_track
from carctl.tune import engine
from carctl.tune.objective import RunSpec
from carctl.tune.runs import Scenario
from carctl.tune.space import SpaceRequest, build_space
from tests.tune_track import write_oval


def _spec(
    tmp_path: Path, sampler: engine.SamplerKind, base: dict[str, object]
) -> engine.SearchSpec:
    oval = load_track(write_oval(tmp_path / "oval.json"))
    space = build_space(
        SpaceRequest("wf5", names=("max_speed", "target_method"), ranges={"max_speed": (8, 10)})
    )
    return engine.SearchSpec(
        study="s",
        storage=f"sqlite:///{tmp_path / 's.db'}",
        scenario=Scenario("wf5", Config(), {oval.name: oval}, base),
        space=tuple(space),
        runs=(RunSpec(oval.name, 1, 0.9, 2),),
        sampler=sampler,
    )


@pytest.mark.parametrize("sampler", list(engine.SamplerKind))
def test_trials_start_with_the_defaults_and_report_every_lap(
    tmp_path: Path, sampler: engine.SamplerKind
) -> None:
    spec = _spec(tmp_path, sampler, {})
    study = engine.open_study(spec, create=True, resume=False, attrs={"settings": {}})
    records = [engine.run_trial(spec, i) for i in range(3)]
    trials = study.get_trials()
    assert trials[0].params == {"wall_following.max_speed": 9.0, "wall_following.target_method": 0}
    assert trials[0].state is TrialState.COMPLETE and trials[0].user_attrs["defaults"]
    assert sorted(trials[0].intermediate_values) == [0, 1]  # two laps reported
    assert [r.number for r in records] == [0, 1, 2]
    assert all(r.sim_s > 0 and r.task_s >= r.sim_s for r in records)
    assert engine.best(study) is not None


def test_a_crash_prunes_the_trial_with_the_reason(tmp_path: Path) -> None:
    spec = _spec(tmp_path, engine.SamplerKind.TPE, {"wall_following.max_steering_angle": 0.0})
    study = engine.open_study(spec, create=True, resume=False, attrs={})
    rec = engine.run_trial(spec, 0)
    assert rec.state is engine.TaskOutcome.PRUNED and ("crash" in rec.error or "trip" in rec.error)
    (trial,) = study.get_trials()
    assert trial.state is TrialState.PRUNED and trial.user_attrs["outcomes"]
    # The crashed trial's interrupted defaults are not re-enqueued: it finished (pruned).
    again = engine.open_study(spec, create=True, resume=True, attrs={})
    assert len(again.get_trials(states=(TrialState.WAITING,))) == 0


def test_a_trial_another_worker_finished_first_is_a_duplicate_not_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Two workers on SQLite can pop the same enqueued trial; the one finishing second
    # cannot tell it. Here the "other worker" tells the defaults trial while this one runs.
    spec = _spec(tmp_path, engine.SamplerKind.TPE, {})
    study = engine.open_study(spec, create=True, resume=False, attrs={})
    real = engine.evaluate

    def raced(trial: object, spec_: engine.SearchSpec, stopped: object) -> object:
        out = real(trial, spec_, stopped)  # type: ignore[arg-type]
        other = engine.open_study(spec, create=True, resume=True, attrs={})
        other.tell(trial.number, out[0])  # type: ignore[attr-defined]
        return out

    monkeypatch.setattr(engine, "evaluate", raced)
    rec = engine.run_trial(spec, 0)
    assert rec.state is engine.TaskOutcome.DUPLICATE and rec.number == 0
    assert "another worker" in rec.error
    (trial,) = study.get_trials()
    assert trial.state is TrialState.COMPLETE

    def broken(*_args: object) -> object:
        raise ValueError("a bad run")

    monkeypatch.setattr(engine, "evaluate", broken)
    with pytest.raises(ValueError, match="a bad run"):  # any other error still stops it
        engine.run_trial(spec, 1)
