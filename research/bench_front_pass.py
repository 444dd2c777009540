"""Training time with and without reusing observe's front-end pass (``Agent.reuse_front_pass``), and that the
weights come out the same to the bit.

    .venv/bin/python research/bench_front_pass.py [ALGO ...] [--episodes 60] [--num-envs 8] [--seed 3] [--json]

For each algorithm (default dqn, drqn, layered-rqn, our defaults: the ``track`` front end on): ``learn``
``--episodes`` episodes on ``mixed`` twice from the same seed, first with ``reuse_front_pass = False``, then
``True``; prints both wall times, their ratio and whether every network parameter is equal.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("algos", nargs="*", default=["dqn", "drqn", "layered-rqn"], help="algorithms (default: three)")
    ap.add_argument("--episodes", type=int, default=60, help="training episodes per run (default 60)")
    ap.add_argument("--num-envs", type=int, default=8, help="batched envs (default 8)")
    ap.add_argument("--seed", type=int, default=3, help="run seed (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.num_envs < 1:
        ap.error("--episodes and --num-envs must be >= 1")
    import torch

    from uavnav import agents
    from uavnav.agents.base import Agent

    out = {}
    for algo in a.algos:
        runs = {}
        for reuse in (False, True):
            Agent.reuse_front_pass = reuse
            agent = agents.make_agent(algo, "mixed", seed=a.seed)
            t0 = time.perf_counter()
            agent.learn(a.episodes, num_envs=a.num_envs, progress=False)
            runs[reuse] = (time.perf_counter() - t0,
                           {f"{n}.{k}": v.detach().clone() for n, net in agent.networks().items()
                            for k, v in net.state_dict().items()})
        Agent.reuse_front_pass = True
        same = all(torch.equal(runs[False][1][k], runs[True][1][k]) for k in runs[False][1])
        out[algo] = {"seconds_without": round(runs[False][0], 2), "seconds_with": round(runs[True][0], 2),
                     "speedup": round(runs[False][0] / runs[True][0], 2), "weights_identical": same}
        print(f"{algo}: {out[algo]['seconds_without']} s -> {out[algo]['seconds_with']} s "
              f"({out[algo]['speedup']}x), weights identical: {same}")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
