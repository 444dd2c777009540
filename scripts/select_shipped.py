"""Which training seed of an experiment's grid to ship: SR of each seed's run on tuning evaluation seeds.

The grid's runs are read from ``--runs`` (as ``uavnav reproduce`` wrote them; nothing is trained). Each run's
model is flown on every tuning seed (evaluation seeds never reported, e.g. 5 6 8 9) with the experiment's
protocol (its scenario, validation mode); the run with the best pooled SR is printed last. The choice is then
written into ``uavnav.experiments.reproduce.SHIP_SEEDS`` by hand, with this command beside it.

    python scripts/select_shipped.py table3 layered-rqn --seeds 5 6 8 9 --episodes 300 [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uavnav.api import evaluate
from uavnav.experiments import spec
from uavnav.experiments.jobs import plan
from uavnav.experiments.reproduce import default_paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("experiment", help="an experiment with a training grid, e.g. table3 or fig8")
    ap.add_argument("algo", help="the algorithm whose seeds compete, e.g. layered-rqn")
    ap.add_argument("--seeds", type=int, nargs="+", required=True, help="tuning evaluation seeds (never reported)")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per tuning seed")
    ap.add_argument("--runs", default=None, help="the runs folder (default: runs/ of the checkout)")
    ap.add_argument("--speed", type=float, default=None, help="obstacle speed override (fig8: 40)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    exp = spec.load(a.experiment)
    runs = Path(a.runs) if a.runs else default_paths()[0]
    trains, _ = plan(exp, runs)
    jobs = [j for j in trains if j["algo"] == a.algo]
    if not jobs:
        raise SystemExit(f"select_shipped: {a.experiment!r} trains no {a.algo!r}; its algos: "
                         f"{sorted({j['algo'] for j in trains})}")
    rows = []
    for j in jobs:
        model = Path(j["dir"]) / "model"
        if not model.is_dir():
            raise SystemExit(f"select_shipped: {model} is missing; run `uavnav reproduce {a.experiment}` first")
        per = {}
        for s in a.seeds:
            out = evaluate(model=str(model), scenario=exp.evaluate.scenario, mode="validation",
                           obstacle_speed=a.speed, episodes=a.episodes, seed=s)
            per[str(s)] = {"success_rate": out["success_rate"], "successes": out["successes"],
                           "collisions_mean": out["collisions_mean"]}
        pooled = sum(v["successes"] for v in per.values()) / (a.episodes * len(a.seeds))
        rows.append({"seed": j["seed"], "dir": str(j["dir"]), "pooled_success_rate": round(pooled, 4), "per_seed": per})
        if not a.json:
            print(f"training seed {j['seed']}: pooled SR {pooled:.3f}  "
                  + "  ".join(f"seed {k}: {v['success_rate']:.3f}" for k, v in per.items()), flush=True)
    best = max(rows, key=lambda r: (r["pooled_success_rate"], -r["seed"]))
    result = {"experiment": a.experiment, "algo": a.algo, "tuning_seeds": a.seeds, "episodes": a.episodes,
              "runs": rows, "best_seed": best["seed"]}
    print(json.dumps(result) if a.json else f"best: training seed {best['seed']}")


if __name__ == "__main__":
    main()
