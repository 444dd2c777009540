"""Screen a baseline variant: train with config overrides, print the learning curve and a validation evaluation.

    python research/screen_baselines.py ALGO SCENARIO EPISODES SEED OUT [config=FILE] [key=value ...] \
        [--eval SCENARIO,SEED,EPISODES ...]

``config=FILE`` starts from a TOML config (e.g. configs/algos/dqn-paper.toml; default: the algorithm's defaults),
``key=value`` (JSON values) override its fields; OUT is a run directory as ``uavnav train --out`` writes it, or
``-`` for none. Training is ``uavnav train``'s (``uavnav.agents.train.run``, the same seeds); each ``--eval`` runs
``uavnav evaluate``'s runner in validation mode on the trained network. The tuning table of
docs/findings.md ("Why did the baselines fail, and what fixed them?") was made with it (seed 5 is the tuning seed).
"""

import json
import sys
import time

import numpy as np

from uavnav.agents import config as C
from uavnav.agents import make_agent
from uavnav.agents.train import run
from uavnav.eval.metrics import summarize
from uavnav.eval.runner import run_episodes


def main(argv: list[str]) -> None:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return
    evals: list[str] = []
    if "--eval" in argv:
        i = argv.index("--eval")
        evals, argv = argv[i + 1:], argv[:i]
    algo, scen, episodes, seed, out = argv[:5]
    over, base = {}, None
    for kv in argv[5:]:
        k, v = kv.split("=", 1)
        if k == "config":
            base = v
            continue
        try:
            over[k] = json.loads(v)
        except json.JSONDecodeError:
            over[k] = v
    cfg = C.to_dict(C.load_toml(algo, base)) if base else {}
    cfg.update(over)
    agent = make_agent(algo, scen, cfg, seed=int(seed))
    t0 = time.time()
    rows = run(agent, scenario=scen, episodes=int(episodes), seed=int(seed), out=None if out == "-" else out,
               log=lambda m: None)["rows"]
    print(f"{algo} {scen} {base or 'defaults'} {over}: {len(rows)} episodes in {time.time() - t0:.0f} s, "
          f"{agent.updates} updates")
    blk = max(len(rows) // 5, 1)
    for b in range(0, len(rows), blk):
        r = rows[b:b + blk]
        print(f"  episodes {b + 1:5d}-{b + len(r):5d}: success {np.mean([x['success'] for x in r]):.2f} "
              f"reached {np.mean([x['reached'] for x in r]):.2f} "
              f"collided {np.mean([x['collisions'] > 0 for x in r]):.2f} "
              f"frames {np.mean([x['frames'] for x in r]):.0f} return {np.mean([x['return'] for x in r]):7.1f} "
              f"epsilon {r[-1]['epsilon']:.3f}")
    for e in evals:
        sc, s, n = e.split(",")
        m = summarize(run_episodes(agent, scenario=sc, mode="validation", episodes=int(n), seed=int(s)))
        print(f"  EVAL {sc} seed {s}, {n} episodes: SR {m['success_rate']:.3f} "
              f"collisions/ep {m['collisions_mean']:.3f} "
              f"timeouts {m['timeouts']} out_of_bounds {m['out_of_bounds']} mutations/ep {m['mutations_mean']:.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
