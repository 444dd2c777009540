"""Platform commands: `uavnav bench env` and `uavnav render`."""

from __future__ import annotations

import argparse
import os
import platform
import time
from typing import Any

import numpy as np

from uavnav.cli import nonneg_int, positive_int, print_json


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
    r.add_argument("--json", action="store_true", help="print the episode's indicators as JSON")
    r.set_defaults(func=render_episode)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    o: dict[str, Any] = {}
    if getattr(args, "obstacles", None) is not None:
        o["num_obstacles"] = args.obstacles
    if getattr(args, "speed", None) is not None:
        o["obstacle_speed"] = args.speed
    return o


def bench_env(args: argparse.Namespace) -> int:
    """Time N worlds in the native VectorEnv against SyncVectorEnv over N single envs."""
    import gymnasium as gym

    import uavnav  # noqa: F401

    n, steps = args.num_envs, args.steps
    kw = dict(scenario=args.scenario, mode=args.mode, **_overrides(args))
    rng = np.random.default_rng(args.seed)
    actions = rng.integers(0, 16, size=(steps, n))

    def timed(env: gym.vector.VectorEnv) -> float:
        env.reset(seed=args.seed)
        for t in range(min(5, steps)):  # warm-up
            env.step(actions[t])
        env.reset(seed=args.seed)
        t0 = time.perf_counter()
        for t in range(steps):
            env.step(actions[t])
        dt = time.perf_counter() - t0
        env.close()
        return n * steps / dt

    batched = timed(gym.make_vec("uavnav/Airspace-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw))
    sync = timed(gym.make_vec("uavnav/Airspace-v0", num_envs=n, vectorization_mode="sync", **kw))
    out = {
        "batched_steps_per_s": round(batched, 1),
        "sync_vector_steps_per_s": round(sync, 1),
        "ratio": round(batched / sync, 2),
        "num_envs": n,
        "steps": steps,
        "scenario": args.scenario,
        "num_obstacles": gym.make("uavnav/Airspace-v0", **kw).unwrapped.scenario.num_obstacles,
        "machine": f"{platform.machine()} {os.cpu_count()} cpu, {platform.python_implementation()} "
                   f"{platform.python_version()}, numpy {np.__version__}",
    }
    if not args.json:
        print(f"native batched: {out['batched_steps_per_s']:,.0f} env-steps/s   "
              f"SyncVectorEnv: {out['sync_vector_steps_per_s']:,.0f} env-steps/s   ratio {out['ratio']}x "
              f"(N={n}, {steps} steps, {out['num_obstacles']} obstacles)")
    else:
        print_json(out)
    return 0


def render_episode(args: argparse.Namespace) -> int:
    """Fly one episode (single env, rgb frames) and save it as an animation."""
    import gymnasium as gym

    import uavnav  # noqa: F401
    from uavnav.sim.render import save_animation

    env = gym.make("uavnav/Airspace-v0", scenario=args.scenario, mode=args.mode, render_mode="rgb_array",
                   show_rays=not args.no_rays, **_overrides(args))
    base = env.unwrapped
    from uavnav.eval.commands import load_policy

    policy, name, _ = load_policy(args.model, args.policy or (None if args.model else "greedy"), base.scenario)
    obs, _ = env.reset(seed=args.seed)
    state = policy.reset_state(policy.initial_state(1), np.ones(1, dtype=bool))
    frames = [env.render()]
    while True:
        a, state = policy.act(obs[None, :], state, explore=False, world=base.world)
        obs, _, terminated, truncated, info = env.step(int(np.asarray(a).reshape(-1)[0]))
        frames.append(env.render())
        if terminated or truncated:
            break
    path = save_animation(frames, args.out, fps=args.fps)
    m = dict(info["episode_metrics"], timeout=bool(truncated), out_of_bounds=bool(info["out_of_bounds"]),
             policy=name, scenario=base.scenario.name, seed=args.seed, out=str(path))
    if not args.json:
        print(f"{m['policy']} on {m['scenario']} (seed {args.seed}): reached={m['reached']} "
              f"collisions={m['collisions']} mutations={m['mutations']} path={m['path_length']:.0f} m "
              f"frames={m['frames']} -> {path}")
    print_json(m) if args.json else None
    return 0
