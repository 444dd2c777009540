"""The batched episode logic shared by the single and the vector env: rewards, ends, indicators.

Rewards (constants from the scenario; see docs/reconstruction.md for why):
    reward_avoid   = -alpha * (1 - min(d_min / sensor_range, 1))^beta
                     - collision_penalty * (collision events) - boundary_penalty * out_of_bounds
    reward_acquire = rho * cos(flown heading - bearing to target) * exp(-sigma * d_target / diagonal)
                     + reach_bonus * reached
    reward         = reward_avoid + reward_acquire
d_min is the smallest rangefinder distance (metres, UAV centre to obstacle surface or wall, capped
at the sensor range) after the move; rewards use ground truth, never the covered or noisy sensor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.sim import sensors
from uavnav.sim.scenarios import Scenario
from uavnav.sim.world import NUM_HEADINGS, World

METRIC_KEYS = ("collisions", "path_length", "mutations", "reached", "success", "frames")
STEP_INFO_KEYS = ("collision", "reached", "out_of_bounds", "target_visible", "d_min", "d_obstacle", "d_target",
                  "reward_avoid", "reward_acquire", "collisions_in_frame")


def check_actions(actions: Any, n: int) -> np.ndarray:
    """Validate actions as n integers in 0..15; raise ValueError otherwise."""
    a = np.asarray(actions)
    if a.shape == () and n == 1:
        a = a.reshape(1)
    if a.shape != (n,):
        raise ValueError(f"action must have shape ({n},), got shape {a.shape}")
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise ValueError(f"action must be an integer in 0..{NUM_HEADINGS - 1}, got {actions!r}")
    elif a.dtype.kind not in "iu":
        raise ValueError(f"action must be an integer in 0..{NUM_HEADINGS - 1}, got {actions!r}")
    a = a.astype(np.int64)
    if np.any((a < 0) | (a >= NUM_HEADINGS)):
        raise ValueError(f"action must be an integer in 0..{NUM_HEADINGS - 1}, got {actions!r}")
    return a


class Airspace:
    """N episodes of one scenario: world + sensors + rewards + termination + indicators."""

    def __init__(self, scenario: Scenario, num_worlds: int, mode: str) -> None:
        self.scenario = scenario
        self.mode = mode
        self.world = World(scenario, num_worlds, mode)
        self.n = num_worlds
        self.max_frames = self.world.max_frames

    def reset(self, indices: np.ndarray) -> np.ndarray:
        """Start new episodes in ``indices``; returns their observations (len(indices), num_sectors + 2)."""
        idx = np.asarray(indices, dtype=np.int64)
        self.world.reset(idx)
        return sensors.observe(self.world, rows=idx)

    def observe(self) -> np.ndarray:
        """Current (N, num_sectors + 2) observations."""
        return sensors.observe(self.world)

    def step(self, actions_n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One frame everywhere: (obs (N, num_sectors + 2), reward (N,), terminated (N,), truncated (N,), info)."""
        s, w = self.scenario, self.world
        ev = w.step(actions_n)
        dist_n16 = sensors.range_distances(w)
        obs = sensors.observe(w, dist_n16)
        d_min = dist_n16.min(axis=1)
        d_obstacle = sensors.obstacle_clearance(w)
        d_target, _ = sensors.target_features(w)
        closeness = 1.0 - np.minimum(d_min / s.sensor_range, 1.0)
        reward_avoid = (-s.alpha * closeness ** s.beta - s.collision_penalty * ev.collisions
                        - s.boundary_penalty * ev.out_of_bounds)
        heading_error = w.uav_heading_n - ev.bearing_before
        reward_acquire = (s.rho * np.cos(heading_error) * np.exp(-s.sigma * d_target / s.diagonal)
                          + s.reach_bonus * ev.reached)
        collision = ev.collisions > 0
        if self.mode == "training":
            terminated = collision | ev.reached | ev.out_of_bounds
        else:
            terminated = ev.reached | ev.out_of_bounds
        truncated = ~terminated & (w.frame_n >= self.max_frames)
        info = {
            "collision": collision,
            "collisions_in_frame": ev.collisions,
            "reached": ev.reached.copy(),
            "out_of_bounds": ev.out_of_bounds,
            "target_visible": sensors.target_visible(w),
            "d_min": d_min,
            "d_obstacle": d_obstacle,
            "d_target": d_target,
            "reward_avoid": reward_avoid,
            "reward_acquire": reward_acquire,
        }
        return obs, reward_avoid + reward_acquire, terminated, truncated, info

    def episode_metrics(self) -> dict[str, np.ndarray]:
        """Indicators of the current episodes so far (CN, PL, MN, reached, success, frames), (N,) each."""
        w = self.world
        return {
            "collisions": w.collisions_n.copy(),
            "path_length": w.path_length_n.copy(),
            "mutations": w.mutations_n.copy(),
            "reached": w.reached_n.copy(),
            "success": w.reached_n & (w.collisions_n == 0),
            "frames": w.frame_n.copy(),
        }


def metrics_of(all_metrics: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    """One world's indicators as plain Python values."""
    return {
        "collisions": int(all_metrics["collisions"][i]),
        "path_length": float(all_metrics["path_length"][i]),
        "mutations": int(all_metrics["mutations"][i]),
        "reached": bool(all_metrics["reached"][i]),
        "success": bool(all_metrics["success"][i]),
        "frames": int(all_metrics["frames"][i]),
    }
