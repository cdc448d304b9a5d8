"""``carctl learn imitation`` and ``carctl learn qlearn``: train and save the models."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from carctl.config import load_config
from carctl.errors import UsageError
from carctl.learn.drivers import IMITATION_MODEL, QL_MODEL
from carctl.sim.track import load_track


def add_parser(sub: Any) -> None:
    """``carctl learn``'s options (``sub`` is the CLI's subparsers object)."""
    learn: argparse.ArgumentParser = sub.add_parser(
        "learn", help="train the learned drivers on the simulator"
    )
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
    ql.add_argument("--seed", type=int, default=0, help="random seed of the agent")
    ql.add_argument(
        "--checkpoint", type=Path, default=Path("ql-checkpoint"), help="checkpoint folder"
    )
    ql.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    ql.add_argument("--out", type=Path, default=QL_MODEL, help="model path (no suffix)")
    ql.add_argument("--curve", type=Path, default=None, help="write the reward curve (SVG)")


def cmd_learn(args: argparse.Namespace) -> int:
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
    from carctl.learn.qlearn import AgentConfig, Curriculum, Trainer, load_checkpoint

    cur = Curriculum(args.sector_episodes, args.lap_episodes, args.three_lap_episodes)
    if cur.total < 1 or args.hold < 1:
        raise UsageError("--sector-episodes", str(cur.total), "need episodes and --hold >= 1")
    trainer = Trainer(
        track,
        config,
        cur,
        AgentConfig(seed=args.seed),
        hold=args.hold,
        eval_every=args.eval_every,
        eval_laps=args.eval_laps,
    )
    if args.resume:
        if not (args.checkpoint / "state.json").exists():
            raise UsageError("--resume", str(args.checkpoint), "no checkpoint there")
        load_checkpoint(args.checkpoint, trainer)
        print(f"resuming at episode {trainer.state.episode}", file=sys.stderr)
    st = trainer.train(args.checkpoint, max_minutes=args.max_minutes, model_out=args.out)
    if args.curve is not None:
        write_curve(args.curve, st.history)
    if trainer.best is None:
        print("no clean greedy evaluation: model not written", file=sys.stderr)
        return 1
    print(
        json.dumps(
            {
                "episodes": st.episode,
                "minutes": round(st.wall_s / 60.0, 2),
                "best_episode": st.best_episode,
                "best_eval_average_s": round(st.best_average, 3),
                "model": str(args.out),
            }
        )
    )
    return 0
