"""Platform commands: `uavnav bench env` and `uavnav render`."""

from __future__ import annotations

import argparse
from typing import Any

from uavnav.cli.common import nonneg_int, positive_int, print_json, share_range


def register(sub: Any, bench_sub: Any) -> None:
    """Add `bench env` and `render` to the command line."""
    p = bench_sub.add_parser("env", help="native batched env vs Gymnasium SyncVectorEnv, same run",
                             description="Step N worlds with random headings in the native batched env and in "
                                         "Gymnasium's SyncVectorEnv over N single envs, in the same run, and "
                                         "print both env-steps/s and their ratio (--json: one JSON object).")
    p.add_argument("--num-envs", type=positive_int, default=256, help="worlds stepped together (N)")
    p.add_argument("--steps", type=positive_int, default=200, help="vector steps timed for each env")
    p.add_argument("--scenario", default="mixed", help="scenario name or TOML file")
    p.add_argument("--obstacles", type=nonneg_int, default=None, help="override num_obstacles")
    p.add_argument("--mode", default="training", choices=["training", "validation"])
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=bench_env)

    r = sub.add_parser("render", help="fly one episode with a policy and write an animation",
                       description="Fly one episode of a scenario with a planner (--policy) or a trained model "
                                   "(--model) and write it as an animation (GIF, or MP4 with ffmpeg).")
    src = r.add_mutually_exclusive_group()
    src.add_argument("--policy", default=None, help="planner: greedy, apf, track, vo, oracle (default greedy)")
    src.add_argument("--model", default=None, help="a trained model directory (uavnav train --out DIR)")
    r.add_argument("--scenario", default="mixed", help="scenario name or TOML file")
    r.add_argument("--mode", default="validation", choices=["training", "validation"])
    r.add_argument("--seed", type=nonneg_int, default=0, help="episode seed")
    r.add_argument("--obstacles", type=nonneg_int, default=None, help="override num_obstacles")
    r.add_argument("--speed", type=float, default=None, help="override obstacle_speed (m/frame)")
    r.add_argument("--out", default="run.gif", help="output file (.gif, or .mp4 if ffmpeg is available)")
    r.add_argument("--fps", type=positive_int, default=20)
    r.add_argument("--no-rays", action="store_true", help="do not draw the rangefinder rays")
    r.add_argument("--uavs", type=positive_int, default=None, metavar="N",
                   help="an airspace of N UAVs, every UAV with the policy, each trail in its own colour")
    r.add_argument("--share-range", type=share_range, default=None, metavar="R",
                   help="with --uavs: the UAVs within R metres (a number or inf) share their echoes")
    r.add_argument("--json", action="store_true", help="print the episode's indicators as JSON")
    r.set_defaults(func=render_episode)


def bench_env(args: argparse.Namespace) -> int:
    """Handler of `uavnav bench env`: :func:`uavnav.envs.bench.bench_env`, then its figures."""
    from uavnav.envs.bench import bench_env as run_bench

    overrides = {} if args.obstacles is None else {"num_obstacles": args.obstacles}
    out = run_bench(args.num_envs, args.steps, scenario=args.scenario, mode=args.mode, seed=args.seed, **overrides)
    if not args.json:
        print(f"native batched: {out['batched_steps_per_s']:,.0f} env-steps/s   "
              f"SyncVectorEnv: {out['sync_vector_steps_per_s']:,.0f} env-steps/s   ratio {out['ratio']}x "
              f"(N={out['num_envs']}, {out['steps']} steps, {out['num_obstacles']} obstacles)")
    else:
        print_json(out)
    return 0


def render_episode(args: argparse.Namespace) -> int:
    """Handler of `uavnav render`: :func:`uavnav.api.render_episode`, then the episode's indicators."""
    from uavnav import api

    m = api.render_episode(args.out, model=args.model, policy=args.policy, scenario=args.scenario, mode=args.mode,
                           seed=args.seed, num_obstacles=args.obstacles, obstacle_speed=args.speed, fps=args.fps,
                           rays=not args.no_rays, uavs=args.uavs, share_range=args.share_range)
    if args.json:
        print_json(m)
    elif args.uavs is not None:
        print(f"{m['policy']} on {m['scenario']} (seed {args.seed}), {m['uavs']} UAVs: reached={m['reached']} "
              f"success={m['success']} collisions={m['collisions']} uav_collisions={m['uav_collisions']} "
              f"frames={m['frames']} -> {m['out']}")
    else:
        print(f"{m['policy']} on {m['scenario']} (seed {args.seed}): reached={m['reached']} "
              f"collisions={m['collisions']} mutations={m['mutations']} path={m['path_length']:.0f} m "
              f"frames={m['frames']} -> {m['out']}")
    return 0
