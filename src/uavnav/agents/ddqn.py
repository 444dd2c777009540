"""DDQN (van Hasselt et al. 2016): DQN whose target decouples selection from evaluation.

    a*  = argmax_a' Q_eval(x_{t+1}, a')            (the online network selects)
    y   = r + gamma * (1 - terminated) * Q_target(x_{t+1}, a*)   (the target network evaluates)
Everything else (stacked-frame MLP, uniform replay, Huber loss, soft update) is DQN's: ``dqn.py``.
"""

from __future__ import annotations

from uavnav.agents.config import DDQNConfig
from uavnav.agents.dqn import DQNAgent


class DDQNAgent(DQNAgent):
    """DQN with the double-Q target (``config.double``, True by default here; ``DQNAgent.td_target``)."""

    algo = "ddqn"
    config: DDQNConfig
