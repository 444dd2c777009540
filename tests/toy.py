"""A tiny deterministic task with a known optimal policy, for the learning tests (and sanity checks).

"Hazard corridor", batched like the native VectorEnv (same-step autoreset, the same info keys):
the UAV starts in cell 0 of a corridor and the target is cell ``GOAL`` = 4. In one random cell
h in {1, 2, 3} (the episode's only randomness) a hazard waits: while the UAV stands in cell h and
the hazard is there, flying east collides. Actions:

    0 (east)   move one cell east: reward_acquire +1; a collision if the hazard is ahead
    other      stay (wait, and a hazard in the UAV's cell passes): reward_acquire -3
    reward_avoid = -10 on a collision, else -0.5 when the UAV arrives at the hazard, else 0

Observation (18 numbers, like the real one): obs[0] = obs[1] = 0.05 if the hazard is in the UAV's
cell (a short rangefinder echo ahead) else 1; obs[2 + cell] = 0.5 (where the UAV is); obs[16] =
distance to the target / 40 (the target is always visible), obs[17] = 0. Episodes end on the target
(terminated), a collision (terminated) or after ``MAX_FRAMES`` frames (truncated).

The known answer: east until the hazard, wait once, east to the target: GOAL + 1 = 5 frames,
no collision. For end-to-end learners (reward = avoid + acquire) dodging beats waiting and crashing;
for Layered-RQN the Acquire Network alone would fly into the hazard (+1 now beats -3 and a short
future), the Avoid Network dodges, and only a Packed Network that picks "avoid" at the hazard and
"acquire" elsewhere flies the optimum.
"""

from __future__ import annotations

import numpy as np

from uavnav.agents.features import EnvSpec
from uavnav.sim import sensors

GOAL = 4
MAX_FRAMES = 12
CELL = 5.0
"""Metres per cell (the UAV's speed), so progress is measured as in the airspace."""
OPTIMAL_FRAMES = GOAL + 1
SPEC = EnvSpec(uav_speed=CELL, diagonal=40.0, max_frames=MAX_FRAMES, scenario="toy-corridor")


class HazardCorridor:
    """N corridors stepped together (see the module docstring)."""

    def __init__(self, num_envs: int = 4) -> None:
        self.num_envs = n = num_envs
        self.rng = np.random.default_rng(0)
        self.pos = np.zeros(n, dtype=np.int64)
        self.hazard = np.zeros(n, dtype=np.int64)
        self.present = np.zeros(n, dtype=bool)
        self.frame = np.zeros(n, dtype=np.int64)
        self.collided = np.zeros(n, dtype=bool)

    def _reset(self, idx: np.ndarray) -> None:
        self.pos[idx] = 0
        self.hazard[idx] = self.rng.integers(1, GOAL, size=len(idx))
        self.present[idx] = True
        self.frame[idx] = 0

    def _obs(self) -> np.ndarray:
        n = self.num_envs
        obs = np.ones((n, sensors.OBS_SIZE), dtype=np.float32)
        here = self.present & (self.pos == self.hazard)
        obs[here, 0] = obs[here, 1] = 0.05
        obs[np.arange(n), 2 + self.pos] = 0.5
        obs[:, sensors.DIST] = (GOAL - self.pos) * CELL / SPEC.diagonal
        obs[:, sensors.BEARING] = 0.0
        return obs

    def reset(self, seed: int | None = None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset(np.arange(self.num_envs))
        return self._obs(), {}

    def step(self, actions):
        a = np.asarray(actions, dtype=np.int64)
        here = self.present & (self.pos == self.hazard)
        east = a == 0
        collision = east & here
        move = east & ~here
        r_acq = np.where(east, 1.0, -3.0)
        self.present &= ~(~east & here)
        self.pos = self.pos + move
        self.frame += 1
        reached = self.pos >= GOAL
        still = self.present & (self.pos == self.hazard)
        r_avoid = np.where(collision, -10.0, np.where(still, -0.5, 0.0))
        terminated = collision | reached
        truncated = ~terminated & (self.frame >= MAX_FRAMES)
        obs = self._obs()
        d_target = (GOAL - self.pos) * CELL
        ended = terminated | truncated
        info = {"reward_avoid": r_avoid, "reward_acquire": r_acq, "collision": collision, "reached": reached,
                "out_of_bounds": np.zeros(self.num_envs, dtype=bool), "d_target": d_target.astype(np.float64),
                "_final_obs": ended, "final_obs": obs.copy(), "_episode_metrics": ended,
                "episode_metrics": {"collisions": collision.astype(np.int64), "reached": reached,
                                    "success": reached & ~collision, "frames": self.frame.copy(),
                                    "path_length": self.pos * CELL, "mutations": np.zeros(self.num_envs, np.int64)}}
        if ended.any():
            self._reset(np.flatnonzero(ended))
            obs = self._obs()
        return obs, r_avoid + r_acq, terminated, truncated, info


def greedy_rollout(agent, episodes: int = 30, seed: int = 123) -> dict[str, float]:
    """Fly ``agent`` greedily for some episodes: success rate, collision count, mean frames."""
    env = HazardCorridor(num_envs=episodes)
    obs, _ = env.reset(seed=seed)
    state = agent.reset_state(agent.initial_state(episodes), np.ones(episodes, dtype=bool))
    done = np.zeros(episodes, dtype=bool)
    frames = np.zeros(episodes, dtype=np.int64)
    success = np.zeros(episodes, dtype=bool)
    collisions = 0
    while not done.all():
        actions, state = agent.act(obs, state)
        obs, _, term, trunc, info = env.step(actions)
        ended = (term | trunc) & ~done
        collisions += int(info["collision"][~done].sum())
        frames[ended] = info["episode_metrics"]["frames"][ended]
        success[ended] = info["episode_metrics"]["success"][ended]
        done |= ended
    return {"success": float(success.mean()), "collisions": collisions, "frames": float(frames.mean())}
