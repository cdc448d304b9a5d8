"""From the study and the validation to the report's plain data (:class:`TuneReport`)."""

from __future__ import annotations

from collections.abc import Sequence

import optuna
from optuna.trial import TrialState

from carctl.tune import engine
from carctl.tune.report import CandidateRow, TrialPoint, TuneReport
from carctl.tune.search import Candidate
from carctl.tune.space import defaults


def trial_points(study: optuna.Study) -> list[TrialPoint]:
    out = []
    for t in study.get_trials(deepcopy=False):
        value = t.value
        if t.state is TrialState.PRUNED and t.intermediate_values:
            value = t.intermediate_values[max(t.intermediate_values)]
        duration = t.duration.total_seconds() if t.duration is not None else None
        out.append(TrialPoint(t.number, t.state, value, duration))
    return out


def _describe_runs(spec: engine.SearchSpec) -> str:
    tracks = list(dict.fromkeys(r.track for r in spec.runs))
    seeds = sorted({r.seed for r in spec.runs})
    mus = sorted({r.mu for r in spec.runs})
    laps = spec.runs[0].laps if spec.runs else 0
    return f"{', '.join(tracks)}; seeds {seeds}; μ {mus}; {laps} laps each"


def build_report(
    spec: engine.SearchSpec,
    study: optuna.Study,
    candidates: Sequence[Candidate],
    written: str,
    command: str,
    chosen: Candidate | None,
    validation_runs: str,
) -> TuneReport:
    best = engine.best(study)
    default_cost = next(
        (t.value for t in engine.finished(study) if t.user_attrs.get("defaults")), None
    )
    rows = [
        CandidateRow(
            c.label,
            c.trial,
            c.search_cost,
            c.passed,
            c.mean_lap(),
            list(c.outcomes),
            chosen is c,
        )
        for c in candidates
    ]
    p = spec.penalties
    notes = [
        f"Penalties: crash +{p.crash_s:g} s, e-stop trip +{p.trip_s:g} s, incomplete run "
        f"+{p.incomplete_s:g} s, {p.clearance_s_per_m:g} s per metre of clearance under "
        f"{p.margin_m:g} m.",
        f"Sampler {spec.sampler.value}, pruning {'on' if spec.prune else 'off'}.",
    ]
    return TuneReport(
        study=spec.study,
        command=command,
        driver=spec.scenario.driver,
        space=[d.describe() for d in spec.space],
        search_runs=_describe_runs(spec),
        trials=trial_points(study),
        importances=engine.importances(study),
        defaults=defaults(spec.space),
        best={} if best is None else engine.trial_changes(spec.space, best),
        best_trial=None if best is None else best.number,
        default_cost=default_cost,
        best_cost=None if best is None else best.value,
        validation=rows,
        validation_runs=validation_runs,
        written=written,
        notes=notes,
    )
