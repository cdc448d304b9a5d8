"""The command's side of a search and its validation: tasks out to the Dask workers,
progress while they run, a clean stop on Ctrl-C.

The trials tell Optuna their results themselves (through the shared storage); what comes
back to the command is each task's timing, for the progress line and the overhead figure.
"""

from __future__ import annotations

import math
import signal
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import optuna
from distributed import Client, Event, Future, as_completed
from optuna.trial import TrialState

from carctl.tune import engine
from carctl.tune.objective import Penalties, RunOutcome, RunSpec, failed, trial_cost
from carctl.tune.progress import Progress
from carctl.tune.runs import Scenario, drive

STOP_WAIT_S = 120.0
"""How long Ctrl-C waits for the trials under way to notice (they look after every lap)."""


@dataclass
class SearchResult:
    records: list[engine.TrialRecord] = field(default_factory=list)
    interrupted: bool = False
    wall_s: float = 0.0


def _progress(study: optuna.Study, prog: Progress) -> None:
    done = engine.finished(study)
    pruned = sum(t.state is TrialState.PRUNED for t in done)
    b = engine.best(study)
    prog.show(len(done), None if b is None else b.value, None if b is None else b.number, pruned)


def optimise(
    client: Client, spec: engine.SearchSpec, study: optuna.Study, n_trials: int, prog: Progress
) -> SearchResult:
    """Run trials on the workers until the study holds ``n_trials`` finished ones."""
    t0 = time.perf_counter()
    result = SearchResult()
    todo = n_trials - len(engine.finished(study))
    if todo <= 0:
        return result
    stop_name = f"carctl-tune-stop-{uuid.uuid4().hex}"
    stop = Event(stop_name, client=client)
    shared = client.scatter(replace(spec, stop_event=stop_name), broadcast=True)
    first = len(study.get_trials(deepcopy=False))  # a resume samples with new seeds
    futures = [
        client.submit(engine.run_trial, shared, first + i, pure=False, key=f"trial-{stop_name}-{i}")
        for i in range(todo)
    ]
    pending = as_completed(futures)
    restore = _stop_on_signals()
    try:
        for fut in pending:
            result.records.append(fut.result())
            _progress(study, prog)
    except KeyboardInterrupt:
        result.interrupted = True
        # Trials under way fail at their next lap (FAIL in the study: not counted, so a
        # resume drives them again); queued tasks see the event and return at once.
        stop.set()
        _drain(futures, result)
    finally:
        restore()
        prog.close()
        result.wall_s = time.perf_counter() - t0
    return result


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stop_on_signals() -> Callable[[], None]:
    """SIGTERM (``kill``, systemd) stops like Ctrl-C, and so does SIGINT even where the
    shell started the command with it ignored (``nohup … &``)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    saved = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for s, handler in saved.items():
            signal.signal(s, handler)

    return restore


def _drain(futures: Sequence[Future[Any]], result: SearchResult) -> None:
    deadline = time.monotonic() + STOP_WAIT_S
    for fut in futures:
        try:
            result.records.append(fut.result(timeout=max(0.1, deadline - time.monotonic())))
        except Exception:  # timed out while stopping: the heartbeat fails it later
            fut.cancel()


# -- validation ------------------------------------------------------------------------
@dataclass
class Candidate:
    """A parameter set to validate: a trial's, or the defaults (``trial`` None)."""

    label: str
    trial: int | None
    changes: dict[str, Any]
    search_cost: float | None = None
    outcomes: list[RunOutcome] = field(default_factory=list)
    expected: int = 0  # runs it must drive (set by :func:`validate`)

    @property
    def passed(self) -> bool:
        n = len(self.outcomes)
        return n > 0 and n >= self.expected and all(o.clean for o in self.outcomes)

    def cost(self, p: Penalties) -> float:
        return trial_cost(self.outcomes, p) if self.outcomes else math.inf

    def mean_lap(self) -> float:
        laps = [x for o in self.outcomes for x in o.laps]
        return sum(laps) / len(laps) if laps else math.inf


def _validate_run(scenario: Scenario, run: RunSpec, changes: Mapping[str, Any]) -> RunOutcome:
    return drive(scenario, run, changes)


def validate(
    client: Client,
    scenario: Scenario,
    candidates: Sequence[Candidate],
    runs: Sequence[RunSpec],
    say: Callable[[str], None],
) -> None:
    """Drive every candidate on every run (on the workers); a candidate's remaining runs
    are cancelled at its first failure: one crash or trip disqualifies it."""
    shared = client.scatter(scenario, broadcast=True)
    owner: dict[str, int] = {}
    futures: list[Future[Any]] = []
    for ci, cand in enumerate(candidates):
        cand.expected = len(runs)
        for run in runs:
            fut = client.submit(_validate_run, shared, run, cand.changes, pure=False)
            owner[str(fut.key)] = ci
            futures.append(fut)
    dead: set[int] = set()
    for fut in as_completed(futures):
        ci = owner[str(fut.key)]
        if fut.cancelled() or ci in dead:
            continue
        out: RunOutcome = fut.result()
        cand = candidates[ci]
        cand.outcomes.append(out)
        if failed(out) or not out.clean:
            dead.add(ci)
            why = "crash" if out.crashed else (out.trip_reason or out.ended)
            say(f"validation: {cand.label} fails on {out.track} seed {out.seed} mu {out.mu}: {why}")
            for other in futures:
                if owner[str(other.key)] == ci and not other.done():
                    other.cancel()
    for cand in candidates:
        if cand.passed:
            say(f"validation: {cand.label} passes, mean lap {cand.mean_lap():.3f} s")


def choose(candidates: Sequence[Candidate], p: Penalties) -> Candidate | None:
    """The fastest candidate that passed, or None: a failing set is never written."""
    passing = [c for c in candidates if c.passed]
    return min(passing, key=lambda c: c.cost(p), default=None)
