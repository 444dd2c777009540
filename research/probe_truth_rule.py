"""The dodge ladder's ceiling: `track`'s rule flown on the *true* look-ahead labels (docs/findings.md).

Clairvoyant (reads the world): each frame, the heading nearest the (dead-reckoned) target among those that
`heading_clear` says stay safe for H frames, else the least unsafe; the Table 3 protocol, 150 episodes.

    python research/probe_truth_rule.py --horizon 5 --seed 5
"""

from __future__ import annotations

import argparse

import numpy as np

from uavnav.agents.layered_rqn import LayeredRQNAgent
from uavnav.eval.runner import run_episodes
from uavnav.planners.base import heading_index
from uavnav.planners.greedy import GreedyPlanner
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.world import UNIT_HEADINGS


class TruthRule:
    name = "truth-rule"
    uses_ground_truth = True

    def __init__(self, horizon: int) -> None:
        self.horizon, self.target = horizon, GreedyPlanner()

    def initial_state(self, n):
        return self.target.initial_state(n)

    def reset_state(self, state, mask):
        return self.target.reset_state(state, mask)

    def act(self, obs, state, explore=False, world=None):
        off = self.target.target_offset(obs, state)
        safe = heading_clear(world, self.horizon)[:len(obs)].astype(np.float64) * 2.0 - 1.0
        a = LayeredRQNAgent.safe_heading(safe, heading_index(np.arctan2(off[:, 1], off[:, 0])))
        return a, off - self.target.uav_speed * UNIT_HEADINGS[a]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=150)
    a = ap.parse_args()
    res = run_episodes(TruthRule(a.horizon), "mixed", "validation", a.episodes, a.seed)
    print(f"horizon {a.horizon}: SR {np.mean([r['success'] for r in res]):.3f}, "
          f"collisions per episode {np.mean([r['collisions'] for r in res]):.3f}")


if __name__ == "__main__":
    main()
