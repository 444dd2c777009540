"""Where does a vector step go when the gradient steps run in a learner process beside the training loop? The
timeline behind docs/findings.md, "Where does training time go?".

    .venv/bin/python research/learner_timeline.py [--algo dqn] [--steps 20000] [--scenario convergence] [--json]

One real training run (``uavnav.agents.train.run`` with ``learner="process"``, the algorithm's default config, 16
envs, no files), with the clock read around the learner's calls in both processes (``time.perf_counter`` is the
same monotonic clock in both). Per gradient step, in microseconds, the median and the mean over the run's last
1,000 steps:

- ``submit``: the loop hands the plan over (pack, send) and computes what it computes beside the learner
  (``Agent.target_values``);
- ``handoff``: from the start of ``submit`` to the start of the learner's update (pack, send, wake, unpack);
- ``update``: the learner's ``run_update``;
- ``loop``: the loop's own work between ``submit`` and ``collect`` (act, env step, store, episode ends);
- ``collect``: the loop's wait for the update, the weights copied back and ``Agent.follow_update``;
- ``between``: from the end of ``collect`` to the next ``submit`` (the next plan's batch).

``first_submit_ms`` is the time from the run's start to its first plan (setup and the steps before
``learning_starts``); ``wall_s`` the whole run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np


def measure(algo: str, steps: int, scenario: str, num_envs: int) -> dict[str, Any]:
    """Every figure of the module docstring."""
    import uavnav.agents.learner as L
    from uavnav.agents import make_agent, make_config
    from uavnav.agents.base import torch_threads
    from uavnav.agents.train import run

    cfg = make_config(algo)
    torch_threads(cfg.torch_threads)
    agent = make_agent(algo, scenario, cfg, seed=0)
    clock = time.perf_counter
    spans: dict[str, list[tuple[float, float]]] = {"submit": [], "collect": [], "update": []}
    out_file = os.path.join(tempfile.mkdtemp(prefix="uavnav-timeline-"), "learner.json")

    run_update = agent.run_update

    def timed_update(plan: Any) -> Any:          # runs in the learner process (inherited through the fork)
        t0 = clock()
        res = run_update(plan)
        spans["update"].append((t0, clock()))
        return res

    agent.run_update = timed_update
    serve = L._serve

    def timed_serve(*args: Any) -> None:
        try:
            serve(*args)
        finally:
            with open(out_file, "w") as f:
                json.dump(spans["update"], f)

    submit, collect = L.ProcessLearner.submit, L.ProcessLearner.collect

    def timed_submit(self: Any, plan: Any) -> None:
        t0 = clock()
        submit(self, plan)
        spans["submit"].append((t0, clock()))

    def timed_collect(self: Any) -> Any:
        had, t0 = self.plan is not None, clock()
        res = collect(self)
        if had:
            spans["collect"].append((t0, clock()))
        return res

    L._serve, L.ProcessLearner.submit, L.ProcessLearner.collect = timed_serve, timed_submit, timed_collect
    try:
        t0 = clock()
        summary = run(agent, scenario=scenario, episodes=10**9, seed=0, num_envs=num_envs, max_env_steps=steps,
                      learner="process")
        wall = clock() - t0
    finally:
        L._serve, L.ProcessLearner.submit, L.ProcessLearner.collect = serve, submit, collect
    with open(out_file) as f:
        update = np.array(json.load(f))
    sub, col = np.array(spans["submit"]), np.array(spans["collect"])
    n = min(len(sub), len(col), len(update), 1000)
    if n < 10:
        raise SystemExit(f"only {n} gradient steps: give more --steps")
    sub, col, update = sub[-n:], col[-n:], update[-n:]
    parts = {"submit": sub[:, 1] - sub[:, 0], "handoff": update[:, 0] - sub[:, 0],
             "update": update[:, 1] - update[:, 0], "loop": col[:, 0] - sub[:, 1], "collect": col[:, 1] - col[:, 0],
             "between": sub[1:, 0] - col[:-1, 1]}
    return {"algo": algo, "steps": steps, "scenario": scenario, "num_envs": num_envs,
            "env_steps_per_s": round(summary["env_steps"] / wall, 1), "wall_s": round(wall, 3),
            "first_submit_ms": round((spans["submit"][0][0] - t0) * 1e3, 1), "gradient_steps": int(agent.updates),
            "median_us": {k: round(float(np.median(v)) * 1e6, 1) for k, v in parts.items()},
            "mean_us": {k: round(float(np.mean(v)) * 1e6, 1) for k, v in parts.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--algo", default="dqn", help="algorithm with its default config (default dqn)")
    ap.add_argument("--steps", type=int, default=20000, help="env-steps of the run (default 20000)")
    ap.add_argument("--scenario", default="convergence", help="training scenario (default convergence)")
    ap.add_argument("--num-envs", type=int, default=16, help="envs of the batched env (default 16)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    from uavnav.agents.learner import process_usable

    if not process_usable():
        raise SystemExit("a learner process needs Linux's fork and 2 CPUs")
    out = measure(a.algo, a.steps, a.scenario, a.num_envs)
    if a.json:
        print(json.dumps(out))
        return 0
    print(f"{out['algo']} on {out['scenario']}: {out['env_steps_per_s']} env-steps/s, {out['wall_s']} s, first plan "
          f"after {out['first_submit_ms']} ms, {out['gradient_steps']} gradient steps")
    print("us per gradient step   " + "  ".join(f"{k:>8}" for k in out["median_us"]))
    for stat in ("median_us", "mean_us"):
        print(f"{stat[:-3]:<22} " + "  ".join(f"{v:>8.1f}" for v in out[stat].values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
