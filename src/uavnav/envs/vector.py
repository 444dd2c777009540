"""The native batched VectorEnv: N missions in one numpy world, not a loop over single envs.

Autoreset (``autoreset_mode``, Gymnasium's three modes):
- ``next_step`` (default, Gymnasium's default): the step after an episode ends resets that env and
  returns its first observation with reward 0 and terminated = truncated = False; the action for
  that env is ignored. Never store that transition in replay.
- ``same_step``: an ended env is reset in the same step; the returned obs is the new episode's
  first observation, the true last observation is ``info["final_obs"]`` ((N, num_sectors + 2) array, rows
  valid where ``info["_final_obs"]``), the ending step's info is ``info["final_info"]``.
- ``disabled``: no autoreset; call ``reset(options={"reset_mask": mask})``.

Seeding: ``reset(seed=s)`` seeds env i with ``s + i`` (a list seeds each env), exactly as
``N`` single envs reset with those seeds; an autoreset continues each env's own generator.
Info: a dict of (N,) arrays with Gymnasium's ``_key`` masks; ``info["episode_metrics"]`` holds
(N,) arrays valid where ``info["_episode_metrics"]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from uavnav.envs.core import METRIC_KEYS, Airspace, check_actions
from uavnav.envs.single import check_options, check_render_mode, observation_space
from uavnav.sim import sensors
from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.sim.world import NUM_HEADINGS

AUTORESET_MODES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                   "disabled": AutoresetMode.DISABLED}


def _autoreset_mode(value: str | AutoresetMode) -> AutoresetMode:
    if isinstance(value, AutoresetMode):
        return value
    if isinstance(value, str):
        for name, mode in AUTORESET_MODES.items():
            if value.lower() in (name, mode.value.lower()):
                return mode
    raise ValueError(f"autoreset_mode={value!r} is not allowed; choose one of {', '.join(AUTORESET_MODES)}")


def _with_masks(d: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = v
        out["_" + k] = mask
    return out


class AirspaceVectorEnv(gym.vector.VectorEnv):
    """N independent missions of one scenario stepped together (see the module doc for semantics)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario = "mixed", mode: str = "training",
                 render_mode: str | None = None, autoreset_mode: str | AutoresetMode = "next_step",
                 show_rays: bool = False, **overrides: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_choice("mode", mode, MODES)
        check_render_mode(render_mode)
        if render_mode == "human":
            raise ValueError("render_mode='human' is not supported by the vector env; use 'rgb_array'")
        self.scenario = make_scenario(scenario, **overrides)
        self.mode = mode
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.show_rays = bool(show_rays)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = dict(self.metadata, autoreset_mode=self.autoreset_mode)
        self.core = Airspace(self.scenario, num_envs, mode)
        self.single_observation_space = observation_space(self.scenario.num_sectors)
        self.single_action_space = gym.spaces.Discrete(NUM_HEADINGS)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._needs_reset = np.ones(num_envs, dtype=bool)
        self._started = False
        self._trails: list[list[np.ndarray]] = [[] for _ in range(num_envs)]

    @property
    def world(self):
        """The underlying World of N (read it; do not mutate it)."""
        return self.core.world

    def _seed(self, seed: int | list[int] | None) -> None:
        if seed is None:
            return
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or a list of {self.num_envs} ints, got {len(seeds)} seeds")
        for i, s in enumerate(seeds):
            if s is not None and (not isinstance(s, (int, np.integer)) or isinstance(s, bool) or s < 0):
                raise ValueError(f"seed[{i}] must be a non-negative int or None, got {s!r}")
            self.core.world.seed(i, None if s is None else int(s))

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        options = check_options(options, ("reset_mask",))
        self._seed(seed)
        if "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != bool:
                raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},)")
            idx = np.flatnonzero(mask)
        else:
            idx = np.arange(self.num_envs)
        self.core.reset(idx)
        self._needs_reset[idx] = False
        self._started = True
        self._start_trails(idx)
        obs = self.core.observe()
        d_target, _ = sensors.target_features(self.core.world)
        info = _with_masks({"target_visible": sensors.target_visible(self.core.world), "d_target": d_target},
                           np.ones(self.num_envs, dtype=bool))
        return obs, info

    def step(self, actions: Any):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = check_actions(actions, self.num_envs)
        pending = self._needs_reset.copy()
        if self.autoreset_mode == AutoresetMode.DISABLED and pending.any():
            raise RuntimeError(f"envs {np.flatnonzero(pending).tolist()} have ended: reset them with "
                               "reset(options={'reset_mask': mask}) (autoreset_mode='disabled')")
        a = np.where(pending, 0, a)
        obs, reward, terminated, truncated, info = self.core.step(a)
        ended = terminated | truncated
        metrics = self.core.episode_metrics()
        ended_info = ended & ~pending
        info = _with_masks(info, ~pending)
        info["episode_metrics"] = _with_masks({k: metrics[k] for k in METRIC_KEYS}, ended_info)
        info["_episode_metrics"] = ended_info
        if self.render_mode is not None:
            for i in np.flatnonzero(~pending):
                self._trails[i].append(self.core.world.uav_pos_n2[i].copy())

        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if pending.any():
                idx = np.flatnonzero(pending)
                obs[idx] = self.core.reset(idx)
                reward[idx] = 0.0
                terminated[idx] = False
                truncated[idx] = False
                self._start_trails(idx)
            self._needs_reset = ended & ~pending
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            if ended.any():
                idx = np.flatnonzero(ended)
                info["final_obs"] = obs.copy()
                info["_final_obs"] = ended
                info["final_info"] = {k: v for k, v in info.items() if k not in ("final_obs", "_final_obs")}
                info["_final_info"] = ended
                obs[idx] = self.core.reset(idx)
                self._start_trails(idx)
        else:
            self._needs_reset = ended
        return obs, reward.astype(np.float64), terminated, truncated, info

    def _start_trails(self, idx: np.ndarray) -> None:
        if self.render_mode is not None:
            for i in idx:
                self._trails[i] = [self.core.world.uav_pos_n2[i].copy()]

    def snapshot(self, i: int = 0) -> dict:
        """Read-only ground truth of env i."""
        if not 0 <= i < self.num_envs:
            raise ValueError(f"env index must be in 0..{self.num_envs - 1}, got {i}")
        return self.core.world.snapshot(i)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from uavnav.sim import render as rd

        w = self.core.world
        vis = sensors.target_visible(w)
        rays = sensors.range_distances(w) / self.scenario.sensor_range if self.show_rays else None
        frames = []
        for i in range(self.num_envs):
            snap = dict(w.snapshot(i), sensor_range=self.scenario.sensor_range)
            frames.append(rd.to_array(rd.draw(snap, self._trails[i], None if rays is None else rays[i],
                                              not bool(vis[i]), caption=self.scenario.name)))
        return tuple(frames)


def vector_state(env: AirspaceVectorEnv) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, json-able meta) that restore ``env`` exactly with :func:`load_vector_state`."""
    arrays, rngs = env.core.world.state_dict()
    arrays = {"world." + k: v for k, v in arrays.items()}
    arrays["needs_reset"] = env._needs_reset.copy()
    return arrays, {"rng_states": rngs, "started": env._started, "num_envs": env.num_envs}


def load_vector_state(env: AirspaceVectorEnv, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Restore what :func:`vector_state` returned (trails for rendering are not restored)."""
    if meta.get("num_envs") != env.num_envs:
        raise ValueError(f"env state is for num_envs={meta.get('num_envs')}, this env has {env.num_envs}")
    env.core.world.load_state_dict({k[6:]: v for k, v in arrays.items() if k.startswith("world.")},
                                   meta["rng_states"])
    env._needs_reset = np.asarray(arrays["needs_reset"], dtype=bool).copy()
    env._started = bool(meta["started"])
