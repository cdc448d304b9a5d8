"""``carctl tune``: search the live parameters on simulated laps (Optuna on Dask workers),
validate the best sets on seeds the search never drove, write the best that passes.

Exit codes: 0 a validated set was written, 1 no candidate passed the validation (nothing
written), 2 bad usage, 130 interrupted (the study is kept: ``--resume`` continues it).
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from carctl.cli.common import Command, add_config, add_params, overrides
from carctl.config import Config, load_config
from carctl.errors import UsageError
from carctl.files import write_atomically
from carctl.params import LiveParams, diff_from_defaults, read_params_file
from carctl.pipeline.registry import DRIVERS

if TYPE_CHECKING:
    from carctl.sim.track import Track
    from carctl.tune.engine import SearchSpec
    from carctl.tune.search import Candidate

PRESET_NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")  # the HUD's rule for preset names
VALIDATION_SEED0 = 100
"""The search drives seeds 1..N; the validation seeds 101.. are never driven by it."""


def _names(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in _names(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers like 0.8,0.9") from None


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    add_params(p, what="the search starts from (kept fixed)")
    p.add_argument("--driver", default="wf5", choices=sorted(DRIVERS), help="driver to tune")
    p.add_argument("--groups", type=_names, default=(), help="search these parameter groups")
    p.add_argument("--params-only", type=_names, default=(), help="search only these names")
    p.add_argument(
        "--range",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="narrow one parameter's range inside the schema's (repeatable)",
    )
    p.add_argument("--tracks", type=_names, default=("seed",), help="tracks: names or files")
    p.add_argument("--seeds", type=int, default=3, help="search seeds per track (1..N)")
    p.add_argument("--mu", type=_floats, default=None, help="floor friction values, e.g. 0.8,0.9")
    p.add_argument("--laps", type=int, default=2, help="laps per search run")
    p.add_argument("--trials", type=int, default=60, help="finished trials the study should hold")
    p.add_argument("--workers", type=int, default=2, help="local Dask worker processes")
    p.add_argument("--cluster", default=None, help="an existing Dask scheduler, tcp://HOST:8786")
    p.add_argument(
        "--storage", default=None, help="Optuna storage URL (sqlite:///FILE, postgresql://…)"
    )
    p.add_argument("--study", default=None, help="study name (default: tune-DRIVER)")
    p.add_argument("--resume", action="store_true", help="continue the study")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--no-prune", action="store_true", help="drive every trial to its end")
    p.add_argument("--margin", type=float, default=0.10, help="wall clearance kept (m)")
    p.add_argument("--validate-seeds", type=int, default=5, help="unseen seeds per track")
    p.add_argument("--validate-laps", type=int, default=10, help="laps per validation run")
    p.add_argument("--validate-top", type=int, default=3, help="best trials validated")
    p.add_argument(
        "--validate-slick",
        type=float,
        default=0.05,
        metavar="FRACTION",
        help="also validate on a floor this much slicker than each searched mu (0: off)",
    )
    p.add_argument("--out", type=Path, default=None, help="parameter file (default: STUDY.json)")
    p.add_argument("--preset", default=None, help="also save it as this HUD preset")
    p.add_argument("--report", type=Path, default=None, help="write the HTML report here")


def find_track(spec: str) -> Track:
    """A track by file, built-in name or f1tenth name (``Spielberg``) from the shared set."""
    # Imported here: `carctl run` builds this parser and must never load the simulator.
    from carctl.bench import shared_tracks_dir
    from carctl.sim.track import load_track

    path = Path(spec)
    shared = shared_tracks_dir()
    if not path.exists() and spec != "seed" and shared is not None:
        candidate = shared / f"{spec}_centerline.csv"
        if candidate.exists():
            path = candidate
    return load_track(path if path.exists() else spec)


def _checks(args: argparse.Namespace) -> None:
    for flag, value, least in (
        ("--seeds", args.seeds, 1),
        ("--laps", args.laps, 1),
        ("--trials", args.trials, 1),
        ("--validate-seeds", args.validate_seeds, 1),
        ("--validate-laps", args.validate_laps, 1),
        ("--validate-top", args.validate_top, 1),
    ):
        if value < least:
            raise UsageError(flag, str(value), f"must be at least {least}")
    if not 0.0 <= args.margin <= 1.0:
        raise UsageError("--margin", str(args.margin), "must be in [0, 1] m")
    if not 0.0 <= args.validate_slick < 0.5:
        raise UsageError("--validate-slick", str(args.validate_slick), "must be in [0, 0.5)")
    if args.preset is not None and not PRESET_NAME.match(args.preset):
        raise UsageError("--preset", args.preset, "1-40 letters, digits, '-' or '_'")
    for mu in args.mu or ():
        if not 0.0 < mu <= 2.0:
            raise UsageError("--mu", str(mu), "must be in (0, 2]")


def _storage_url(args: argparse.Namespace, study: str) -> str:
    if args.storage:
        url: str = args.storage
        if url.startswith("sqlite:///") and not url.startswith("sqlite:////"):
            # Workers may not share the command's working directory: make the file absolute.
            url = "sqlite:///" + str(Path(url.removeprefix("sqlite:///")).resolve())
        return url
    return "sqlite:///" + str(Path(f"{study}.db").resolve())


def build_spec(args: argparse.Namespace, config: Config) -> SearchSpec:
    from carctl.tune.engine import SamplerKind, SearchSpec
    from carctl.tune.objective import Penalties, RunSpec
    from carctl.tune.runs import Scenario
    from carctl.tune.space import SpaceRequest, build_space, parse_range

    _checks(args)
    ranges = dict(parse_range(r) for r in args.range)
    space = build_space(SpaceRequest(args.driver, args.groups, args.params_only, ranges))
    tracks: dict[str, Track] = {}
    for spec in args.tracks:
        t = find_track(spec)
        if t.name in tracks:
            raise UsageError("--tracks", spec, f"track {t.name!r} named twice")
        tracks[t.name] = t
    mus = args.mu or (config.sim.mu,)
    runs = tuple(
        RunSpec(name, seed, mu, args.laps)
        for name in tracks
        for mu in mus
        for seed in range(1, args.seeds + 1)
    )
    base = overrides(args)
    base.pop("general.driver", None)
    study = args.study or f"tune-{args.driver}"
    return SearchSpec(
        study=study,
        storage=_storage_url(args, study),
        scenario=Scenario(args.driver, config, tracks, base),
        space=tuple(space),
        runs=runs,
        penalties=Penalties(margin_m=args.margin),
        sampler=SamplerKind(args.sampler),
        seed=args.seed,
        prune=not args.no_prune,
    )


def settings_of(spec: SearchSpec) -> dict[str, Any]:
    """What makes trials of one study comparable; a resume must match it."""
    return {
        "driver": spec.scenario.driver,
        "space": [d.describe() for d in spec.space],
        "runs": [[r.track, r.seed, r.mu, r.laps] for r in spec.runs],
        "base": dict(sorted(spec.scenario.base.items())),
        "margin_m": spec.penalties.margin_m,
        "prune": spec.prune,
    }


def _check_resume(study_settings: Any, spec: SearchSpec) -> None:
    now = settings_of(spec)
    if study_settings is None:
        return
    for key, value in now.items():
        if study_settings.get(key) != json.loads(json.dumps(value)):
            raise UsageError(
                "--resume",
                spec.study,
                f"the study was made with another {key}: {study_settings.get(key)}",
            )


def run(args: argparse.Namespace) -> int:
    from carctl.tune import cluster, engine, search
    from carctl.tune.progress import Progress

    engine.quiet()
    config = load_config(args.config)
    spec = build_spec(args, config)
    command = command_line(args)
    attrs = {"settings": settings_of(spec), "command": command}
    study = engine.open_study(spec, create=True, resume=args.resume, attrs=attrs)
    _check_resume(study.user_attrs.get("settings"), spec)
    say = _say
    say(
        f"study {spec.study} in {spec.storage}: {len(spec.space)} parameters, "
        f"{len(spec.runs)} runs per trial"
    )
    with cluster.connect(args.workers, args.cluster) as client:
        say(f"workers: {cluster.slots(client)} ({args.cluster or 'local, 127.0.0.1'})")
        done = len(engine.finished(study))
        prog = Progress(args.trials, done)
        result = search.optimise(client, spec, study, args.trials, prog)
        if result.interrupted:
            say(
                f"stopped: {len(engine.finished(study))} trials in study {spec.study}; "
                "run the same command with --resume to continue"
            )
            _report(args, spec, study, [], "nothing (interrupted)", command)
            return 130
        candidates = _candidates(spec, study, args.validate_top)
        vruns = _validation_runs(spec, args)
        say(
            f"validating {len(candidates)} candidates on {len(vruns)} runs each "
            f"(seeds {VALIDATION_SEED0 + 1}..{VALIDATION_SEED0 + args.validate_seeds})"
        )
        try:
            search.validate(client, spec.scenario, candidates, vruns, say)
        except KeyboardInterrupt:
            say(
                f"validation stopped: nothing written; the study {spec.study} is kept, and the "
                "same command with --resume validates again"
            )
            return 130
    chosen = search.choose(candidates, spec.penalties)
    if chosen is None:
        say("no candidate passed the validation: nothing written")
        _report(args, spec, study, candidates, "nothing (no candidate passed)", command)
        return 1
    written = _write(args, spec, config, chosen)
    _report(args, spec, study, candidates, written, command, chosen)
    return 0


def command_line(args: argparse.Namespace) -> str:
    """The command as the user could type it again (every option spelled out)."""
    parts = ["carctl", "tune"]
    for key, value in sorted(vars(args).items()):
        if key in ("handler", "command") or value in (None, False, (), []):
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            parts += [x for v in value for x in (flag, str(v))]
        elif isinstance(value, tuple):
            parts += [flag, ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)]
        else:
            parts += [flag, str(value)]
    return " ".join(shlex.quote(x) for x in parts)


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _candidates(spec: SearchSpec, study: Any, top: int) -> list[Candidate]:
    from carctl.tune import engine
    from carctl.tune.search import Candidate

    out: list[Candidate] = []
    default_cost = None
    for t in engine.finished(study):
        if t.user_attrs.get("defaults"):
            default_cost = t.value
    for t in engine.ranked(study, top + 1):
        if t.user_attrs.get("defaults") or len(out) >= top:
            continue
        out.append(
            Candidate(f"trial {t.number}", t.number, engine.trial_changes(spec.space, t), t.value)
        )
    out.append(Candidate("defaults", None, {}, default_cost))
    return out


def _validation_runs(spec: SearchSpec, args: argparse.Namespace) -> list[Any]:
    from carctl.tune.objective import RunSpec

    tracks = sorted({r.track for r in spec.runs}, key=[r.track for r in spec.runs].index)
    mus = slick_mus(sorted({r.mu for r in spec.runs}), args.validate_slick)
    seeds = range(VALIDATION_SEED0 + 1, VALIDATION_SEED0 + 1 + args.validate_seeds)
    return [RunSpec(t, s, mu, args.validate_laps) for mu in mus for t in tracks for s in seeds]


def slick_mus(mus: list[float], slick: float) -> list[float]:
    """The validation's floors: each searched μ and, first, one ``slick`` slicker.

    A set tuned at the edge of the searched floor's grip drives its tracks cleanly and
    crashes on the first corner elsewhere that asks for a little more (Spielberg +
    Oschersleben's best set on Budapest). The driver's own friction stays as the set says,
    so the slick runs ask whether it keeps a reserve. They go first: they fail first, and a
    failure cancels the candidate's remaining runs.
    """
    slicker = [round(mu * (1.0 - slick), 3) for mu in mus] if slick > 0.0 else []
    return [m for m in slicker if m not in mus] + list(mus)


def _write(args: argparse.Namespace, spec: SearchSpec, config: Config, chosen: Candidate) -> str:
    """The chosen set as a parameter file (what ``--params`` and the HUD's presets read)."""
    from carctl.params import ParamStore

    store = ParamStore()
    store.update({**spec.scenario.base, **chosen.changes, "general.driver": spec.scenario.driver})
    payload = json.dumps(diff_from_defaults(store.current), indent=2, sort_keys=True) + "\n"
    out: Path = args.out or Path(f"{spec.study}.json")
    write_atomically(out, payload)
    read_params_file(out, LiveParams())  # it loads as it will be loaded
    where = [str(out)]
    if args.preset:
        preset = config.web.resolved_presets_dir(config.paths) / f"{args.preset}.json"
        write_atomically(preset, payload)
        where.append(f"HUD preset {args.preset} ({preset})")
    lap = chosen.mean_lap()
    _say(f"wrote {chosen.label} ({lap:.3f} s mean validation lap) to {', '.join(where)}")
    return ", ".join(where)


def _report(
    args: argparse.Namespace,
    spec: SearchSpec,
    study: Any,
    candidates: list[Candidate],
    written: str,
    command: str,
    chosen: Candidate | None = None,
) -> None:
    if args.report is None:
        return
    from carctl.tune.report import render
    from carctl.tune.summary import build_report

    last = VALIDATION_SEED0 + args.validate_seeds
    v = f"{args.validate_laps} laps on seeds {VALIDATION_SEED0 + 1}..{last}"
    if args.validate_slick > 0.0:
        v += f", at each mu and {args.validate_slick:.0%} below it"
    rep = build_report(spec, study, candidates, written, command, chosen, v)
    write_atomically(args.report, render(rep))
    _say(f"report: {args.report}")


COMMAND = Command("tune", "search live parameters on simulated laps (Optuna, Dask)", configure, run)
