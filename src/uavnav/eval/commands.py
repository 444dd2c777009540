"""`uavnav evaluate`: the paper's indicators of a trained model or a planner.

    uavnav evaluate (--model DIR | --policy {greedy,apf,vo,oracle} | --onnx FILE) --scenario NAME
                    [--mode validation|training] [--obstacles N] [--speed V]
                    --episodes N --seed S [--num-envs B] [--choice packed|avoid|acquire]
                    [--csv FILE] [--json]

``--obstacles`` overrides ``num_obstacles``, ``--speed`` sets a single obstacle speed class
(``obstacle_speed``). With ``--json`` the last line printed is one JSON object (the summary of
:func:`uavnav.eval.commands.evaluate`); without it a table. ``--csv`` writes one row per episode.
``collisions_by_speed`` counts the collision events by the speed class of the obstacle hit.
``--choice avoid`` (or ``acquire``) flies a Layered-RQN model's sub-network alone, to see what each
network learnt.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path
from typing import Any

from uavnav.eval.metrics import CSV_COLUMNS, episode_rows, summarize
from uavnav.eval.runner import run_episodes
from uavnav.planners import PLANNERS, make_planner
from uavnav.sim.scenarios import MODES, make_scenario


def _finite_nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite non-negative number, got {text!r}")
    return v


CHOICES = ("packed", "avoid", "acquire")


def register(sub, bench_sub) -> None:
    """Add the `evaluate` subcommand."""
    from uavnav.cli import nonneg_int, positive_int

    p = sub.add_parser("evaluate", help="the paper's indicators (CN, PL, SR, MN) of a model or a planner",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", metavar="DIR", help="a trained model directory (uavnav.agents.load)")
    p.add_argument("--policy", metavar="NAME", help=f"a planner: one of {', '.join(PLANNERS)}")
    p.add_argument("--onnx", metavar="FILE", help="an exported policy (uavnav export), run by onnxruntime")
    p.add_argument("--scenario", required=True, help="convergence, mixed, fast or a .toml file")
    p.add_argument("--mode", default="validation", help=f"one of {', '.join(MODES)} (default validation)")
    p.add_argument("--obstacles", type=nonneg_int, default=None, help="override num_obstacles")
    p.add_argument("--speed", type=_finite_nonneg, default=None, help="override obstacle_speed (m/frame)")
    p.add_argument("--episodes", type=positive_int, required=True)
    p.add_argument("--seed", type=nonneg_int, required=True, help="evaluation seed (episode k: 1e6 + 1e4*S + k)")
    p.add_argument("--num-envs", type=positive_int, default=None, help="episodes run at once (default: all, <= 256)")
    p.add_argument("--choice", default="packed", help=f"Layered-RQN models: {', '.join(CHOICES)} (default packed: "
                   "the Packed Network chooses; avoid / acquire: always that sub-network, to see what each learnt)")
    p.add_argument("--csv", metavar="FILE", default=None, help="write one row per episode")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=handle)


def load_policy(model: str | None, policy: str | None, scenario, onnx: str | None = None) -> tuple[Any, str, dict]:
    """(policy, its name, metadata) from exactly one of --model / --policy / --onnx."""
    if sum(v is not None for v in (model, policy, onnx)) != 1:
        raise ValueError("give exactly one of --model DIR, --policy NAME or --onnx FILE "
                         f"(policies: {', '.join(PLANNERS)})")
    if onnx is not None:
        from uavnav.deploy.policy import onnx_policy_for

        return onnx_policy_for(onnx, scenario)
    if policy is not None:
        return make_planner(policy, scenario), policy, {}
    path = Path(model)
    if not path.is_dir():
        raise ValueError(f"--model {model!r} is not a directory")
    try:
        from uavnav import agents
    except ImportError as e:
        raise ValueError(f"--model needs uavnav.agents, which cannot be imported: {e}") from e
    if not hasattr(agents, "load"):
        raise ValueError("--model needs uavnav.agents.load, which does not exist yet")
    agent = agents.load(str(path))
    meta = dict(getattr(agent, "metadata", {}) or {})
    return agent, f"model:{meta.get('algo', path.name)}", meta


def evaluate(model: str | None, policy: str | None, scenario: str, mode: str = "validation",
             obstacles: int | None = None, speed: float | None = None, episodes: int = 150, seed: int = 0,
             num_envs: int | None = None, choice: str = "packed",
             onnx: str | None = None) -> tuple[dict[str, Any], list[dict]]:
    """(summary, per-episode dicts) of one evaluation; the summary is what `--json` prints.

    ``choice`` (Layered-RQN models only): "packed" flies the Packed Network's choice, "avoid" or
    "acquire" always that sub-network's heading.
    """
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} is not allowed; choose one of {', '.join(MODES)}")
    if choice not in CHOICES:
        raise ValueError(f"--choice {choice!r} is not allowed; choose one of {', '.join(CHOICES)}")
    overrides: dict[str, Any] = {}
    if obstacles is not None:
        overrides["num_obstacles"] = obstacles
    if speed is not None:
        overrides["obstacle_speed"] = speed
    scen = make_scenario(scenario, **overrides)          # validates the name and the overrides
    if onnx is not None and choice != "packed":
        raise ValueError(f"--choice {choice} needs --model: an exported ONNX policy flies the Packed Network's choice")
    pol, name, meta = load_policy(model, policy, scen, onnx=onnx)
    if choice != "packed":
        if getattr(pol, "algo", None) != "layered-rqn":
            raise ValueError(f"--choice {choice} needs a Layered-RQN model (got {name})")
        from uavnav.agents.layered_rqn import ACQUIRE, AVOID

        pol.force_choice = AVOID if choice == "avoid" else ACQUIRE
        name = f"{name}[{choice}]"
    t0 = time.perf_counter()
    eps = run_episodes(pol, scenario, mode=mode, episodes=episodes, seed=seed, num_envs=num_envs, **overrides)
    wall = time.perf_counter() - t0
    summary = summarize(eps)
    summary.update({
        "policy": name, "scenario": scenario, "mode": mode, "seed": seed, "choice": choice,
        "num_obstacles": scen.num_obstacles, "obstacle_speeds": list(scen.obstacle_speeds),
        "uses_ground_truth": bool(getattr(pol, "uses_ground_truth", False)),
        "wall_s": round(wall, 3), "episodes_per_s": round(len(eps) / wall, 2) if wall > 0 else None,
    })
    if model is not None:
        summary["model"] = str(model)
        summary["model_metadata"] = meta
    if onnx is not None:
        summary["onnx"] = str(onnx)
        summary["onnx_metadata"] = meta
    return summary, eps


def write_csv(path: str, episodes: list[dict]) -> None:
    """One row per episode (CSV_COLUMNS)."""
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        w.writerows(episode_rows(episodes))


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
    lines = [head, f"{'indicator':<20} {'value':>10}  95% CI"]
    lines += [f"{a:<20} {b:>10}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def handle(args: argparse.Namespace) -> int:
    summary, eps = evaluate(args.model, args.policy, args.scenario, mode=args.mode, obstacles=args.obstacles,
                            speed=args.speed, episodes=args.episodes, seed=args.seed, num_envs=args.num_envs,
                            choice=args.choice, onnx=args.onnx)
    if args.csv:
        write_csv(args.csv, eps)
        summary["csv"] = str(args.csv)
    if args.json:
        from uavnav.cli import print_json

        print_json(summary)
    else:
        print(format_table(summary))
        if args.csv:
            print(f"per-episode rows: {args.csv}")
    return 0
