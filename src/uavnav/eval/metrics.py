"""The paper's indicators over a set of evaluation episodes (Section 4), with 95% intervals.

- CN: collisions, in total (``collisions_total``) and per episode (``collisions_mean``).
- MN: mutations (heading changes above 45 degrees) per episode (``mutations_mean``).
- PL: path length in metres, mean over the *successful* episodes only (``path_length_mean``;
  the paper: "in those successful navigation tasks"); None when no episode succeeded.
  ``path_length_all_mean`` is the mean over every episode.
- SR: share of episodes that reached the target with zero collisions (``success_rate``).
- UAV collisions (swarm episodes, :mod:`uavnav.eval.swarm`: one episode per UAV): ``uav_collisions_total`` and
  ``uav_collisions_mean`` (with ``uav_collisions_mean_ci``), present when the episodes carry ``uav_collisions``.
- ``timeouts``: episodes truncated at the frame limit; ``out_of_bounds``: episodes that ended on
  the boundary; ``reached_rate``: share that reached the target (collisions or not).
Intervals (``*_ci``, [low, high]): Wilson score for the rates, seeded percentile bootstrap for
the means (see :mod:`uavnav.eval.stats`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from uavnav.eval.stats import bootstrap_mean_ci, wilson_interval

SUMMARY_KEYS = ("episodes", "success_rate", "collisions_total", "collisions_mean", "mutations_mean",
                "path_length_mean", "timeouts")
CSV_COLUMNS = ("episode", "seed", "success", "reached", "collisions", "mutations", "path_length", "frames",
               "timeout", "out_of_bounds")


def _none_if_nan(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else x


def _ci(pair: tuple[float, float]) -> list[float | None]:
    return [_none_if_nan(float(pair[0])), _none_if_nan(float(pair[1]))]


def summarize(episodes: Sequence[dict], bootstrap_seed: int = 0, resamples: int = 2000) -> dict[str, Any]:
    """The indicators (JSON-able; NaN becomes None) of the per-episode dicts of ``run_episodes``."""
    n = len(episodes)
    if n == 0:
        raise ValueError("summarize needs at least one episode")
    col = np.array([e["collisions"] for e in episodes], dtype=np.float64)
    mut = np.array([e["mutations"] for e in episodes], dtype=np.float64)
    pl = np.array([e["path_length"] for e in episodes], dtype=np.float64)
    ok = np.array([e["success"] for e in episodes], dtype=bool)
    reached = np.array([e["reached"] for e in episodes], dtype=bool)
    timeouts = int(sum(bool(e["timeout"]) for e in episodes))
    oob = int(sum(bool(e.get("out_of_bounds", False)) for e in episodes))
    frames = np.array([e["frames"] for e in episodes], dtype=np.float64)
    pl_ok = pl[ok]

    def boot(x: np.ndarray) -> list[float | None]:
        return _ci(bootstrap_mean_ci(x, resamples=resamples, seed=bootstrap_seed))

    by_speed: dict[str, int] = {}
    for e in episodes:
        for k, v in e.get("collisions_by_speed", {}).items():
            by_speed[k] = by_speed.get(k, 0) + int(v)
    out = {
        "episodes": n,
        "success_rate": float(ok.mean()),
        "success_rate_ci": _ci(wilson_interval(int(ok.sum()), n)),
        "successes": int(ok.sum()),
        "reached_rate": float(reached.mean()),
        "reached_rate_ci": _ci(wilson_interval(int(reached.sum()), n)),
        "collisions_total": int(col.sum()),
        "collisions_mean": float(col.mean()),
        "collisions_mean_ci": boot(col),
        "collision_free_rate": float((col == 0).mean()),
        "collisions_by_speed": dict(sorted(by_speed.items(), key=lambda kv: float(kv[0]))),
        "mutations_mean": float(mut.mean()),
        "mutations_mean_ci": boot(mut),
        "path_length_mean": _none_if_nan(float(pl_ok.mean())) if pl_ok.size else None,
        "path_length_mean_ci": boot(pl_ok),
        "path_length_all_mean": float(pl.mean()),
        "frames_mean": float(frames.mean()),
        "timeouts": timeouts,
        "timeout_rate_ci": _ci(wilson_interval(timeouts, n)),
        "out_of_bounds": oob,
    }
    if any("uav_collisions" in e for e in episodes):
        uc = np.array([e.get("uav_collisions", 0) for e in episodes], dtype=np.float64)
        out.update(uav_collisions_total=int(uc.sum()), uav_collisions_mean=float(uc.mean()),
                   uav_collisions_mean_ci=boot(uc))
    return out


SWARM_CSV_COLUMNS = ("uav", "uav_collisions")
"""The columns swarm episodes add after ``episode`` and ``collisions`` (one row per UAV-episode)."""


def episode_rows(episodes: Sequence[dict]) -> list[dict[str, Any]]:
    """The CSV rows (CSV_COLUMNS, and SWARM_CSV_COLUMNS for swarm episodes) of per-episode dicts."""
    cols = list(CSV_COLUMNS)
    if episodes and all(k in episodes[0] for k in SWARM_CSV_COLUMNS):
        cols.insert(cols.index("episode") + 1, "uav")
        cols.insert(cols.index("collisions") + 1, "uav_collisions")
    return [{k: e[k] for k in cols} for e in episodes]


def worst_failures(episodes: Sequence[dict], n: int) -> list[dict]:
    """The ``n`` worst of the episodes that did not succeed: most collisions first, then by episode index (what
    Table 3's failure gallery shows)."""
    bad = [e for e in episodes if not e["success"]]
    return sorted(bad, key=lambda e: (-e["collisions"], e["episode"]))[:n]
