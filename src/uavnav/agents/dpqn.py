"""DPQN (Schaul et al. 2016): DQN with proportional prioritized experience replay.

    P(i)  = p_i^alpha / sum_k p_k^alpha,     p_i = |delta_i| + eps     (a float64 sum tree, ``replay.py``)
    new transitions enter at the largest priority seen so far
    w_i   = (N * P(i))^-beta / max_j w_j,    beta annealed linearly from beta_start to 1 over beta_episodes
    loss  = mean_i w_i * Huber_delta(y_i - Q(x_i, a_i))       (the weights act inside the loss we optimise)
    after the step: p_i <- |delta_i| + eps for the sampled i
The target is DQN's (``config.double`` switches to the double target, as Schaul et al. used).
"""

from __future__ import annotations

import numpy as np

from uavnav.agents.base import Step
from uavnav.agents.config import DPQNConfig
from uavnav.agents.ddqn import DDQNAgent
from uavnav.agents.replay import PrioritizedReplay


class DPQNAgent(DDQNAgent):
    """Prioritized DQN; see the module docstring."""

    algo = "dpqn"
    config: DPQNConfig

    def make_replay(self) -> PrioritizedReplay:
        c = self.config
        return PrioritizedReplay(c.buffer_size, self.replay_fields(), alpha=c.alpha, eps=c.priority_eps)

    @property
    def beta(self) -> float:
        """IS exponent now: beta_start -> 1 linearly over beta_episodes finished episodes."""
        c = self.config
        return c.beta_start + (1.0 - c.beta_start) * min(1.0, self.episodes / c.beta_episodes)

    def plan_update(self, ended: np.ndarray) -> list[Step] | None:
        c = self.config
        self.vec_steps += 1
        if len(self.replay) < max(c.learning_starts, c.batch_size) or self.vec_steps % c.train_every:
            return None
        beta = self.beta
        idx, w = self.replay.sample(c.batch_size, beta, self.rng)
        return [Step("learn_batch", {"b": self.replay.get(idx), "weights": w}, slots=idx,
                     stats={"per/beta": beta, "per/weight_mean": float(w.mean())})]
