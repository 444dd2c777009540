"""`greedy`: fly straight at the target, from the sensors only.

While the target is visible the UAV flies the heading nearest its bearing and remembers the
target's offset; once the target is covered it dead-reckons that offset with its own flown steps
(the UAV knows its speed and the heading it commanded), so it keeps flying at the target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.planners.base import heading_index
from uavnav.sim.sensors import target_bearing_of, target_distance_of
from uavnav.sim.world import UNIT_HEADINGS


class GreedyPlanner:
    """Straight at the (remembered) target; ignores obstacles."""

    name = "greedy"
    uses_ground_truth = False

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0) -> None:
        self.diagonal = diagonal
        self.uav_speed = uav_speed

    def initial_state(self, n: int) -> np.ndarray:
        """Per env: remembered target offset (x, y) in metres, NaN until first seen."""
        return np.full((n, 2), np.nan)

    def reset_state(self, state: np.ndarray, mask_n: np.ndarray) -> np.ndarray:
        """A copy of ``state`` with the memory forgotten (NaN) where ``mask_n`` is True."""
        state = state.copy()
        state[np.asarray(mask_n, dtype=bool)] = np.nan
        return state

    def target_offset(self, obs: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Offset to the target: from the sensors when visible, else the dead-reckoned memory."""
        dist = target_distance_of(obs)        # the last two columns, whatever num_sectors is
        d = dist.astype(np.float64) * self.diagonal
        b = target_bearing_of(obs).astype(np.float64) * np.pi
        visible = dist >= 0.0
        seen = np.stack([d * np.cos(b), d * np.sin(b)], axis=1)
        return np.where(visible[:, None], seen, np.nan_to_num(state))

    def act(self, obs: np.ndarray, state: np.ndarray, explore: bool = False,
            world: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Policy protocol: (int64 headings (N,), next state) for a batch of observations (N, num_sectors + 2)."""
        off = self.target_offset(obs, state)
        a = heading_index(np.arctan2(off[:, 1], off[:, 0]))
        return a, off - self.uav_speed * UNIT_HEADINGS[a]
