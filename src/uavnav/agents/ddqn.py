"""DDQN (van Hasselt et al. 2016): DQN whose target decouples selection from evaluation.

    a*  = argmax_a' Q_eval(x_{t+1}, a')            (the online network selects)
    y   = r + gamma * (1 - terminated) * Q_target(x_{t+1}, a*)   (the target network evaluates)
Everything else (stacked-frame MLP, uniform replay, Huber loss, soft update) is DQN's: ``dqn.py``.
"""

from __future__ import annotations

import torch

from uavnav.agents.config import DDQNConfig
from uavnav.agents.dqn import DQNAgent


class DDQNAgent(DQNAgent):
    """DQN with the double-Q target (``config.double``, True by default here)."""

    algo = "ddqn"
    config: DDQNConfig

    def td_target(self, r: torch.Tensor, x2: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        if not self.config.double:
            return super().td_target(r, x2, done)
        with torch.no_grad():
            a_star = self.q(x2).argmax(dim=1, keepdim=True)
            q2 = self.q_target(x2).gather(1, a_star)[:, 0]
        return r + self.config.gamma * (1.0 - done) * q2
