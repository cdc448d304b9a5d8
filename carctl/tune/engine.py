"""The Optuna side: the study in its storage, the sampler and pruner, and one trial as a
Dask task.

Every task loads the study from the shared storage (SQLite for one machine, PostgreSQL
for a cluster), asks it for a trial, drives the trial's runs and tells the result, so any
number of workers on any number of machines optimise one study. The trial reports its
running cost after every lap: Optuna's MedianPruner stops a trial that falls behind the
median of the others at the same lap, and a crash or an e-stop trip prunes it at once.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from carctl.errors import UsageError
from carctl.tune.objective import Penalties, RunOutcome, RunSpec, failed, trial_cost
from carctl.tune.runs import Scenario, drive
from carctl.tune.space import Dimension, Kind, changes, defaults

HEARTBEAT_S = 20
"""A worker that dies mid-trial leaves it RUNNING; after ``GRACE_S`` without a heartbeat
the next trial to start marks it FAIL, so a study never waits for a dead machine."""
GRACE_S = 90
DONE = (TrialState.COMPLETE, TrialState.PRUNED)


class SamplerKind(Enum):
    TPE = "tpe"
    CMAES = "cmaes"
    RANDOM = "random"


@dataclass(frozen=True)
class SearchSpec:
    """Everything a trial task needs; sent to the workers once (``client.scatter``)."""

    study: str
    storage: str
    scenario: Scenario
    space: tuple[Dimension, ...]
    runs: tuple[RunSpec, ...]
    penalties: Penalties = field(default_factory=Penalties)
    sampler: SamplerKind = SamplerKind.TPE
    seed: int = 0
    prune: bool = True
    stop_event: str = ""  # a Dask Event the trials look at after every lap


class Stopped(Exception):
    """The command was interrupted: the trial under way fails (it did not finish)."""


_STORAGES: dict[str, optuna.storages.RDBStorage] = {}


def storage(url: str) -> optuna.storages.RDBStorage:
    """One storage per URL and process: its engine, schema check and trial cache are paid
    once per worker, not once per trial."""
    if url not in _STORAGES:
        _STORAGES[url] = _open_storage(url)
    return _STORAGES[url]


def _open_storage(url: str) -> optuna.storages.RDBStorage:
    try:
        return optuna.storages.RDBStorage(
            url,
            engine_kwargs={"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {},
            heartbeat_interval=HEARTBEAT_S,
            grace_period=GRACE_S,
        )
    except Exception as exc:  # SQLAlchemy's errors for a bad URL, a missing driver, ...
        raise UsageError("--storage", url, f"cannot open: {exc}") from None


def sampler(kind: SamplerKind, seed: int) -> optuna.samplers.BaseSampler:
    if kind is SamplerKind.CMAES:
        # Choices (enums, booleans) are outside CMA-ES's continuous model: TPE samples them.
        return optuna.samplers.CmaEsSampler(
            seed=seed,
            warn_independent_sampling=False,
            independent_sampler=optuna.samplers.TPESampler(seed=seed),
        )
    if kind is SamplerKind.RANDOM:
        return optuna.samplers.RandomSampler(seed=seed)
    # constant_liar: trials running on other workers count as bad guesses, so parallel
    # workers do not all sample the same promising spot.
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)


def pruner(prune: bool) -> optuna.pruners.BasePruner:
    if not prune:
        return optuna.pruners.NopPruner()
    # Lap 0 of every run starts from a standstill; judge from the second lap reported on.
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)


def suggest(trial: optuna.Trial, d: Dimension) -> Any:
    if d.kind is Kind.CHOICE:
        return trial.suggest_categorical(d.key, list(d.choices))
    if d.kind is Kind.INT:
        step = 1 if d.log else int(d.step or 1)
        return trial.suggest_int(d.key, int(d.low), int(d.high), step=step, log=d.log)
    return trial.suggest_float(d.key, d.low, d.high, step=None if d.log else d.step, log=d.log)


def open_study(
    spec: SearchSpec, *, create: bool, resume: bool, attrs: dict[str, Any]
) -> optuna.Study:
    """The study named ``spec.study``: created (defaults enqueued as its first trial) or,
    with ``resume``, the existing one; a clash either way stops with the reason."""
    store = storage(spec.storage)
    names = {s.study_name for s in optuna.get_all_study_summaries(store)}
    exists = spec.study in names
    if resume and not exists:
        raise UsageError("--resume", spec.study, f"no such study in {spec.storage}")
    if create and exists and not resume:
        raise UsageError("--study", spec.study, f"already in {spec.storage}: --resume continues it")
    study = optuna.create_study(
        study_name=spec.study,
        storage=store,
        sampler=sampler(spec.sampler, spec.seed),
        pruner=pruner(spec.prune),
        direction="minimize",
        load_if_exists=True,
    )
    if not exists:
        for key, value in attrs.items():
            study.set_user_attr(key, value)
    live = (*DONE, TrialState.WAITING, TrialState.RUNNING)
    if not any(t.user_attrs.get("defaults") for t in study.get_trials(deepcopy=False, states=live)):
        # New, or the defaults' trial was interrupted: they run (again) first.
        study.enqueue_trial(defaults(spec.space), user_attrs={"defaults": True})
    return study


def finished(study: optuna.Study) -> list[FrozenTrial]:
    return study.get_trials(deepcopy=False, states=DONE)


class TaskOutcome(Enum):
    """How a trial task ended, as the command counts it."""

    COMPLETE = "COMPLETE"
    PRUNED = "PRUNED"
    STOPPED = "STOPPED"  # Ctrl-C: not started, or stopped at a lap
    DUPLICATE = "DUPLICATE"  # another worker drove the same enqueued trial first


@dataclass
class TrialRecord:
    """What a trial task hands back to the command (timings for the overhead figure)."""

    number: int
    state: TaskOutcome
    value: float | None
    task_s: float  # inside the task, study loading and the sampler included
    sim_s: float  # inside the simulator
    worker: str = ""
    error: str = ""
    outcomes: list[dict[str, Any]] = field(default_factory=list)


def _stop_check(name: str) -> Callable[[], bool]:
    if not name:
        return lambda: False
    from distributed import Event

    event = Event(name)
    return lambda: bool(event.is_set())


def evaluate(
    trial: optuna.Trial, spec: SearchSpec, stopped: Callable[[], bool]
) -> tuple[float, list[RunOutcome]]:
    """Drive the trial's runs in order; report per lap; prune on a crash or a trip."""
    values = {d.key: suggest(trial, d) for d in spec.space}
    change = changes(spec.space, values)
    outcomes: list[RunOutcome] = []
    step = 0

    def on_lap(now: RunOutcome) -> None:
        nonlocal step
        if stopped():
            raise Stopped
        if spec.prune:
            # The run under way counts with the laps it has: not as an incomplete one.
            partial = replace(now, laps_wanted=len(now.laps))
            trial.report(trial_cost([*outcomes, partial], spec.penalties), step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"behind the median at lap {step}")
        step += 1

    for run in spec.runs:
        out = drive(spec.scenario, run, change, on_lap)
        outcomes.append(out)
        trial.set_user_attr("outcomes", [o.to_json() for o in outcomes])
        if failed(out):
            cost = trial_cost(outcomes, spec.penalties)
            if spec.prune:
                trial.report(cost, step)
                why = "crash" if out.crashed else f"e-stop trip ({out.trip_reason})"
                raise optuna.TrialPruned(f"{why} on {run.track} seed {run.seed}")
            return cost, outcomes
        if stopped():
            raise Stopped
    return trial_cost(outcomes, spec.penalties), outcomes


def run_trial(spec: SearchSpec, index: int) -> TrialRecord:
    """One Dask task: load the study and optimise it for one trial (Optuna's own loop, so
    the storage's heartbeat runs and stale trials of dead workers are failed)."""
    quiet(optuna.logging.ERROR)  # a failing task raises in the command, with its traceback
    t0 = time.perf_counter()
    stopped = _stop_check(spec.stop_event)
    record = TrialRecord(-1, TaskOutcome.STOPPED, None, 0.0, 0.0, worker=_worker_name())
    if stopped():  # queued when Ctrl-C came: no trial is started
        return record
    study = optuna.load_study(
        study_name=spec.study,
        storage=storage(spec.storage),
        sampler=sampler(spec.sampler, spec.seed * 100_003 + index),
        pruner=pruner(spec.prune),
    )

    def objective(trial: optuna.Trial) -> float:
        record.number = trial.number
        try:
            value, outcomes = evaluate(trial, spec, stopped)
        except optuna.TrialPruned as exc:
            record.state, record.error = TaskOutcome.PRUNED, str(exc)
            record.sim_s = _sim_of(trial)
            raise
        record.sim_s = sum(o.wall_time_s for o in outcomes)
        record.state, record.value = TaskOutcome.COMPLETE, value
        trial.set_user_attr("task_s", time.perf_counter() - t0)
        return value

    try:
        study.optimize(objective, n_trials=1, catch=(), gc_after_trial=False)
    except Stopped:  # Optuna has marked the trial FAIL
        record.state, record.error = TaskOutcome.STOPPED, "interrupted"
    except ValueError:
        if not _finished_elsewhere(study, record.number):
            raise
        # SQLite cannot lock a row: two workers may pop the same enqueued trial (the
        # defaults, or a trial a resume re-enqueued), and the second to finish cannot tell
        # it. The same parameters gave the same runs; the first result stands.
        record.state = TaskOutcome.DUPLICATE
        record.error = f"trial {record.number} was driven by another worker too"
    record.task_s = time.perf_counter() - t0
    return record


def _finished_elsewhere(study: optuna.Study, number: int) -> bool:
    if number < 0:
        return False
    trials = study.get_trials(deepcopy=False)
    return number < len(trials) and trials[number].state in DONE


def quiet(level: int = optuna.logging.WARNING) -> None:
    """Optuna's per-trial INFO lines and its experimental-feature notes would drown the
    progress line."""
    optuna.logging.set_verbosity(level)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)


def _sim_of(trial: optuna.Trial) -> float:
    outs = trial.user_attrs.get("outcomes", [])
    return float(sum(o.get("wall_time_s", 0.0) for o in outs))


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except ValueError:
        return "local"


def best(study: optuna.Study) -> FrozenTrial | None:
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    finite = [t for t in done if t.value is not None and math.isfinite(t.value)]
    return min(finite, key=lambda t: float(t.value or math.inf), default=None)


def ranked(study: optuna.Study, top: int) -> list[FrozenTrial]:
    """The ``top`` best complete trials with distinct parameters."""
    seen: set[tuple[tuple[str, str], ...]] = set()
    out: list[FrozenTrial] = []
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    for t in sorted(done, key=lambda t: float(t.value if t.value is not None else math.inf)):
        key = tuple(sorted((k, repr(v)) for k, v in t.params.items()))
        if key in seen or t.value is None or not math.isfinite(t.value):
            continue
        seen.add(key)
        out.append(t)
        if len(out) >= top:
            break
    return out


def trial_changes(space: Sequence[Dimension], t: FrozenTrial) -> dict[str, Any]:
    return changes(space, t.params)


def importances(study: optuna.Study) -> dict[str, float]:
    """fANOVA importances of the parameters for the cost (empty while too few trials)."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) < 4:
        return {}
    try:
        evaluator = optuna.importance.FanovaImportanceEvaluator(seed=0)
        return dict(optuna.importance.get_param_importances(study, evaluator=evaluator))
    except (RuntimeError, ValueError):  # all values equal, or one distribution only
        return {}
