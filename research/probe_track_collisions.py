"""Why does ``track`` still collide? Every collision event classified against the simulator's truth (eval only).

Flies ``track`` (its defaults, or ``key=value`` settings) on the Table 3 protocol and, every frame, also asks the
simulator which headings are truly safe to hold for 3 frames (``heading_clear``; clairvoyant, for diagnosis
only). For each collision event (UAV, obstacle j, frame t) it reports:

- ``lead``: frames the obstacle had been within the sensor's range (<= 100 m + its radius) before the hit;
- ``no_escape_at_sight``: at the first frame it was in range, no heading was truly safe for 3 frames;
- ``escapable_missed``: at some frame from first sight to the hit, a truly safe heading existed but ``track``
  flew a truly unsafe one that it judged clear (a perception error);
- ``boxed``: at some such frame ``track`` judged no heading clear.

    python research/probe_track_collisions.py --seed 5 --episodes 300 [margin=2.0 ...]
"""

from __future__ import annotations

import argparse
import ast
import collections
import json

import numpy as np

from uavnav.eval.runner import run_episodes
from uavnav.planners import make_planner
from uavnav.planners.tracker import take
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.sensors import num_sectors_of


class Logged:
    """``track`` with a per-frame log (one episode per env) of its clearances, its heading and the truth."""

    name = "track-logged"
    uses_ground_truth = True
    accepts_active = True

    def __init__(self, planner) -> None:
        self.p, self.log = planner, collections.defaultdict(list)

    def initial_state(self, n):
        return self.p.initial_state(n)

    def reset_state(self, state, mask):
        return self.p.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None, active=None):
        for i, frames in self.log.items():          # the previous step's collision events, per obstacle
            if frames and frames[-1]["hit"] is None:
                frames[-1]["hit"] = world.last_hit_nm[i].copy()
        truth = heading_clear(world, 3)
        rows = np.arange(len(obs)) if active is None else np.flatnonzero(np.asarray(active, dtype=bool)[:len(obs)])
        # the clearances act's tracker computes from this frame before it picks (observe leaves the state as it was)
        clear = (self.p.tracker(num_sectors_of(obs)).observe(obs[rows], take(state, rows))[0] if len(rows)
                 else np.zeros((0, 16)))
        a, state = self.p.act(obs, state, explore, world=None, active=active)
        for c, i in zip(clear, rows):
            self.log[int(i)].append(dict(
                clear=c, truth=truth[i].copy(), a=int(a[i]),
                dist=np.hypot(*(world.obs_pos_nm2[i] - world.uav_pos_n2[i]).T), hit=None))
        return a, state


def classify(frames: list[dict], sensor_range: float = 101.0) -> list[dict]:
    """One row per collision event of one episode's log."""
    out = []
    for t, f in enumerate(frames):
        if f["hit"] is None:
            continue
        for j in np.flatnonzero(f["hit"]):
            first = t
            while first > 0 and frames[first - 1]["dist"][j] <= sensor_range:
                first -= 1
            span = frames[first:t + 1]
            missed = any(g["truth"].any() and not g["truth"][g["a"]] and g["clear"][g["a"]] > 0 for g in span)
            boxed = any(not (g["clear"] > 0).any() for g in span)
            out.append({"lead": t - first + 1, "no_escape_at_sight": bool(not frames[first]["truth"].any()),
                        "escapable_missed": bool(missed), "boxed": bool(boxed),
                        "truly_safe_frames": int(sum(bool(g["truth"].any()) for g in span))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("settings", nargs="*", help="key=value TrackPlanner settings")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    kw = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in a.settings)}
    pol = Logged(make_planner("track", "mixed", **kw))
    res = run_episodes(pol, "mixed", "validation", a.episodes, a.seed, num_envs=a.episodes)
    rows = [r for frames in pol.log.values() for r in classify(frames)]
    n = max(len(rows), 1)
    leads = collections.Counter(min(r["lead"], 6) for r in rows)
    summary = {"episodes": len(res), "success_rate": float(np.mean([r["success"] for r in res])),
               "collision_events": len(rows),
               "lead_frames": {("6+" if k == 6 else str(k)): leads[k] for k in sorted(leads)},
               "no_escape_at_sight": sum(r["no_escape_at_sight"] for r in rows) / n,
               "escapable_missed": sum(r["escapable_missed"] for r in rows) / n,
               "boxed": sum(r["boxed"] for r in rows) / n,
               "never_truly_escapable": sum(r["truly_safe_frames"] == 0 for r in rows) / n}
    print(json.dumps(summary) if a.json else json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
