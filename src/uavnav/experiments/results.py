"""What the reports read: training runs' CSV files, evaluation results grouped and pooled, the methods' order.

A report's methods are our algorithms (and their variants), the peers and the planners; they are listed in
:data:`ORDER`, and a planner is told from a learned method by :data:`uavnav.planners.PLANNER_CLASSES`.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents import registry
from uavnav.eval.stats import bootstrap_mean_ci, wilson_interval
from uavnav.planners import PLANNER_CLASSES

ORDER = (*(f"{algo}{variant}" for algo in reversed(registry.ALGOS) for variant in ("", "-paper", "-plain")),
         *registry.PEER_ALGOS, "oracle", "vo", "track", "apf", "greedy")
"""The order of the methods in every table and legend: ours (Layered-RQN first) with their variants, the peers,
the planners (others after them, by name)."""


def order(names) -> list[str]:
    """The distinct ``names`` in :data:`ORDER`."""
    return sorted(set(names), key=lambda n: (ORDER.index(n) if n in ORDER else 99, n))


def is_planner(name: str) -> bool:
    """Is the method ``name`` a planner (else a trained model)?"""
    return name in PLANNER_CLASSES


def uses_ground_truth(name: str) -> bool:
    """Does the method ``name`` read the simulator's ground truth (a planner whose class says so)?"""
    return is_planner(name) and bool(PLANNER_CLASSES[name].uses_ground_truth)


def showcase(names) -> str:
    """The method whose episodes a report re-flies: the first learned one, else the first planner on the
    sensors only, else the first."""
    ranked = order(names)
    return next((m for m in ranked if not is_planner(m)),
                next((m for m in ranked if not uses_ground_truth(m)), ranked[0]))


def first_seed(results: list[dict]) -> dict:
    """The result of the lowest training seed (a planner's only result)."""
    return sorted(results, key=lambda r: r["job"].get("train_seed") or 0)[0]


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    """A training run's metrics.csv as a list of float rows."""
    p = Path(run_dir) / "metrics.csv"
    if not p.is_file():
        raise ValueError(f"{p} does not exist (training did not finish?)")
    return _rows(p)


def read_evals(run_dir: str | Path) -> list[dict[str, float]]:
    """A training run's evals.csv (periodic evaluations during training) as float rows; [] if it has none."""
    p = Path(run_dir) / "evals.csv"
    return _rows(p) if p.is_file() else []


def _rows(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def first_reaching(rows: list[dict[str, float]], sr: float) -> dict[str, float] | None:
    """The first periodic evaluation with SR >= ``sr`` (its ``train_wall_time`` excludes evaluations); None if none."""
    return next((r for r in rows if r["success_rate"] >= sr), None)


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (shorter windows at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def convergence_episode(returns: np.ndarray, window: int) -> int:
    """First episode whose smoothed return reaches 95% of the way from the start to the final plateau."""
    s = smooth(returns, window)
    n = len(s)
    final = s[-max(1, n // 10):].mean()
    start = s[: max(1, window)].mean()
    level = start + 0.95 * (final - start)
    hit = np.flatnonzero(s >= level) if final >= start else np.flatnonzero(s <= level)
    return int(hit[0]) + 1 if hit.size else n


def curves(train: list[tuple[dict, dict]]) -> dict[str, list[dict]]:
    """{algorithm: [{"seed", "rows" (its metrics.csv)} per training run]}."""
    by: dict[str, list[dict]] = defaultdict(list)
    for job, _ in train:
        rows = read_metrics(job["dir"])
        by[job["algo"]].append({"seed": job["seed"], "rows": rows})
    return by


def group_evals(evals) -> dict[tuple, dict[str, list[dict]]]:
    """{setting: {method: [result per training seed (or one for planners)]}}."""
    out: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for job, res in evals:
        key = tuple(sorted(job["overrides"].items()))
        out[key][job["algo"]].append(res)
    return out


def pooled(results: list[dict]) -> dict[str, Any]:
    """Indicators over all episodes of all seeds, with the per-seed spread of SR."""
    eps = [e for r in results for e in r["episodes"]]
    n = len(eps)
    succ = sum(bool(e["success"]) for e in eps)
    coll = np.array([e["collisions"] for e in eps], dtype=float)
    mut = np.array([e["mutations"] for e in eps], dtype=float)
    pl = np.array([e["path_length"] for e in eps if e["success"]], dtype=float)
    sr_seeds = [r["summary"]["success_rate"] for r in results]
    return {"episodes": n, "seeds": len(results), "success_rate": succ / n,
            "success_rate_ci": wilson_interval(succ, n),
            "collisions_total": int(coll.sum()), "collisions_mean": float(coll.mean()),
            "collisions_mean_ci": bootstrap_mean_ci(coll), "mutations_mean": float(mut.mean()),
            "path_length_mean": float(pl.mean()) if pl.size else float("nan"),
            "timeouts": int(sum(bool(e["timeout"]) for e in eps)),
            "sr_seed_min": min(sr_seeds), "sr_seed_max": max(sr_seeds)}


def sweeps(groups: dict[tuple, dict[str, list[dict]]]) -> tuple[dict[str, list], dict[str, list]]:
    """Fig. 8's two sweeps: ({method: [(obstacle speed, pooled)]}, {method: [(obstacles, pooled)]})."""
    speed_pts: dict[str, list] = defaultdict(list)
    dens_pts: dict[str, list] = defaultdict(list)
    for setting, methods in groups.items():
        s = dict(setting)
        for m, rs in methods.items():
            r = pooled(rs)
            if "obstacle_speed" in s and "num_obstacles" not in s:
                speed_pts[m].append((s["obstacle_speed"], r))
            elif "num_obstacles" in s:
                dens_pts[m].append((s["num_obstacles"], r))
    return speed_pts, dens_pts
