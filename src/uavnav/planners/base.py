"""The policy interface shared by planners and learned agents (what eval and render drive).

A policy maps a batch of observations to a batch of actions, carrying a per-env state:
    state = policy.initial_state(n)
    state = policy.reset_state(state, mask_n)          # episode starts where mask_n is True
    actions_n, state = policy.act(obs, state, explore=False, world=world)
``world`` is the batched World the observations came from; only policies with
``uses_ground_truth = True`` may read it (the oracle, and planners documented as such).

Optional parts (a policy without them flies as before):

- ``accepts_active = True``: ``act`` also gets ``active=`` (bool (N,), the rows whose episode is still recorded or
  flying); the other rows' actions are ignored, so the policy may skip them.
- ``uses_shared = True``: in a swarm (:func:`uavnav.eval.swarm.run_swarm_episodes`) ``act`` also gets ``shared=``,
  a :class:`uavnav.swarm.sharing.SharedEchoes` with one row per UAV (``points`` (N, M, 2) relative to the UAV,
  ``spread`` (N, M), ``valid`` (N, M)): the other UAVs' echoes delivered this frame.
- In a swarm a ``uses_ground_truth`` policy's ``world`` is a :class:`uavnav.eval.swarm.SwarmView`: the World's names
  with one row per UAV, and the other UAVs as ``peer_pos_nk2`` / ``peer_active_nk`` (``vo`` avoids them); a
  sensor-only policy gets ``world=None``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from uavnav.sim.world import NUM_HEADINGS


class Policy(Protocol):
    """What the episode runner needs from any policy."""

    name: str
    uses_ground_truth: bool
    """Reads ``world`` (the simulator's truth); the optional ``accepts_active`` and ``uses_shared`` flags are
    described in the module doc."""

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
