"""Does fusing the other UAVs' shared echoes into the track planner's tracks (``track-shared``) beat ``track``, on the
same airspaces? The ladder of fusion variants on training seeds, the bound of exact tracks, and the one report on an
evaluation seed.

    .venv/bin/python research/probe_track_shared.py ladder [--scenario fast] [--uavs 4] [--airspaces 300]
    .venv/bin/python research/probe_track_shared.py ceiling [--airspaces 150]
    .venv/bin/python research/probe_track_shared.py collisions [--airspaces 60]
    .venv/bin/python research/probe_track_shared.py final [--scenario fast] [--eval-seed 7] [--airspaces 150]

``fast`` is flown at 40 m/frame with 12 obstacles (the docs' "fast at 40 m/frame"), ``mixed`` as it is. ``ladder``
flies airspaces seeded 0 .. N-1 (training seeds, below ``uavnav.eval.runner.EVAL_SEED_BASE``: the knobs were chosen
there), every variant on the same airspaces, and prints each variant's SR over the UAV-episodes and its difference
to ``track`` with a 95% interval paired by airspace (t over the airspaces' mean differences: the UAVs of one
airspace share its obstacles). ``ceiling`` flies track's heading choice on exact positions and velocities of the
obstacles within the UAV's own range (``own``), and also of those another UAV had within its range one frame ago
(``shared``): what perfect tracking of that information would give. ``collisions`` looks at ``track-shared``'s obstacle
collisions: how many frames before contact it tracked the obstacle, and whether another UAV could have echoed it a
frame before that. ``final`` flies ``track`` (no sharing) and
``track-shared`` (share_range inf) once on evaluation seed S (airspace k reset with ``eval_seed(S, k)``): SR with
Wilson 95% intervals over the UAV-episodes and the paired difference. ``--json`` prints one JSON object last.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

FAST = {"obstacle_speed": 40.0, "num_obstacles": 12}


class RaysUnknown:
    """``track-shared`` told nothing of the senders' rays (``axis`` 0: each echo's noise the sector's spread in every
    direction, the point not moved to the disc's centre)."""

    def __init__(self, planner: Any) -> None:
        self.p = planner
        self.name, self.uses_ground_truth, self.uses_shared, self.accepts_active = "rays-unknown", False, True, True

    def initial_state(self, n: int) -> Any:
        return self.p.initial_state(n)

    def reset_state(self, state: Any, mask: np.ndarray) -> Any:
        return self.p.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None, active=None, shared=None):
        if shared is not None:
            shared = {"points": shared.points, "spread": shared.spread, "valid": shared.valid,
                      "axis": np.zeros_like(shared.points)}
        return self.p.act(obs, state, explore, world, active=active, shared=shared)


LADDER: list[tuple[str, str, dict]] = [
    ("track (no sharing)", "track", {}),
    ("track-shared, tracks kept to the own range + 27 m", "track-shared", {"share_keep": 0.0}),
    ("track-shared, share_keep 250", "track-shared", {"share_keep": 250.0}),
    ("track-shared (defaults: share_keep 400, share_std 1)", "track-shared", {}),
    ("track-shared, share_keep 600", "track-shared", {"share_keep": 600.0}),
    ("track-shared, rays unknown (isotropic echoes)", "rays-unknown", {}),
    ("track-shared, share_std 0.5", "track-shared", {"share_std": 0.5}),
    ("track-shared, share_std 2", "track-shared", {"share_std": 2.0}),
    ("track-shared, birth_vel_std 30", "track-shared", {"birth_vel_std": 30.0}),
    ("track-shared, gate 25", "track-shared", {"gate": 25.0}),
    ("track-shared, max_misses 2", "track-shared", {"max_misses": 2}),
    ("track-shared, max_misses 3", "track-shared", {"max_misses": 3}),
    ("track-shared, horizon 6", "track-shared", {"horizon": 6}),
    ("track, horizon 6", "track", {"horizon": 6}),
    ("track, max_misses 3", "track", {"max_misses": 3}),
]
"""(label, planner, settings) of the ladder: the fusion's knobs one at a time against the defaults, and two of
track's own knobs on both planners."""


def _policy(kind: str, scenario: str, settings: dict) -> Any:
    from uavnav.planners import make_planner

    if kind == "rays-unknown":
        return RaysUnknown(make_planner("track-shared", scenario, **settings))
    return make_planner(kind, scenario, **settings)


def _fly(kind: str, settings: dict, args: argparse.Namespace, key: str = "success", **where: Any) -> Any:
    """Success (airspaces, UAVs) of one variant; ``key`` "all": the UAV-episode dicts."""
    from uavnav.eval.swarm import run_swarm_episodes

    share = None if kind == "track" else math.inf
    eps = run_swarm_episodes(_policy(kind, args.scenario, settings), args.scenario, args.uavs, share_range=share,
                             **where, **(FAST if args.scenario == "fast" else {}))
    if key == "all":
        return eps
    return np.array([e[key] for e in eps], dtype=np.float64).reshape(-1, args.uavs)


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(mean of b - a over the UAV-episodes, its 95% half-width paired by airspace: t over airspace means)."""
    from uavnav.eval.stats import t_quantile95

    d = (b - a).mean(1)
    return float(d.mean()), float(t_quantile95(len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d)))


def ladder(args: argparse.Namespace) -> dict:
    """The variants of :data:`LADDER` (``--only``: those rows, in that order; the differences are to the first) on
    airspaces seeded ``--first-seed`` .. + N-1."""
    seeds = list(range(args.first_seed, args.first_seed + args.airspaces))
    picked = [LADDER[int(i)] for i in args.only.split(",")] if args.only else LADDER
    rows, base = [], None
    for label, kind, settings in picked:
        t0 = time.perf_counter()
        ok = _fly(kind, settings, args, seeds=seeds)
        base = ok if base is None else base
        diff, half = _paired(base, ok)
        rows.append({"variant": label, "planner": kind, "settings": settings, "success_rate": float(ok.mean()),
                     "diff_vs_first": diff, "diff_ci95": half})
        print(f"{label:<55} SR {ok.mean():.3f}  vs the first {diff:+.3f} +- {half:.3f}  "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return {"scenario": args.scenario, "uavs": args.uavs, "airspaces": args.airspaces, "first_seed": args.first_seed,
            "ladder": rows}


def final(args: argparse.Namespace) -> dict:
    """``track`` and ``track-shared`` once on evaluation seed ``--eval-seed``."""
    from uavnav.eval.stats import wilson_interval

    out: dict[str, Any] = {"scenario": args.scenario, "uavs": args.uavs, "airspaces": args.airspaces,
                           "eval_seed": args.eval_seed}
    runs = {}
    for kind in ("track", "track-shared"):
        eps = _fly(kind, {}, args, "all", seed=args.eval_seed, episodes=args.airspaces)
        ok = np.array([e["success"] for e in eps], dtype=np.float64).reshape(-1, args.uavs)
        runs[kind] = ok
        lo, hi = wilson_interval(int(ok.sum()), ok.size)
        coll, uav = (float(np.mean([e[k] for e in eps])) for k in ("collisions", "uav_collisions"))
        out[kind] = {"uav_episodes": int(ok.size), "success_rate": float(ok.mean()), "success_rate_ci": [lo, hi],
                     "collisions_mean": coll, "uav_collisions_mean": uav}
        print(f"{kind:<13} SR {ok.mean():.3f} [{lo:.3f}, {hi:.3f}] over {ok.size} UAV-episodes; collisions per "
              f"UAV-episode {coll:.3f} with obstacles, {uav:.3f} with UAVs", flush=True)
    diff, half = _paired(runs["track"], runs["track-shared"])
    out["diff"], out["diff_ci95"] = diff, half
    print(f"track-shared - track: {diff:+.3f} +- {half:.3f} (95%, paired by airspace)")
    return out


def _truth_rows(w: Any, state: dict, prev: tuple, shared: bool) -> np.ndarray:
    """Track rows (E * N, O + N, 21) of exact tracks in each UAV's tracker frame: the obstacles within 101 m of it now
    (or, ``shared``, of another UAV one frame ago) and the other UAVs within 103 m, at rest covariance 0."""
    e, n, o = w.e, w.n, w.m
    uav, opos, ovel = w.uav_pos_en2, w.obs_pos_em2, w.obs_vel_em2
    near = np.hypot(*(opos[:, None] - uav[:, :, None]).transpose(3, 0, 1, 2)) < 101.0                # (E, N, O)
    if shared:
        was = (np.hypot(*((opos - ovel)[:, None] - prev[0][:, :, None]).transpose(3, 0, 1, 2)) < 101.0) & prev[1][
            :, :, None]
        near |= np.stack([np.delete(was, u, axis=1).any(1) for u in range(n)], 1)
    shift = state["trk_pos"].reshape(e, n, 2) - uav                        # tracker frame = truth + shift
    rows = np.zeros((e, n, o + n, 21))
    rows[..., :o, 0:2] = opos[:, None] + shift[:, :, None]
    rows[..., :o, 2:4] = ovel[:, None]
    rows[..., :o, 20] = near
    peer = (np.hypot(*(uav[:, None] - uav[:, :, None]).transpose(3, 0, 1, 2)) < 103.0) & ~np.eye(n, dtype=bool)
    rows[..., o:, 0:2] = uav[:, None] + shift[:, :, None]
    rows[..., o:, 2:4] = (uav - prev[0])[:, None]
    rows[..., o:, 20] = peer & w.active_en[:, None, :]
    rows = rows.reshape(e * n, o + n, 21)
    order = np.argsort(-rows[..., 20], axis=1, kind="stable")                # used slots first
    return np.take_along_axis(rows, order[..., None], 1)


def _fly_ceiling(seeds: list[int], uavs: int, shared: bool) -> float:
    """SR of track's heading choice on :func:`_truth_rows` (the walls from the UAV's own tracker)."""
    import torch

    from uavnav.planners import make_planner
    from uavnav.planners.track import pick_heading
    from uavnav.planners.track_graph import TrackFrontEnd
    from uavnav.sim.scenarios import make_scenario
    from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS
    from uavnav.swarm.core import SwarmAirspace

    pol = make_planner("track", "fast")
    fe, front = TrackFrontEnd(pol, 16, 64), pol.tracker(16)
    swarm = SwarmAirspace(make_scenario("fast", **FAST), len(seeds), uavs, "validation")
    swarm.seed(seeds)
    obs, w = swarm.reset(np.arange(len(seeds))), swarm.world
    rows = len(seeds) * uavs
    state = pol.initial_state(rows)
    prev = (w.uav_pos_en2.copy(), w.active_en.copy())
    while w.active_en.any():
        x = obs.reshape(rows, -1)
        clear, mid = front.observe(x, state)
        with torch.no_grad():
            exact = fe._clearance(torch.from_numpy(state["trk_pos"]),
                                  torch.from_numpy(_truth_rows(w, state, prev, shared))).numpy()
        off = pol.target.target_offset(x, state["offset"])
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS
        a = np.where(w.active_en.reshape(-1), pick_heading(np.where(clear == -1e9, -1e9, exact), want,
                                                           state["last"]), 0)
        state = {**state, **front.predict(mid, a), "last": a, "offset": off - pol.uav_speed * UNIT_HEADINGS[a]}
        prev = (w.uav_pos_en2.copy(), w.active_en.copy())
        obs = swarm.step(a.reshape(len(seeds), uavs))[0]
    return float(np.mean(swarm.episode_metrics()["success"]))


def ceiling(args: argparse.Namespace) -> dict:
    """The exact-tracks bound (``fast`` at 40 m/frame) on airspaces seeded 0 .. N-1."""
    seeds = list(range(args.airspaces))
    out = {"scenario": "fast", "uavs": args.uavs, "airspaces": args.airspaces}
    for key, shared in (("own", False), ("shared", True)):
        out[key] = _fly_ceiling(seeds, args.uavs, shared)
        print(f"exact tracks, {key:<6} SR {out[key]:.3f}", flush=True)
    return out


def _near(a: np.ndarray, b: np.ndarray, d: float) -> np.ndarray:
    """Whether the points ``a`` (..., 2) lie within ``d`` of ``b`` (..., 2)."""
    return np.hypot(*np.moveaxis(a - b, -1, 0)) < d


def collisions(args: argparse.Namespace) -> dict:
    """For every obstacle collision of ``track-shared`` (airspaces seeded 0 .. N-1): the frames before contact its
    track of the obstacle (a track within 15 m at acting time) goes back, and whether, in the frame before that track
    began, another flying UAV had the obstacle within 100 m (so an echo of it was possible a frame earlier)."""
    from uavnav.planners import make_planner
    from uavnav.sim.scenarios import make_scenario
    from uavnav.swarm.core import SwarmAirspace
    from uavnav.swarm.sharing import SharedEchoes, no_echoes

    seeds, n = list(range(args.airspaces)), args.uavs
    pol = make_planner("track-shared", "fast")
    swarm = SwarmAirspace(make_scenario("fast", **FAST), len(seeds), n, "validation", share_range=math.inf)
    swarm.seed(seeds)
    obs, w = swarm.reset(np.arange(len(seeds))), swarm.world
    rows = len(seeds) * n
    start, state = w.uav_pos_en2.reshape(rows, 2).copy(), pol.initial_state(rows)
    shared, hist, back, other = no_echoes(len(seeds), n, 16).flat(), [], [], 0
    while w.active_en.any():
        active = w.active_en.reshape(-1).copy()
        _, mid = pol.tracker(16).observe(obs.reshape(rows, -1), state, shared=shared)
        a, state = pol.act(obs.reshape(rows, -1), state, active=active, shared=shared)
        hist.append((mid.rows[:, :, :2] + start[:, None], mid.rows[:, :, 20] > 0.5, w.obs_pos_em2.copy(),
                     w.uav_pos_en2.copy(), w.active_en.copy()))
        obs, _, _, _, info = swarm.step(a.reshape(len(seeds), n))
        shared = SharedEchoes(info["shared_points"], info["shared_spread"], info["shared_valid"]).flat()
        for r in np.flatnonzero((info["collisions_in_frame"].reshape(-1) > 0) & active):
            i, u = divmod(int(r), n)
            j = int(np.argmin(np.hypot(*(w.obs_pos_em2[i] - w.uav_pos_en2[i, u]).T)))
            k = 0
            while k < len(hist) and (_near(hist[-1 - k][0][r], hist[-1 - k][2][i, j], 15.0) & hist[-1 - k][1][r]).any():
                k += 1
            if k < len(hist):
                _, _, opos, upos, up = hist[-1 - k]
                other += int((_near(upos[i], opos[i, j], 100.0) & up[i] & (np.arange(n) != u)).any())
            back.append(k)
    out = {"collisions": len(back), "frames_tracked_before_contact": np.bincount(back, minlength=6).tolist(),
           "another_uav_within_100m_the_frame_before": other}
    print(out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("ladder", "ceiling", "final", "collisions"))
    ap.add_argument("--scenario", default="fast", choices=("fast", "mixed"))
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--airspaces", type=int, default=None, help="default: 300 (ladder), 150 (ceiling, final)")
    ap.add_argument("--eval-seed", type=int, default=7)
    ap.add_argument("--first-seed", type=int, default=0, help="ladder: the first training airspace's seed")
    ap.add_argument("--only", default="", help="ladder: rows of LADDER by index, comma-separated (the first: the base)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.airspaces is None:
        args.airspaces = {"ladder": 300, "collisions": 60}.get(args.what, 150)
    out = {"ladder": ladder, "ceiling": ceiling, "final": final, "collisions": collisions}[args.what](args)
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
