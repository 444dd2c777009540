"""`uavnav bench swarm`: the batched multi-UAV swarm against the PettingZoo env one world at a time."""

from __future__ import annotations

import argparse
from typing import Any

from uavnav.cli.common import nonneg_int, positive_int, print_json


def register(sub: Any, bench_sub: Any) -> None:
    """Add `swarm` to `bench`."""
    p = bench_sub.add_parser("swarm", help="batched multi-UAV swarm vs the PettingZoo env one world at a time",
                             description="Fly E worlds of N UAVs with random headings in the batched swarm and as "
                                         "E PettingZoo parallel envs stepped one world at a time, in the same run, "
                                         "and print both UAV-steps/s and their ratio (uavnav.swarm.bench; needs "
                                         "the optional extra swarm).")
    p.add_argument("--num-envs", type=positive_int, default=64, help="worlds (E, default 64)")
    p.add_argument("--uavs", type=positive_int, default=4, help="UAVs in each world (N, default 4)")
    p.add_argument("--steps", type=positive_int, default=200, help="frames timed for each (default 200)")
    p.add_argument("--scenario", default="mixed", help="scenario name or TOML file (default mixed)")
    p.add_argument("--obstacles", type=nonneg_int, default=None, help="override num_obstacles")
    p.add_argument("--mode", default="training", choices=["training", "validation"])
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=bench_swarm)


def bench_swarm(args: argparse.Namespace) -> int:
    """Handler of `uavnav bench swarm`: :func:`uavnav.swarm.bench.bench_swarm`, then its figures."""
    from uavnav.swarm.bench import bench_swarm as run_bench

    overrides = {} if args.obstacles is None else {"num_obstacles": args.obstacles}
    out = run_bench(args.num_envs, args.uavs, args.steps, scenario=args.scenario, mode=args.mode, seed=args.seed,
                    **overrides)
    if args.json:
        print_json(out)
    else:
        print(f"batched swarm: {out['ours_uav_steps_per_s']:,.0f} UAV-steps/s   one world at a time: "
              f"{out['loop_uav_steps_per_s']:,.0f} UAV-steps/s   ratio {out['ratio']}x "
              f"(E={out['num_envs']}, N={out['uavs']}, {out['steps']} steps, {out['num_obstacles']} obstacles)")
    return 0
