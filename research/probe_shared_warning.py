"""Probe: would shared echoes warn a UAV of the obstacle that hits it, and how much earlier? (docs/swarm.md)

Every UAV of ``--uavs`` flies ``track`` alone (no sharing) on ``fast`` with every obstacle at ``--speed`` m/frame
(12 obstacles), validation mode, over ``--episodes`` airspaces (evaluation seeds of ``--seed``, as ``uavnav
evaluate``). For every collision event (UAV u with obstacle j in the step to frame f) it looks back over the
``--window`` frames before contact (frames f - window ... f - 1, the readings the UAVs had before the step that
hit) and asks:

- ``other_in_range``: was obstacle j within the sensor range (its surface within ``sensor_range`` of the centre) of
  another UAV still flying, in one of those frames?
- ``other_echo``: did another flying UAV's rangefinder echo it (obstacle j the nearest body in one of its sectors,
  so its reading is j's distance), in one of those frames? That echo is what sharing would send.
- ``lead``: for the collisions with such an echo, how many frames before the hit UAV's own first echo of j the
  first of the other UAVs' echoes in the window came. The hit UAV's own first echo is the first frame of its
  uninterrupted run of echoes of j that ends at frame f - 1 (looked back up to 100 frames), or frame f (the
  contact) when it did not echo j at f - 1. Positive: the others saw it first.

    .venv/bin/python research/probe_shared_warning.py --episodes 100 --seed 0 --json
"""

from __future__ import annotations

import argparse
import json
import time
from collections import deque

import numpy as np

from uavnav.eval.runner import eval_seed
from uavnav.planners import make_planner
from uavnav.sim import sensors
from uavnav.sim.scenarios import make_scenario
from uavnav.sim.world import segment_closest_approach
from uavnav.swarm.core import SwarmAirspace

LOOK_BACK = 100
"""Frames of echo history kept (the hit UAV's own run of echoes is looked back this far)."""


def echoes_of(world, readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(echoed (E, N, M), in_range (E, N, M)): did UAV u's reading of some sector come from obstacle j, and is j's
    surface within the sensor range of u (UAVs that are not flying: False)."""
    s = world.scenario
    e, n, m, k = world.e, world.n, world.m, s.num_sectors
    viewer = np.broadcast_to(world.uav_pos_en2[:, :, None, :], (e, n, m, 2)).reshape(-1, 2)
    body = np.broadcast_to(world.obs_pos_em2[:, None, :, :], (e, n, m, 2)).reshape(-1, 1, 2)
    radius = np.tile(np.asarray(world.obstacle_radius_m, dtype=np.float64), e * n)
    d = _alone(viewer, body[:, 0], radius, k).reshape(e, n, m, k)
    dist = readings.astype(np.float64) * s.sensor_range
    echoed = ((d <= dist[:, :, None, :] + 1e-3) & (dist[:, :, None, :] < s.sensor_range)).any(axis=-1)
    gap = world.obs_pos_em2[:, None, :, :] - world.uav_pos_en2[:, :, None, :]
    in_range = np.hypot(gap[..., 0], gap[..., 1]) - world.obstacle_radius_m <= s.sensor_range
    flying = world.active_en[..., None]
    return echoed & flying, in_range & flying


def _alone(viewer: np.ndarray, centre: np.ndarray, radius: np.ndarray, k: int) -> np.ndarray:
    """(R, S): each viewer's per-sector distance to its one disc (centre, radius) alone."""
    out = np.empty((len(viewer), k))
    for r in np.unique(radius):
        rows = np.flatnonzero(radius == r)
        out[rows] = sensors.obstacle_distances(viewer[rows], centre[rows][:, None, :], np.array([r]), k)
    return out


def hits_of(world, p0: np.ndarray, q0: np.ndarray, acted: np.ndarray) -> np.ndarray:
    """(E, N, M) bool: the obstacle collision events of the last step (the world's swept rule)."""
    d0 = p0[:, :, None, :] - q0[:, None, :, :]
    dv = (world.uav_pos_en2 - p0)[:, :, None, :] - (world.obs_pos_em2 - q0)[:, None, :, :]
    reach = world.scenario.uav_radius + world.obstacle_radius_m
    before = np.hypot(d0[..., 0], d0[..., 1]) <= reach
    return (segment_closest_approach(d0, dv) <= reach) & ~before & acted[..., None]


def judge(hist: deque, i: int, u: int, j: int, window: int) -> dict:
    """One collision of UAV u with obstacle j (``hist``: (echoed, in_range) of the frames before it, the last
    being frame f - 1)."""
    frames = list(hist)
    f = len(frames)                                     # frame index of the contact in this list
    others = [v for v in range(frames[-1][0].shape[1]) if v != u]
    first_other, in_range = None, False
    for t in range(max(0, f - window), f):
        echoed, rng = frames[t]
        in_range |= bool(rng[i, others, j].any())
        if first_other is None and echoed[i, others, j].any():
            first_other = t
    own = f
    while own > 0 and frames[own - 1][0][i, u, j]:
        own -= 1
    return {"other_in_range": in_range, "other_echo": first_other is not None,
            "lead": None if first_other is None else own - first_other, "own_echoed": own < f}


def fly(args: argparse.Namespace) -> list[dict]:
    """Every collision event's record over the airspaces flown."""
    sc = make_scenario("fast", obstacle_speed=args.speed, num_obstacles=args.obstacles)
    swarm = SwarmAirspace(sc, args.episodes, args.uavs, "validation")
    swarm.seed([eval_seed(args.seed, k) for k in range(args.episodes)])
    obs = swarm.reset(np.arange(args.episodes))
    w, rows = swarm.world, args.episodes * args.uavs
    policy = make_planner("track", sc)
    state = policy.initial_state(rows)
    hist: deque = deque([echoes_of(w, obs[..., :sc.num_sectors])], maxlen=LOOK_BACK)
    out = []
    while w.active_en.any():
        a, state = policy.act(obs.reshape(rows, -1), state, active=w.active_en.reshape(-1))
        p0, q0 = w.uav_pos_en2.copy(), w.obs_pos_em2.copy()
        obs, _, _, _, info = swarm.step(np.asarray(a).reshape(args.episodes, args.uavs))
        hits = hits_of(w, p0, q0, info["acted"])
        assert (hits.sum(axis=2) == info["collisions_in_frame"]).all()
        for i, u, j in zip(*np.nonzero(hits)):
            out.append({"airspace": int(i), "uav": int(u), "obstacle": int(j), "frame": int(w.frame_e[i]),
                        **judge(hist, i, u, j, args.window)})
        left = w.active_en.copy()
        w.active_en = info["acted"]              # the UAVs that flew this frame sensed it
        hist.append(echoes_of(w, obs[..., :sc.num_sectors]))
        w.active_en = left
    return out


def summary(events: list[dict], args: argparse.Namespace, wall: float) -> dict:
    """The shares and the lead's statistics."""
    n = len(events)
    leads = np.array([e["lead"] for e in events if e["lead"] is not None], dtype=float)
    share = (lambda key: round(sum(e[key] for e in events) / n, 3)) if n else (lambda key: None)
    return {"airspaces": args.episodes, "uavs": args.uavs, "speed": args.speed, "obstacles": args.obstacles,
            "seed": args.seed, "window": args.window, "collisions": n,
            "other_in_range": share("other_in_range"), "other_echo": share("other_echo"),
            "own_echoed": share("own_echoed"),
            "lead_median": float(np.median(leads)) if leads.size else None,
            "lead_mean": round(float(leads.mean()), 2) if leads.size else None,
            "lead_positive": round(float((leads > 0).mean()), 3) if leads.size else None,
            "wall_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="airspaces flown (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    ap.add_argument("--uavs", type=int, default=4, help="UAVs per airspace (default 4)")
    ap.add_argument("--speed", type=float, default=40.0, help="obstacle speed, m/frame (default 40)")
    ap.add_argument("--obstacles", type=int, default=12, help="obstacles (default 12)")
    ap.add_argument("--window", type=int, default=10, help="frames looked back before contact (default 10)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = summary(fly(args), args, time.perf_counter() - t0)
    if args.json:
        print(json.dumps(res, sort_keys=True))
    else:
        for k, v in res.items():
            print(f"{k:16s} {v}")


if __name__ == "__main__":
    main()
