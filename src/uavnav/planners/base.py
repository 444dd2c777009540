"""The policy interface shared by planners and learned agents (what eval and render drive).

A policy maps a batch of observations to a batch of actions, carrying a per-env state:
    state = policy.initial_state(n)
    state = policy.reset_state(state, mask_n)          # episode starts where mask_n is True
    actions_n, state = policy.act(obs, state, explore=False, world=world)
``world`` is the batched World the observations came from; only policies with
``uses_ground_truth = True`` may read it (the oracle, and planners documented as such).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from uavnav.sim.world import NUM_HEADINGS


class Policy(Protocol):
    """What the episode runner needs from any policy."""

    name: str
    uses_ground_truth: bool

    def initial_state(self, n: int) -> Any:
        """The state of n envs, all at an episode start."""
        ...

    def reset_state(self, state: Any, mask_n: np.ndarray) -> Any:
        """``state`` with the envs where ``mask_n`` is True back at an episode start (the others unchanged)."""
        ...

    def act(self, obs: np.ndarray, state: Any, explore: bool = False,
            world: Any = None) -> tuple[np.ndarray, Any]:
        """(int64 headings (N,), next state) for observations (N, num_sectors + 2); ``world``: the batched
        World they came from (read only by ``uses_ground_truth`` policies)."""
        ...


def heading_index(angle_n: np.ndarray) -> np.ndarray:
    """The nearest of the 16 action headings to each angle (radians)."""
    return (np.round(np.asarray(angle_n) / (2 * np.pi) * NUM_HEADINGS).astype(np.int64)) % NUM_HEADINGS
