"""`uavnav/Airspace-v0`: one UAV mission as a Gymnasium Env (a batched Airspace of one world)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from uavnav.envs.core import Airspace, check_actions, metrics_of
from uavnav.sim import sensors
from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.sim.world import NUM_HEADINGS

RENDER_MODES = ("human", "rgb_array")


def observation_space(num_sectors: int = sensors.NUM_SECTORS) -> gym.spaces.Box:
    """num_sectors + 2 float32 numbers (18 at the paper's 16): the readings in [0, 1], then target
    distance in [-1, 1] (-1: covered) and bearing/pi."""
    return gym.spaces.Box(low=-1.0, high=1.0, shape=(sensors.obs_size(num_sectors),), dtype=np.float32)


def check_render_mode(render_mode: str | None) -> None:
    """Raise ValueError for a render mode other than None, 'human' or 'rgb_array'."""
    if render_mode is not None:
        check_choice("render_mode", render_mode, RENDER_MODES)


def check_options(options: dict | None, allowed: tuple[str, ...] = ()) -> dict:
    """Reset options must be None or a dict with known keys."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict or None, got {options!r}")
    for k in options:
        if k not in allowed:
            raise ValueError(f"unknown reset option {k!r}; allowed: {', '.join(allowed) or 'none'}")
    return options


class AirspaceEnv(gym.Env):
    """The UAV flies one of 16 headings each frame towards a target among drifting obstacles.

    Args:
        scenario: preset name ('convergence', 'mixed', 'fast'), a path to a TOML file, or a Scenario.
        mode: 'training' (collisions end the episode) or 'validation' (they are counted only).
        render_mode: None, 'rgb_array' or 'human'.
        show_rays: draw the rangefinder rays in rendered frames.
        **overrides: any Scenario field (and ``obstacle_speed``), validated.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 20}

    def __init__(self, scenario: str | Scenario = "mixed", mode: str = "training",
                 render_mode: str | None = None, show_rays: bool = True, **overrides: Any) -> None:
        check_choice("mode", mode, MODES)
        check_render_mode(render_mode)
        self.scenario = make_scenario(scenario, **overrides)
        self.mode = mode
        self.render_mode = render_mode
        self.show_rays = bool(show_rays)
        self.core = Airspace(self.scenario, 1, mode)
        self.observation_space = observation_space(self.scenario.num_sectors)
        self.action_space = gym.spaces.Discrete(NUM_HEADINGS)
        self._obs: np.ndarray | None = None
        self._done = True
        self._trail: list[np.ndarray] = []
        self._window = None

    @property
    def world(self):
        """The underlying one-world World (read it; do not mutate it)."""
        return self.core.world

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        check_options(options)
        super().reset(seed=seed)
        self.core.world.rngs[0] = self.np_random  # the episode tape comes from Gymnasium's generator
        obs = self.core.reset(np.array([0]))[0]
        self._obs, self._done = obs, False
        self._trail = [self.core.world.uav_pos_n2[0].copy()]
        d_target, _ = sensors.target_features(self.core.world)
        info = {"target_visible": bool(sensors.target_visible(self.core.world)[0]),
                "d_target": float(d_target[0]),
                "d_min": float(sensors.range_distances(self.core.world).min()),
                "d_obstacle": float(sensors.obstacle_clearance(self.core.world)[0])}
        if self.render_mode == "human":
            self.render()
        return obs.copy(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        a = check_actions(action, 1)
        obs, reward, term, trunc, info_n = self.core.step(a)
        info: dict[str, Any] = {k: python_scalar(v[0]) for k, v in info_n.items()}
        terminated, truncated = bool(term[0]), bool(trunc[0])
        if terminated or truncated:
            info["episode_metrics"] = metrics_of(self.core.episode_metrics(), 0)
            self._done = True
        self._obs = obs[0]
        self._trail.append(self.core.world.uav_pos_n2[0].copy())
        if self.render_mode == "human":
            self.render()
        return obs[0].copy(), float(reward[0]), terminated, truncated, info

    def snapshot(self) -> dict:
        """Read-only ground truth (keys in DESIGN.md)."""
        return self.core.world.snapshot(0)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from uavnav.sim import render as rd

        surf = self._draw()
        if self.render_mode == "rgb_array":
            return rd.to_array(surf)
        if self._window is None:
            self._window = rd.Window(surf.get_width(), self.metadata["render_fps"])
        self._window.show(surf)
        return None

    def sketch(self) -> Callable[[], np.ndarray]:
        """This frame as ``render()`` in ``rgb_array`` mode draws it, drawn when called: what the drawing reads is
        copied now (a tenth of a step), the drawing (more than a step) waits until the caller knows it needs the
        frame, e.g. the last frames of an episode whose length it does not know yet."""
        from uavnav.sim import render as rd

        args = self._frame()
        trail, n = args[1], len(args[1])          # the trail only grows (a reset starts a new list)

        def drawn() -> np.ndarray:
            return rd.to_array(rd.draw(args[0], trail[:n], *args[2:], caption=self.scenario.name))

        return drawn

    def _frame(self) -> tuple[dict, list[np.ndarray], np.ndarray | None, bool]:
        """(snapshot with the sensor range, trail, rangefinder readings or None, target covered): what a drawing
        of this frame reads."""
        snap = dict(self.snapshot(), sensor_range=self.scenario.sensor_range)
        readings = None
        if self.show_rays:
            readings = sensors.range_distances(self.core.world)[0] / self.scenario.sensor_range
        covered = not bool(sensors.target_visible(self.core.world)[0])
        return snap, self._trail, readings, covered

    def _draw(self):
        from uavnav.sim import render as rd

        snap, trail, readings, covered = self._frame()
        return rd.draw(snap, trail, readings, covered, caption=self.scenario.name)

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


def python_scalar(v: Any) -> Any:
    """A numpy scalar as the Python bool, int or float it holds (anything else as it is): an info value."""
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v
