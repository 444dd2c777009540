"""Probe: does `vo`'s reciprocal rule (take half the avoidance against a UAV flying vo) beat the whole avoidance?
(docs/swarm.md, "vo among UAVs")

Flies ``vo`` with ``reciprocal=True`` (the default: the velocity obstacle of another UAV has its apex at
(v_A + v_B) / 2) and ``reciprocal=False`` (apex at v_B, as against a drifting obstacle) on the same airspaces:
``mixed`` without obstacles (only the UAVs to avoid), ``mixed`` and ``fast`` at 40 m/frame, for each of ``--uavs``,
``--episodes`` airspaces of evaluation seed ``--seed``. Prints SR, obstacle and UAV collisions per UAV-episode.

    .venv/bin/python research/probe_vo_reciprocal.py --episodes 100 --seed 0 --json
"""

from __future__ import annotations

import argparse
import json
import time

from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm
from uavnav.planners import make_planner

SETTINGS = (("mixed, no obstacles", "mixed", {"num_obstacles": 0}), ("mixed", "mixed", {}),
            ("fast at 40 m/frame", "fast", {"obstacle_speed": 40.0}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="airspaces per cell (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    ap.add_argument("--uavs", type=int, nargs="+", default=[4, 8], help="UAVs per airspace (default 4 8)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = []
    for name, scenario, overrides in SETTINGS:
        for n in args.uavs:
            for reciprocal in (True, False):
                pol = make_planner("vo", scenario, reciprocal=reciprocal)
                s = summarize_swarm(run_swarm_episodes(pol, scenario, n, episodes=args.episodes, seed=args.seed,
                                                       **overrides), n)
                rows.append({"setting": name, "uavs": n, "reciprocal": reciprocal, "success_rate": s["success_rate"],
                             "collisions_mean": round(s["collisions_mean"], 4),
                             "uav_collisions_mean": round(s["uav_collisions_mean"], 4),
                             "uav_collisions_total": s["uav_collisions_total"]})
                if not args.json:
                    r = rows[-1]
                    print(f"{name:22s} N={n} reciprocal={str(reciprocal):5s} SR {r['success_rate']:.3f}  "
                          f"CN/ep {r['collisions_mean']:.3f}  UAV-CN/ep {r['uav_collisions_mean']:.3f}")
    if args.json:
        print(json.dumps({"episodes": args.episodes, "seed": args.seed, "rows": rows,
                          "wall_s": round(time.perf_counter() - t0, 1)}, sort_keys=True))


if __name__ == "__main__":
    main()
