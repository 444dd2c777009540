"""Screen settings of the ``track`` planner on the same episodes (eval only; tune on seeds you never report).

Each variant is ``name`` or ``name:key=value;key=value`` (keyword arguments of ``TrackPlanner``); ``defaults``
is the planner as shipped. Every variant flies the same episodes (``--episodes`` per evaluation seed, each of
``--seeds``), so differences are paired; the output also gives each variant's successes gained and lost
against the first variant.

    python research/screen_track.py --seeds 5 6 --episodes 300 defaults wide:widen=3 'wider:widen=3;widen_cap=12'
    python research/screen_track.py --scenario fast --speed 40 --seeds 5 --episodes 300 defaults
    python research/screen_track.py --json ...      (one JSON line per variant)

Prints, per variant: SR pooled and per seed, collisions per episode, and the paired gains / losses.

The four options docs/reconstruction.md (section 6) screens beside the defaults (``bearing='interval'``,
``speeds`` with ``hyp_sigma``, ``fallback``, ``boxed``) were measured with the per-world tracker of commit dbe82e4
and are not in the product (none beat the defaults): those variants run on a checkout of that commit.
"""

from __future__ import annotations

import argparse
import ast
import json
import time

import numpy as np

from uavnav.eval.runner import run_episodes
from uavnav.planners import make_planner


def parse_variant(text: str) -> tuple[str, dict]:
    """``name:key=value;...`` -> (name, kwargs); values are Python literals (numbers, strings, booleans)."""
    name, _, rest = text.partition(":")
    kw: dict = {}
    for item in filter(None, rest.split(";")):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"variant {text!r}: {item!r} is not key=value")
        try:
            kw[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            kw[key.strip()] = value.strip()
    return name, kw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("variants", nargs="+", help="name or name:key=value;... (TrackPlanner keyword arguments)")
    ap.add_argument("--scenario", default="mixed")
    ap.add_argument("--mode", default="validation")
    ap.add_argument("--speed", type=float, default=None, help="every obstacle's speed (m/frame), e.g. 40")
    ap.add_argument("--seeds", type=int, nargs="+", default=[5])
    ap.add_argument("--episodes", type=int, default=150, help="episodes per evaluation seed")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    overrides = {} if args.speed is None else {"obstacle_speed": args.speed}
    first = None
    variants = [parse_variant(text) for text in args.variants]
    for name, kw in variants:
        try:
            make_planner("track", args.scenario, **kw)
        except (TypeError, ValueError) as e:
            raise SystemExit(f"variant {name!r}: {e} (the options the per-world tracker had, bearing, speeds, "
                             "hyp_sigma, fallback and boxed, run on a checkout of commit dbe82e4)") from None
    for name, kw in variants:
        t0 = time.perf_counter()
        ok, col, per_seed = [], [], {}
        for seed in args.seeds:
            eps = run_episodes(make_planner("track", args.scenario, **kw), args.scenario, args.mode,
                               args.episodes, seed, **overrides)
            s = np.array([e["success"] for e in eps], dtype=bool)
            ok.append(s)
            col.append(np.array([e["collisions"] for e in eps], dtype=np.float64))
            per_seed[seed] = round(float(s.mean()), 3)
        ok_all, col_all = np.concatenate(ok), np.concatenate(col)
        first = ok_all if first is None else first
        row = {"variant": name, "kwargs": kw, "scenario": args.scenario, "speed": args.speed, "seeds": args.seeds,
               "episodes": int(ok_all.size), "success_rate": round(float(ok_all.mean()), 4),
               "success_rate_by_seed": per_seed, "collisions_per_episode": round(float(col_all.mean()), 4),
               "gained_vs_first": int((ok_all & ~first).sum()), "lost_vs_first": int((~ok_all & first).sum()),
               "wall_s": round(time.perf_counter() - t0, 1)}
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(f"{name:<14} SR {row['success_rate']:.3f} {per_seed}  collisions {row['collisions_per_episode']:.3f}"
                  f"  +{row['gained_vs_first']}/-{row['lost_vs_first']}  {kw}  ({row['wall_s']} s)", flush=True)


if __name__ == "__main__":
    main()
