"""Would evaluating several models in one batched env (each on its own rows) beat evaluating them one by one?

    .venv/bin/python research/bench_side_by_side.py [MODEL_DIR ...] [--episodes 6] [--rounds 3] [--json]

The models (default the five shipped ``models/*-mixed`` of our algorithms) fly the same ``--episodes`` validation
episodes of ``mixed`` twice: one ``run_episodes`` each (what ``reproduce`` does: a batch of that many worlds per
model), and all at once in one env of models x episodes worlds, model j on rows j*E..(j+1)*E-1 through a policy
that hands each model its rows (a model whose rows have all ended is not asked again). The world steps once a
frame for all of them. Checks that both give every model the same episodes, then times both ways, alternating,
``--rounds`` times.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODELS = [str(ROOT / "models" / f"{a}-mixed") for a in ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn")]


class SideBySide:
    """Sensor-only policies, each on its own block of ``rows`` consecutive rows of one batched env."""

    uses_ground_truth = False
    accepts_active = True

    def __init__(self, policies: list[Any], rows: int) -> None:
        self.policies, self.rows = policies, rows
        self.blocks = [slice(j * rows, (j + 1) * rows) for j in range(len(policies))]

    def initial_state(self, n: int) -> list[Any]:
        return [p.initial_state(self.rows) for p in self.policies]

    def reset_state(self, state: list[Any], mask: np.ndarray) -> list[Any]:
        return [p.reset_state(s, mask[b]) if mask[b].any() else s
                for p, s, b in zip(self.policies, state, self.blocks)]

    def act(self, obs: np.ndarray, state: list[Any], explore: bool = False, world: Any = None,
            active: np.ndarray | None = None) -> tuple[np.ndarray, list[Any]]:
        out, nxt = np.zeros(len(obs), dtype=np.int64), list(state)
        for j, (p, b) in enumerate(zip(self.policies, self.blocks)):
            if active is None or active[b].any():
                a, nxt[j] = p.act(obs[b], state[j], explore=explore)
                out[b] = np.asarray(a).reshape(-1)
        return out, nxt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", default=MODELS, help="model directories (default: five shipped)")
    ap.add_argument("--episodes", type=int, default=6, help="episodes per model (default 6)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating timed rounds (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.rounds < 1:
        ap.error("--episodes and --rounds must be >= 1")
    import gymnasium as gym
    import torch

    from uavnav.envs import ENV_ID
    from uavnav.eval.policy import load_policy
    from uavnav.eval.runner import _run_batch, eval_seed, run_episodes
    from uavnav.sim.scenarios import make_scenario

    torch.set_num_threads(1)
    scen = make_scenario("mixed")
    policies = [load_policy(m, None, scen)[0] for m in a.models]
    e = a.episodes
    seeds = [eval_seed(0, k) for k in range(e)]

    def one_by_one() -> list[list[dict]]:
        return [run_episodes(p, "mixed", mode="validation", episodes=e, seed=0) for p in policies]

    def together() -> list[list[dict]]:
        env = gym.make_vec(ENV_ID, num_envs=e * len(policies), vectorization_mode="vector_entry_point",
                           scenario="mixed", mode="validation")
        eps = _run_batch(env, SideBySide(policies, e), seeds * len(policies), list(range(e)) * len(policies),
                         False, False)
        env.close()
        return [eps[j * e:(j + 1) * e] for j in range(len(policies))]

    same = one_by_one() == together()
    walls: dict[str, list[float]] = {"one_by_one": [], "together": []}
    for _ in range(a.rounds):
        for name, fly in (("one_by_one", one_by_one), ("together", together)):
            t0 = time.perf_counter()
            fly()
            walls[name].append(round(time.perf_counter() - t0, 3))
    med = {k: median(v) for k, v in walls.items()}
    res = {"models": a.models, "episodes": e, "same_episodes": same, "wall_s": walls, "median_s": med,
           "ratio": round(med["one_by_one"] / med["together"], 3)}
    print(f"{len(policies)} models x {e} episodes: one by one {med['one_by_one']} s, together {med['together']} s "
          f"(x{res['ratio']} faster together); same episodes: {same}")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
