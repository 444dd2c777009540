"""`uavnav evaluate`: the paper's indicators of a trained model or a planner.

    uavnav evaluate (--model DIR | --policy {greedy,apf,track,track-shared,vo,oracle} | --onnx FILE) --scenario NAME
                    [--mode validation|training] [--obstacles N] [--speed V]
                    --episodes N --seed S [--num-envs B] [--choice packed|avoid|acquire]
                    [--uavs N [--share-range R [--fuse-echoes]]] [--csv FILE] [--json]

``--obstacles`` overrides ``num_obstacles``, ``--speed`` sets a single obstacle speed class
(``obstacle_speed``). With ``--json`` the last line printed is one JSON object (the summary of
:func:`uavnav.api.evaluate`); without it a table. ``--csv`` writes one row per episode.
``collisions_by_speed`` counts the collision events by the speed class of the obstacle hit.
``--choice avoid`` (or ``acquire``) flies a Layered-RQN model's sub-network alone, to see what each
network learnt.
``--uavs N`` flies --episodes airspaces of N UAVs each, every UAV with the policy (docs/swarm.md); the indicators
are per UAV-episode and the JSON adds ``uavs``, ``share_range``, ``uav_collisions_total`` and
``uav_collisions_mean``. ``--share-range R`` (metres, or ``inf``) lets the UAVs within R metres share their
rangefinder echoes, delivered one frame late: ``track-shared`` and models trained with sharing fuse them into their
tracks; ``--fuse-echoes`` makes any model with the ``track`` front end fuse them (a model trained alone).
"""

from __future__ import annotations

import argparse
from typing import Any

from uavnav.cli.common import finite_nonneg, nonneg_int, positive_int, print_json, share_range
from uavnav.eval.evaluation import CHOICES
from uavnav.planners import PLANNERS
from uavnav.sim.scenarios import MODES


def register(sub: Any, bench_sub: Any) -> None:
    """Add `evaluate` to the top-level subcommands and `eval` to `bench`."""
    p = sub.add_parser("evaluate", help="the paper's indicators (CN, PL, SR, MN) of a model or a planner",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", metavar="DIR", help="a trained model directory (uavnav.agents.load)")
    p.add_argument("--policy", metavar="NAME", help=f"a planner: one of {', '.join(PLANNERS)}")
    p.add_argument("--onnx", metavar="FILE", help="an exported policy (uavnav export), run by onnxruntime")
    p.add_argument("--scenario", required=True, help="convergence, mixed, fast or a .toml file")
    p.add_argument("--mode", default="validation", help=f"one of {', '.join(MODES)} (default validation)")
    p.add_argument("--obstacles", type=nonneg_int, default=None, help="override num_obstacles")
    p.add_argument("--speed", type=finite_nonneg, default=None, help="override obstacle_speed (m/frame)")
    p.add_argument("--episodes", type=positive_int, required=True)
    p.add_argument("--seed", type=nonneg_int, required=True, help="evaluation seed (episode k: 1e6 + 1e4*S + k)")
    p.add_argument("--num-envs", type=positive_int, default=None, help="episodes run at once (default: all, <= 256)")
    p.add_argument("--choice", default="packed", help=f"Layered-RQN models: {', '.join(CHOICES)} (default packed: "
                   "the Packed Network chooses; avoid / acquire: always that sub-network, to see what each learnt)")
    p.add_argument("--uavs", type=positive_int, default=None, metavar="N",
                   help="fly airspaces of N UAVs, every UAV with the policy (one result per UAV-episode)")
    p.add_argument("--share-range", type=share_range, default=None, metavar="R",
                   help="with --uavs: the UAVs within R metres (a number or inf) share their echoes")
    p.add_argument("--fuse-echoes", action="store_true",
                   help="with --share-range and a model with the track front end: its front end fuses the shared "
                   "echoes even if it was trained alone")
    p.add_argument("--csv", metavar="FILE", default=None, help="write one row per episode")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=handle)
    b = bench_sub.add_parser("eval", help="evaluation speed: episodes/s and frames/s of one evaluation",
                             description="Flies the episodes `uavnav evaluate` flies (rows of the batched env) and "
                             "prints how fast: episodes_per_s, frames_per_s, wall_s, episodes, frames "
                             "(uavnav.eval.bench).")
    b.add_argument("--model", metavar="DIR", help="a trained model directory")
    b.add_argument("--policy", metavar="NAME", help=f"a planner: one of {', '.join(PLANNERS)}")
    b.add_argument("--onnx", metavar="FILE", help="an exported policy, run by onnxruntime")
    b.add_argument("--scenario", default="mixed", help="convergence, mixed, fast or a .toml file (default mixed)")
    b.add_argument("--mode", default="validation", help=f"one of {', '.join(MODES)} (default validation)")
    b.add_argument("--episodes", type=positive_int, default=60, help="episodes flown (default 60)")
    b.add_argument("--seed", type=nonneg_int, default=0, help="evaluation seed (default 0)")
    b.add_argument("--num-envs", type=positive_int, default=None, help="episodes run at once (default: all, <= 256)")
    b.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    b.set_defaults(func=handle_bench)


def handle_bench(args: argparse.Namespace) -> int:
    """Handler of `uavnav bench eval`: :func:`uavnav.eval.bench.bench_eval`, then its figures."""
    from uavnav.eval.bench import bench_eval

    res = bench_eval(args.model, args.policy, args.onnx, scenario=args.scenario, mode=args.mode,
                     episodes=args.episodes, seed=args.seed, num_envs=args.num_envs)
    if args.json:
        print_json(res)
    else:
        print(f"{res['policy']} on {res['scenario']} ({res['mode']}): {res['episodes']} episodes, {res['frames']} "
              f"frames in {res['wall_s']:.2f} s = {res['episodes_per_s']} episodes/s, {res['frames_per_s']} "
              f"frames/s (SR {res['success_rate']:.3f})")
    return 0


def _fmt_ci(ci: list) -> str:
    if not ci or ci[0] is None:
        return "-"
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]"


def format_table(s: dict[str, Any]) -> str:
    """The human-readable table of a summary."""
    pl = "-" if s["path_length_mean"] is None else f"{s['path_length_mean']:.1f}"
    rows = [
        ("SR (success rate)", f"{s['success_rate']:.3f}", _fmt_ci(s["success_rate_ci"])),
        ("CN total", str(s["collisions_total"]), ""),
        ("CN per episode", f"{s['collisions_mean']:.3f}", _fmt_ci(s["collisions_mean_ci"])),
        ("MN per episode", f"{s['mutations_mean']:.3f}", _fmt_ci(s["mutations_mean_ci"])),
        ("PL (successful, m)", pl, _fmt_ci(s["path_length_mean_ci"])),
        ("CN by obstacle speed", ", ".join(f"{k}: {v}" for k, v in s.get("collisions_by_speed", {}).items()) or "-",
         "(m/frame: events)"),
        ("timeouts", str(s["timeouts"]), ""),
        ("out of bounds", str(s["out_of_bounds"]), ""),
    ]
    head = (f"{s['policy']} on {s['scenario']} ({s['mode']}, {s['num_obstacles']} obstacles at "
            f"{'/'.join(f'{v:g}' for v in s['obstacle_speeds'])} m/frame), {s['episodes']} episodes, "
            f"seed {s['seed']}, {s['wall_s']:.1f} s")
    if "uavs" in s:
        rows.insert(3, ("UAV collisions total", str(s["uav_collisions_total"]), ""))
        rows.insert(4, ("UAV coll. per UAV-ep", f"{s['uav_collisions_mean']:.3f}",
                        _fmt_ci(s["uav_collisions_mean_ci"])))
        share = ("no sharing" if s["share_range"] is None else "echoes shared among all" if s["share_range"] == "inf"
                 else f"echoes shared within {s['share_range']:g} m")
        head += f"\n{s['airspaces']} airspaces of {s['uavs']} UAVs ({share}): one row per UAV-episode"
    lines = [head, f"{'indicator':<20} {'value':>10}  95% CI"]
    lines += [f"{a:<20} {b:>10}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def handle(args: argparse.Namespace) -> int:
    """Handler of `uavnav evaluate`: :func:`uavnav.api.evaluate`, then the table or the JSON line."""
    from uavnav import api

    summary = api.evaluate(args.model, args.policy, args.scenario, onnx=args.onnx, mode=args.mode,
                           num_obstacles=args.obstacles, obstacle_speed=args.speed, episodes=args.episodes,
                           seed=args.seed, num_envs=args.num_envs, choice=args.choice, csv=args.csv,
                           uavs=args.uavs, share_range=args.share_range, fuse_echoes=args.fuse_echoes)
    if args.json:
        print_json(summary)
    else:
        print(format_table(summary))
        if args.csv:
            print(f"per-episode rows: {args.csv}")
    return 0
