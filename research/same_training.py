"""Does this checkout train every default agent to the same weights as another checkout, bit for bit?

    .venv/bin/python research/same_training.py [--checkout DIR] [--episodes 40] [--json]

Trains DQN, DDQN, DPQN, DRQN and Layered-RQN with their default configs on `mixed` (seed 1, 8 envs, ``--episodes``
episodes), once with the gradient steps inline and once in a learner process, each in a fresh process of this
checkout and, with ``--checkout``, of the other one (its ``src`` through ``PYTHONPATH``, e.g. a git worktree of an
older commit). Prints a sha256 of each run's trained weights and its gradient steps, and whether every run matches
the others of its algorithm. Where training is the same bit for bit, the shipped models and docs/RESULTS.md are
still what the code gives.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ALGOS = ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn")

_CHILD = """
import hashlib, json, sys
import numpy as np
from uavnav import agents
from uavnav.agents import train
algo, mode, episodes = sys.argv[1], sys.argv[2], int(sys.argv[3])
a = agents.make_agent(algo, "mixed", None, seed=1)
train.run(a, episodes=episodes, scenario="mixed", seed=1, num_envs=8, learner=mode)
h = hashlib.sha256()
for k, v in sorted(a.weights_arrays().items()):
    h.update(k.encode())
    h.update(np.ascontiguousarray(v).tobytes())
print(json.dumps({"sha256": h.hexdigest(), "updates": int(a.updates)}))
"""


def _train(checkout: Path, algo: str, mode: str, episodes: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout / "src"))
    out = subprocess.run([sys.executable, "-c", _CHILD, algo, mode, str(episodes)], cwd=checkout, env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkout", type=Path, default=None, help="another checkout's root to compare with")
    ap.add_argument("--episodes", type=int, default=40, help="training episodes of each run (default 40)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    sides = {"this": ROOT} | ({"other": a.checkout.resolve()} if a.checkout else {})
    runs = {f"{side}/{algo}/{mode}": _train(path, algo, mode, a.episodes)
            for algo in ALGOS for side, path in sides.items() for mode in ("inline", "process")}
    same = {algo: len({v["sha256"] for k, v in runs.items() if k.split("/")[1] == algo}) == 1 for algo in ALGOS}
    if a.json:
        print(json.dumps({"runs": runs, "same": same}))
        return 0
    for k, v in runs.items():
        print(f"{k:<28} {v['sha256'][:16]}  {v['updates']} gradient steps")
    for algo, ok in same.items():
        print(f"{algo}: {'the same weights in every run' if ok else 'DIFFERENT weights'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
