"""``carctl learn imitation`` and ``carctl learn qlearn``: train and save the models."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from carctl.cli.common import Command
from carctl.cli.tune import find_track
from carctl.config import load_config
from carctl.errors import UsageError
from carctl.pipeline.learned.drivers import IMITATION_MODEL, QL_MODEL


def configure(learn: argparse.ArgumentParser) -> None:
    lsub = learn.add_subparsers(dest="learn_command", required=True)

    im = lsub.add_parser("imitation", help="MLP imitating WF5 (with DAgger)")
    im.add_argument("--config", type=Path, help="configuration file (TOML)")
    im.add_argument("--track", default=None, help="track to train on (default: seed)")
    im.add_argument("--episodes", type=int, default=30, help="WF5-driven episodes")
    im.add_argument("--dagger-rounds", type=int, default=4, help="rounds driven by the learner")
    im.add_argument("--dagger-episodes", type=int, default=15, help="episodes per DAgger round")
    im.add_argument("--duration", type=float, default=25.0, help="sim seconds per episode")
    im.add_argument("--eval-laps", type=int, default=10, help="closed-loop laps after training")
    im.add_argument("--seed", type=int, default=0, help="random seed")
    im.add_argument("--out", type=Path, default=IMITATION_MODEL, help="model path (no suffix)")

    ql = lsub.add_parser("qlearn", help="the Q-learning hybrid on top of WF5")
    ql.add_argument("--config", type=Path, help="configuration file (TOML)")
    ql.add_argument("--track", default=None, help="track to train on (default: seed)")
    ql.add_argument("--sector-episodes", type=int, default=1500, help="phase 1 episodes")
    ql.add_argument("--lap-episodes", type=int, default=500, help="phase 2 episodes (1 lap)")
    ql.add_argument("--three-lap-episodes", type=int, default=50, help="phase 3 (3 laps)")
    ql.add_argument("--hold", type=int, default=8, help="scans an action is held for")
    ql.add_argument("--eval-laps", type=int, default=5, help="laps of each greedy evaluation")
    ql.add_argument("--eval-every", type=int, default=50, help="greedy evaluation period")
    ql.add_argument("--max-minutes", type=float, default=None, help="stop (and save) after")
    ql.add_argument(
        "--validate-seeds",
        type=_seeds,
        default=None,
        help="seeds of the final validation (default: 1-3, 5-7)",
    )
    ql.add_argument("--validate-laps", type=int, default=10, help="laps per validation seed")
    ql.add_argument(
        "--tracks",
        default=None,
        help="train on several tracks (names or files, comma-separated) instead of --track",
    )
    ql.add_argument(
        "--workers", type=int, default=2, help="local Dask workers driving the validation"
    )
    ql.add_argument("--cluster", default=None, help="an existing Dask scheduler, tcp://HOST:8786")
    ql.add_argument(
        "--train-seeds", type=_seeds, default=(1, 2, 3), help="seeds of the training episodes"
    )
    ql.add_argument("--seed", type=int, default=0, help="random seed of the agent")
    ql.add_argument(
        "--checkpoint", type=Path, default=Path("ql-checkpoint"), help="checkpoint folder"
    )
    ql.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    ql.add_argument("--out", type=Path, default=QL_MODEL, help="model path (no suffix)")
    ql.add_argument("--curve", type=Path, default=None, help="write the reward curve (SVG)")


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seeds like 1,2,3") from None
    return seeds


def run(args: argparse.Namespace) -> int:
    from carctl.sim.track import load_track

    config = load_config(args.config)
    track = load_track(args.track)
    if args.learn_command == "imitation":
        from carctl.learn.imitation import ImitationConfig, train_imitation

        if args.episodes < 2:
            raise UsageError("--episodes", str(args.episodes), "must be at least 2")
        cfg = ImitationConfig(
            episodes=args.episodes,
            dagger_rounds=args.dagger_rounds,
            dagger_episodes=args.dagger_episodes,
            duration=args.duration,
            eval_laps=args.eval_laps,
            seed=args.seed,
        )
        meta = train_imitation(track, config, cfg, args.out)
        print(json.dumps({k: meta[k] for k in ("mse_train", "mse_heldout", "closed_loop")}))
        return 0
    from carctl.learn.curve import write_curve
    from carctl.learn.qlearn import (
        VALIDATION_SEEDS,
        AgentConfig,
        Curriculum,
        Trainer,
        load_checkpoint,
        save_checkpoint,
    )

    cur = Curriculum(args.sector_episodes, args.lap_episodes, args.three_lap_episodes)
    if cur.total < 1 or args.hold < 1:
        raise UsageError("--sector-episodes", str(cur.total), "need episodes and --hold >= 1")
    if args.validate_laps < 1:
        raise UsageError("--validate-laps", str(args.validate_laps), "must be at least 1")
    tracks = [track] if not args.tracks else [find_track(t) for t in args.tracks.split(",") if t]
    trainer = Trainer(
        tracks,
        config,
        cur,
        AgentConfig(seed=args.seed),
        hold=args.hold,
        train_seeds=args.train_seeds,
        eval_every=args.eval_every,
        eval_laps=args.eval_laps,
    )
    if args.resume:
        if not (args.checkpoint / "state.json").exists():
            raise UsageError("--resume", str(args.checkpoint), "no checkpoint there")
        load_checkpoint(args.checkpoint, trainer)
        print(f"resuming at episode {trainer.state.episode}", file=sys.stderr)
    st = trainer.train(args.checkpoint, max_minutes=args.max_minutes)
    if args.curve is not None:
        write_curve(args.curve, st.history)
    t0 = time.perf_counter()
    seeds = args.validate_seeds or VALIDATION_SEEDS
    from carctl.tune.cluster import connect

    with connect(args.workers, args.cluster) as client:
        ok = trainer.validate(seeds, args.validate_laps, client=client)
    minutes = (time.perf_counter() - t0) / 60.0
    save_checkpoint(args.checkpoint, trainer)  # keeps the validation table with the rest
    if not ok:
        print(
            "no kept network lapped every validation seed cleanly: model not written",
            file=sys.stderr,
        )
        return 1
    trainer.save_best(args.out, minutes)
    print(
        json.dumps(
            {
                "episodes": st.episode,
                "train_minutes": round(st.wall_s / 60.0, 2),
                "validation_minutes": round(minutes, 2),
                "best_episode": st.best_episode,
                "margin": st.best_margin,
                "validation_average_s": round(st.best_average, 3),
                "model": str(args.out),
            }
        )
    )
    return 0


COMMAND = Command("learn", "train the learned drivers on the simulator", configure, run)
