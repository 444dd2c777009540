"""Sensor resolution beyond the paper: SR of the planners at 16, 32 and 64 rangefinder sectors.

`mixed` (Table 3 protocol) and `fast` at 40 m/frame (Fig. 8's hardest point), validation mode, 150 episodes,
evaluation seed 0 by default. greedy and vo do not read the rangefinder (vo uses the true positions), so
only track's row can change with the sector count; they are the floor and the ceiling beside it. Writes
docs/results/sectors.csv and docs/results/sectors.png and prints a Markdown table (``--json``: one JSON object).

    python scripts/sector_study.py --episodes 150 --seed 0
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from uavnav.eval.runner import run_episodes
from uavnav.planners import make_planner
from uavnav.sim.scenarios import make_scenario

SETTINGS = {"mixed": ("mixed", {}), "fast-40": ("fast", {"obstacle_speed": 40.0})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sectors", type=int, nargs="+", default=[16, 32, 64])
    ap.add_argument("--policies", nargs="+", default=["greedy", "track", "vo"])
    ap.add_argument("--out", default="docs/results")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for setting, (name, over) in SETTINGS.items():
        for s in a.sectors:
            scen = make_scenario(name, num_sectors=s, **over)
            for p in a.policies:
                t = time.time()
                res = run_episodes(make_planner(p, scen), scen, "validation", a.episodes, a.seed)
                sr = float(np.mean([r["success"] for r in res]))
                rows.append({"setting": setting, "num_sectors": s, "policy": p, "episodes": len(res),
                             "success_rate": round(sr, 4),
                             "collisions_mean": round(float(np.mean([r["collisions"] for r in res])), 4),
                             "wall_s": round(time.time() - t, 1)})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "sectors.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SETTINGS), figsize=(9, 3.4), sharey=True)
    for ax, setting in zip(axes, SETTINGS):
        for p in a.policies:
            pts = [(r["num_sectors"], r["success_rate"]) for r in rows if r["setting"] == setting and r["policy"] == p]
            ax.plot(*zip(*pts), marker="o", label=p)
        ax.set_xscale("log", base=2)
        ax.set_xticks(a.sectors, [str(s) for s in a.sectors])
        ax.set_title("mixed" if setting == "mixed" else "fast, 40 m/frame")
        ax.set_xlabel("rangefinder sectors")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"SR ({a.episodes} validation episodes)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "sectors.png", dpi=110)
    if a.json:
        print(json.dumps({"rows": rows}))
        return
    print("| setting | policy | " + " | ".join(f"{s} sectors" for s in a.sectors) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in a.sectors) + " |")
    for setting in SETTINGS:
        for p in a.policies:
            cells = [f"{r['success_rate']:.2f} ({r['collisions_mean']:.2f})" for r in rows
                     if r["setting"] == setting and r["policy"] == p]
            print(f"| {setting} | {p} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
