"""`uavnav train` and `uavnav bench train` (torch is imported lazily)."""

from __future__ import annotations

import argparse
from typing import Any

from uavnav.agents import ALGOS, PEER_ALGOS, registry
from uavnav.agents.learner import LEARNERS
from uavnav.cli.common import nonneg_int, positive_int, print_json, share_range


def register(sub: Any, bench_sub: Any) -> None:
    """Add ``train`` to the top-level subcommands and ``train`` to ``bench``."""
    algos = "\n".join(f"  {a.name:18s} {a.summary}" for a in registry.REGISTRY.values())
    p = sub.add_parser("train", help="train an agent (metrics.csv, checkpoints, --resume)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Train one of the DRL agents on a scenario. Writes DIR/metrics.csv (a row per\n"
                                   "episode), DIR/config.toml and DIR/model/ (checkpoint); Ctrl-C saves a\n"
                                   "checkpoint, --resume continues it exactly.",
                       epilog=f"algorithms (--algo; uavnav.agents.registry):\n{algos}")
    p.add_argument("--algo", required=True, help=f"one of: {', '.join(ALGOS)}; peers (uavnav[peers]): "
                   f"{', '.join(PEER_ALGOS)}")
    p.add_argument("--scenario", required=True, help="scenario name (convergence, mixed, fast) or a .toml file")
    p.add_argument("--episodes", type=positive_int, required=True, help="train until this many episodes have ended")
    p.add_argument("--seed", type=nonneg_int, default=0, help="run seed: env i is seeded seed*1000+i (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory (must not exist unless --resume)")
    p.add_argument("--config", metavar="FILE", help="TOML file of hyper-parameters (configs/algos/<algo>.toml)")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in DIR/model/")
    p.add_argument("--num-envs", type=positive_int, default=None,
                   help="parallel envs in the batched env (default 16; peers: their config's num_envs)")
    p.add_argument("--checkpoint-every", type=positive_int, default=100, metavar="K",
                   help="checkpoint every K episodes (default 100; always at the end and on Ctrl-C)")
    p.add_argument("--eval-every", type=nonneg_int, default=0, metavar="K",
                   help="every K episodes (and at the end) evaluate the greedy policy on validation episodes of "
                        "the training scenario and append a row to DIR/evals.csv (default 0: never)")
    p.add_argument("--eval-episodes", type=positive_int, default=150, metavar="N",
                   help="episodes per periodic evaluation (default 150, the Table 3 protocol)")
    p.add_argument("--eval-seed", type=nonneg_int, default=0, help="evaluation seed of the periodic evaluations")
    p.add_argument("--uavs", type=positive_int, default=None, metavar="N",
                   help="train in the swarm: respawning airspaces of N UAVs, every UAV a row of the batch (one "
                        "network; --num-envs rows, a multiple of N); the model's metadata records it (docs/swarm.md)")
    p.add_argument("--share-range", type=share_range, default=None, metavar="R",
                   help="with --uavs: the UAVs within R metres (a number or inf) share their echoes, which the "
                        "model's track front end fuses")
    p.add_argument("--learner", choices=LEARNERS, default="auto",
                   help="where the gradient steps run: in a learner process beside the loop (process), in the loop "
                        "(inline), or auto (process on Linux where a spare CPU core exists); the same run bit for bit")
    p.add_argument("--tensorboard", action="store_true", help="write TensorBoard scalars to DIR/tb/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.set_defaults(func=cmd_train)

    b = bench_sub.add_parser("train", help="training throughput (env-steps/s including learning), optionally vs SB3",
                             description="Train ALGO for N env-steps on `convergence` with the native batched env "
                                         "and report env-steps/s including learning; --vs-sb3 also times "
                                         "stable-baselines3's DQN with the same MLP, batch size, buffer size, "
                                         "train frequency and learning rate, in the same run.")
    b.add_argument("--algo", required=True, help=f"one of: {', '.join(ALGOS)}")
    b.add_argument("--steps", type=positive_int, required=True, help="env-steps (frames) to train for")
    b.add_argument("--vs-sb3", action="store_true", help="also time SB3's DQN (needs stable-baselines3)")
    b.add_argument("--num-envs", type=positive_int, default=16, help="parallel envs for ours (default 16)")
    b.add_argument("--scenario", default="convergence", help="scenario (default convergence)")
    b.add_argument("--seed", type=nonneg_int, default=0)
    b.add_argument("--learner", choices=LEARNERS, default="auto", help="where ours takes its gradient steps "
                   "(as uavnav train --learner; default auto)")
    b.add_argument("--json", action="store_true", help="print a JSON object as the last line")
    b.set_defaults(func=cmd_bench_train)


def cmd_train(args: argparse.Namespace) -> int:
    """Handler of `uavnav train`: :func:`uavnav.api.train`, then its summary."""
    from uavnav import api
    from uavnav.agents.launch import summary_line

    summary = api.train(args.algo, args.scenario, args.episodes, args.out, seed=args.seed, config=args.config,
                        resume=args.resume, num_envs=args.num_envs, checkpoint_every=args.checkpoint_every,
                        eval_every=args.eval_every, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
                        tensorboard=args.tensorboard, progress=not args.no_progress, uavs=args.uavs,
                        share_range=args.share_range, learner=args.learner)
    if args.json:
        print_json(summary)
    else:
        print(summary_line(summary))
    return 130 if summary["interrupted"] else 0


def cmd_bench_train(args: argparse.Namespace) -> int:
    """Handler of `uavnav bench train`."""
    from uavnav.agents.launch import check_algo

    check_algo(args.algo)
    from uavnav.agents.bench import bench_train

    res = bench_train(args.algo, args.steps, vs_sb3=args.vs_sb3, num_envs=args.num_envs, scenario=args.scenario,
                      seed=args.seed, learner=args.learner)
    if args.json:
        print_json(res)
    else:
        sb3 = res["sb3_steps_per_s"]
        print(f"{args.algo}: ours {res['ours_steps_per_s']} env-steps/s"
              + (f", SB3 DQN {sb3} env-steps/s, ratio {res['ratio']}" if sb3 is not None else ""))
    return 0
