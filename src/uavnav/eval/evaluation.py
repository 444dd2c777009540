"""One evaluation of a model, a planner or an ONNX file: the paper's indicators (what ``uavnav evaluate`` prints).

:func:`evaluate` returns the summary and the per-episode dicts; :func:`write_csv` writes the episodes one row
each; :func:`periodic_evaluation` is the ``evaluate(agent)`` callback of training runs (``--eval-every``).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavnav.eval.metrics import CSV_COLUMNS, episode_rows, summarize
from uavnav.eval.policy import load_policy
from uavnav.eval.runner import run_episodes
from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm
from uavnav.sim.scenarios import MODES, make_scenario

CHOICES = ("packed", "avoid", "acquire")
"""Layered-RQN models: who chooses the heading (the Packed Network, or always one sub-network)."""


def evaluate(model: str | None, policy: str | None, scenario: str, mode: str = "validation",
             num_obstacles: int | None = None, obstacle_speed: float | None = None, episodes: int = 150,
             seed: int = 0, num_envs: int | None = None, choice: str = "packed", onnx: str | None = None,
             uavs: int | None = None, share_range: float | None = None, fuse_echoes: bool = False,
             **overrides: Any) -> tuple[dict[str, Any], list[dict]]:
    """(summary, per-episode dicts) of one evaluation; the summary is what `uavnav evaluate --json` prints.

    Exactly one of ``model`` (directory), ``policy`` (planner name) and ``onnx`` (file). ``num_obstacles``,
    ``obstacle_speed`` (None: the scenario's) and ``overrides`` (any other scenario field) override the scenario.
    ``choice`` (Layered-RQN models only): "packed" flies the agent's own choice (the Packed Network's, or with
    ``fusion = "verdict"`` the verdict's), "avoid" or "acquire" always that sub-network's heading.
    ``uavs``: fly airspaces of that many UAVs (:func:`uavnav.eval.swarm.run_swarm_episodes`, ``episodes``
    airspaces, one result per UAV-episode; the summary adds ``uavs``, ``share_range``, ``uav_collisions_total``
    and ``uav_collisions_mean``); ``share_range`` (metres or inf, with ``uavs`` only) shares the UAVs' echoes;
    ``fuse_echoes``: a model's ``track`` front end fuses them, trained with them or not (``Agent.fuse_shared``).
    """
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} is not allowed; choose one of {', '.join(MODES)}")
    if choice not in CHOICES:
        raise ValueError(f"--choice {choice!r} is not allowed; choose one of {', '.join(CHOICES)}")
    overrides = scenario_overrides(num_obstacles, obstacle_speed, **overrides)
    scen = make_scenario(scenario, **overrides)          # validates the name and the overrides
    if onnx is not None and choice != "packed":
        raise ValueError(f"--choice {choice} needs --model: an exported ONNX policy flies its own choice (the Packed "
                         "Network's, or with fusion = verdict the verdict's)")
    pol, name, meta = load_policy(model, policy, scen, onnx=onnx)
    if choice != "packed":
        if getattr(pol, "algo", None) != "layered-rqn":
            raise ValueError(f"--choice {choice} needs a Layered-RQN model (got {name})")
        from uavnav.agents.layered_rqn import ACQUIRE, AVOID

        pol.force_choice = AVOID if choice == "avoid" else ACQUIRE
        name = f"{name}[{choice}]"
    _fuse_echoes(pol, name, share_range, fuse_echoes)
    t0 = time.perf_counter()
    if uavs is None:
        if share_range is not None:
            raise ValueError("--share-range needs --uavs N: echoes are shared among the UAVs of one airspace")
        eps = run_episodes(pol, scenario, mode=mode, episodes=episodes, seed=seed, num_envs=num_envs, **overrides)
        summary = summarize(eps)
    else:
        eps = run_swarm_episodes(pol, scenario, uavs, share_range=share_range, mode=mode, episodes=episodes,
                                 seed=seed, num_envs=num_envs, **overrides)
        summary = summarize_swarm(eps, uavs, share_range)
    wall = time.perf_counter() - t0
    summary.update({
        "policy": name, "scenario": scenario, "mode": mode, "seed": seed, "choice": choice,
        "num_obstacles": scen.num_obstacles, "obstacle_speeds": list(scen.obstacle_speeds),
        "uses_ground_truth": bool(getattr(pol, "uses_ground_truth", False)),
        "uses_shared": bool(getattr(pol, "uses_shared", False)) and share_range is not None,
        "wall_s": round(wall, 3), "episodes_per_s": round(len(eps) / wall, 2) if wall > 0 else None,
    })
    if model is not None:
        summary["model"] = str(model)
        summary["model_metadata"] = meta
    if onnx is not None:
        summary["onnx"] = str(onnx)
        summary["onnx_metadata"] = meta
    return summary, eps


def _fuse_echoes(pol: Any, name: str, share_range: float | None, fuse: bool) -> None:
    """With ``fuse`` (``--fuse-echoes``): the model's front end takes the shared echoes (a ValueError naming what is
    missing)."""
    if not fuse:
        return
    if share_range is None:
        raise ValueError("--fuse-echoes needs --uavs N and --share-range R: the echoes the front end is to fuse")
    if not hasattr(pol, "fuse_shared") or not getattr(getattr(pol, "config", None), "tracker_input", False):
        raise ValueError(f"--fuse-echoes needs a model with the track front end (tracker_input = true), got {name}; "
                         "the planner track-shared fuses echoes itself")
    pol.fuse_shared = True


def scenario_overrides(num_obstacles: int | None = None, obstacle_speed: float | None = None,
                       **overrides: Any) -> dict[str, Any]:
    """The scenario overrides of an evaluation or an episode: ``overrides`` with ``num_obstacles`` and
    ``obstacle_speed`` added where they are not None (make_scenario validates them all)."""
    out = dict(overrides)
    if num_obstacles is not None:
        out["num_obstacles"] = num_obstacles
    if obstacle_speed is not None:
        out["obstacle_speed"] = obstacle_speed
    return out


def write_csv(path: str | Path, episodes: list[dict]) -> None:
    """One row per episode (CSV_COLUMNS)."""
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    rows = episode_rows(episodes)
    with p.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else list(CSV_COLUMNS))
        w.writeheader()
        w.writerows(rows)


def periodic_evaluation(scenario: str, episodes: int, seed: int) -> Callable[[Any], dict]:
    """An ``evaluate(agent)`` for ``uavnav.agents.train.run``: SR, collisions and timeouts on validation
    episodes of ``scenario``."""

    def evaluate(agent: Any) -> dict:
        res = run_episodes(agent, scenario, "validation", episodes, seed)
        return {"success_rate": round(sum(r["success"] for r in res) / len(res), 4),
                "collisions_mean": round(sum(r["collisions"] for r in res) / len(res), 4),
                "timeouts": int(sum(r["timeout"] for r in res))}

    return evaluate
