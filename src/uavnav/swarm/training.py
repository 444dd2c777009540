"""The swarm as a Gymnasium vector env of UAV rows, for the training loop: one network, every UAV's transitions.

:class:`SwarmVectorEnv` flies ``num_envs // num_uavs`` airspaces of ``num_uavs`` UAVs each on one
:class:`uavnav.swarm.core.SwarmAirspace` with ``respawn=True``, and shows them as ``num_envs`` rows (UAV u of
airspace i at row i * N + u), each row a single-UAV env to the learner (parameter sharing):

- **Respawn.** A UAV that terminates (target, wall, collision in training mode) respawns at once at a fresh start
  and target while its airspace flies on; at the airspace's frame limit every UAV still flying is truncated (a
  time-limit end, which bootstraps) and the airspace is reset. So every row flies every step.
- **Same-step autoreset**, as the native env's ``autoreset_mode="same_step"``: the returned observation of an ended
  row is its next episode's first; ``info["final_obs"]`` (rows valid where ``info["_final_obs"]``) its last, and
  ``info["episode_metrics"]`` (valid where ``info["_episode_metrics"]``) its indicators (the swarm's: the single
  env's and ``uav_collisions``).
- **Info.** (R,) arrays of the swarm's step keys (``collision``, ``reached``, ``out_of_bounds``, ``d_min``,
  ``d_obstacle``, ``d_target``, ``reward_avoid``, ``reward_acquire``, ``uav_collision``, ``d_uav``, ...) with
  Gymnasium's ``_key`` masks, ``respawned``; with ``share_range`` also ``shared_points`` (R, M, 2),
  ``shared_spread`` and ``shared_valid`` (R, M): the echoes delivered with each row's true next observation (the
  last one where a row ended).
- **The echoes of the current observations.** :meth:`SwarmVectorEnv.current_shared` gives the echoes that go with
  the observations the env last returned (None without ``share_range``): the delivered ones, none on a row's first
  frame (a reset or a respawn), as the swarm runner hands them to a policy in evaluation.
- **Seeds.** ``reset(seed=s)`` seeds airspace i with ``s + i`` (a list: one seed each), as the native env seeds
  env i; an airspace's respawns and resets go on with its own generator.
- **Labels.** :meth:`SwarmVectorEnv.label_world` is a World-compatible view of the rows (:class:`SwarmLabelView`)
  for ``uavnav.sim.lookahead.heading_clear``: each row's UAV among its airspace's obstacles and the other UAVs as
  bodies that hold the headings chosen this frame.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from uavnav.envs.core import check_actions
from uavnav.envs.single import observation_space
from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.sim.world import HEADINGS, NUM_HEADINGS, UNIT_HEADINGS, World, obstacle_motion
from uavnav.swarm.core import METRIC_KEYS, STEP_INFO_KEYS, SwarmAirspace
from uavnav.swarm.sharing import SHARED_INFO_KEYS, SharedEchoes, no_echoes, others


def check_rows(num_envs: Any, num_uavs: Any) -> int:
    """The airspaces of ``num_envs`` UAV rows of ``num_uavs`` UAVs each; ValueError naming ``num_envs`` unless it is
    a positive multiple of ``num_uavs``."""
    if isinstance(num_uavs, bool) or not isinstance(num_uavs, (int, np.integer)) or num_uavs < 1:
        raise ValueError(f"num_uavs must be an integer >= 1, got {num_uavs!r}")
    if (isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < num_uavs
            or num_envs % num_uavs):
        raise ValueError(f"num_envs (the UAV rows, --num-envs) must be a positive multiple of num_uavs={num_uavs} "
                         f"(one row per UAV of each airspace), got {num_envs!r}")
    return int(num_envs) // int(num_uavs)


def _masked(d: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k], out["_" + k] = v, mask
    return out


class SwarmVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` UAV rows: ``num_envs // num_uavs`` respawning airspaces of ``num_uavs`` UAVs (module doc)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 16, scenario: str | Scenario = "mixed", num_uavs: int = 4,
                 share_range: float | None = None, mode: str = "training", **overrides: Any) -> None:
        check_choice("mode", mode, MODES)
        e = check_rows(num_envs, num_uavs)
        self.scenario = make_scenario(scenario, **overrides)
        self.mode, self.num_envs, self.num_uavs, self.num_airspaces = mode, int(num_envs), int(num_uavs), e
        self.core = SwarmAirspace(self.scenario, e, self.num_uavs, mode, share_range=share_range, respawn=True)
        self.share_range = self.core.share_range
        self.render_mode = None
        self.single_observation_space = observation_space(self.scenario.num_sectors)
        self.single_action_space = gym.spaces.Discrete(NUM_HEADINGS)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._shared = self._no_echoes()
        self._started = False

    @property
    def world(self):
        """The underlying SwarmWorld (read it; do not mutate it); ``max_frames`` is the airspaces' frame limit."""
        return self.core.world

    def _no_echoes(self) -> SharedEchoes | None:
        if self.share_range is None:
            return None
        return no_echoes(self.num_airspaces, self.num_uavs, self.scenario.num_sectors).flat()

    def current_shared(self) -> SharedEchoes | None:
        """The echoes that go with the last returned observations, one row each (None without ``share_range``)."""
        return self._shared

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Every airspace starts anew (``seed``: airspace i gets ``seed + i``, or a list's entry i); (obs (R, S + 2),
        info with ``target_visible`` and ``d_target``)."""
        if options:
            raise ValueError(f"options: the swarm training env takes none, got {sorted(options)}")
        self.core.seed(seed)
        obs = self.core.reset(np.arange(self.num_airspaces)).reshape(self.num_envs, -1)
        self._shared = self._no_echoes()
        self._started = True
        d_target, _ = self.world.target_features()
        info = _masked({"target_visible": self.world.target_visible().reshape(-1), "d_target": d_target.reshape(-1)},
                       np.ones(self.num_envs, dtype=bool))
        return obs, info

    def step(self, actions: Any):
        """One frame of every row (see the module doc)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        r, e, n = self.num_envs, self.num_airspaces, self.num_uavs
        a = check_actions(actions, r).reshape(e, n)
        obs, reward, term, trunc, info = self.core.step(a)
        ended = (term | trunc).reshape(-1)
        out = _masked({k: np.asarray(info[k]).reshape(-1) for k in (*STEP_INFO_KEYS, "acted", "respawned")},
                      np.ones(r, dtype=bool))
        if ended.any():
            em = info["episode_metrics"]
            out["episode_metrics"] = _masked({k: em[k].reshape(-1) for k in METRIC_KEYS}, ended)
            out["_episode_metrics"] = ended
            out["final_obs"], out["_final_obs"] = info["final_obs"].reshape(r, -1).copy(), ended
        if self.share_range is not None:
            got = SharedEchoes(info["shared_points"], info["shared_spread"], info["shared_valid"]).flat()
            out.update(zip(SHARED_INFO_KEYS, (got.points, got.spread, got.valid)))
            self._shared = _blank_rows(got, ended)
        done = np.flatnonzero(~self.world.active_en.any(axis=1))     # airspaces at their frame limit
        if len(done):
            obs = obs.copy()
            obs[done] = self.core.reset(done)
        return obs.reshape(r, -1), reward.reshape(-1).astype(np.float64), term.reshape(-1), trunc.reshape(-1), out

    def label_world(self, actions: np.ndarray) -> SwarmLabelView:
        """The World-compatible view of the rows for the truth labels, the other UAVs holding ``actions`` (R,)."""
        return SwarmLabelView(self.world, actions)

    def run_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, JSON-able meta) that restore this env exactly with :meth:`load_run_state`."""
        arrays, rngs = self.core.state_dict()
        if self._shared is not None:
            arrays.update({"shared.points": self._shared.points, "shared.spread": self._shared.spread,
                           "shared.valid": self._shared.valid})
        meta = {"rng_states": rngs, "started": self._started, "num_envs": self.num_envs, "uavs": self.num_uavs}
        return arrays, meta

    def load_run_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """Restore what :meth:`run_state` returned."""
        if meta.get("num_envs") != self.num_envs or meta.get("uavs") != self.num_uavs:
            raise ValueError(f"env state is for num_envs={meta.get('num_envs')}, uavs={meta.get('uavs')}; this env "
                             f"has {self.num_envs} rows of {self.num_uavs} UAVs")
        self.core.load_state_dict(arrays, meta["rng_states"])
        if self.share_range is not None:
            self._shared = SharedEchoes(np.array(arrays["shared.points"]), np.array(arrays["shared.spread"]),
                                        np.array(arrays["shared.valid"], dtype=bool))
        self._started = bool(meta["started"])

    def close(self, **kwargs: Any) -> None:
        pass


def _blank_rows(echoes: SharedEchoes, rows: np.ndarray) -> SharedEchoes:
    """``echoes`` with nothing valid in the rows ``rows`` (a bool mask)."""
    if not rows.any():
        return echoes
    valid = echoes.valid & ~rows[:, None]
    return SharedEchoes(np.where(valid[..., None], echoes.points, np.nan), np.where(valid, echoes.spread, np.nan),
                        valid)


class SwarmLabelView:
    """The rows of a :class:`uavnav.swarm.world.SwarmWorld` as the single World's look-ahead reads them
    (``uavnav.sim.lookahead.heading_clear``): row i * N + u is UAV u of airspace i; its bodies are the airspace's M
    obstacles (moving as the world moves them, the episode's drift tape included), then the N - 1 other UAVs, discs
    of ``uav_radius`` that hold the headings ``actions`` chose this frame (straight on, through walls and targets;
    a UAV that has left is out of reach). A contact with one is the swarm's UAV contact (closest approach of the
    two segments <= 2 uav_radius, not already in contact)."""

    def __init__(self, world: Any, actions: np.ndarray) -> None:
        e, n, m, s = world.e, world.n, world.m, world.scenario
        self.scenario, self.n, self.m_obstacles, self.max_frames = s, e * n, m, world.max_frames
        self._air = np.repeat(np.arange(e), n)
        o = others(n)
        a = np.asarray(actions, dtype=np.int64).reshape(e, n)[:, o].reshape(self.n, n - 1)
        active = world.active_en[:, o].reshape(self.n, n - 1)
        far = 10.0 * (s.size + s.sensor_range)
        peers = np.where(active[..., None], world.uav_pos_en2[:, o].reshape(self.n, n - 1, 2), far)
        self._peer_step = np.where(active[..., None], s.uav_speed * UNIT_HEADINGS[a], 0.0)
        self.uav_pos_n2 = world.uav_pos_en2.reshape(self.n, 2).copy()
        self.target_pos_n2 = world.target_pos_en2.reshape(self.n, 2).copy()
        self.obs_pos_nm2 = np.concatenate([world.obs_pos_em2[self._air], peers], axis=1)
        self.obs_heading_nm = np.concatenate([world.obs_heading_em[self._air], HEADINGS[a]], axis=1)
        self.frame_n = world.frame_e[self._air].copy()
        self.obstacle_speed_m = world.obstacle_speed_m
        self.obstacle_radius_m = np.concatenate([world.obstacle_radius_m, np.full(n - 1, float(s.uav_radius))])
        self._drift = world.drift_etm

    def obstacles_next(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, headings) of the bodies after this frame, (R, M + N - 1, ...): the obstacles as
        the world moves them, the other UAVs one step along their held heading. Changes nothing."""
        m = self.m_obstacles
        t = np.minimum(self.frame_n, self.max_frames - 1)
        q1, vel, heading = obstacle_motion(self.scenario, self.obs_pos_nm2[:, :m], self.obs_heading_nm[:, :m],
                                           self._drift[self._air, t], self.obstacle_speed_m)
        return (np.concatenate([q1, self.obs_pos_nm2[:, m:] + self._peer_step], axis=1),
                np.concatenate([vel, self._peer_step], axis=1),
                np.concatenate([heading, self.obs_heading_nm[:, m:]], axis=1))

    swept_hits = World.swept_hits
    """The single World's swept contact test, with the radii of :attr:`obstacle_radius_m` (peers: ``uav_radius``)."""


__all__ = ["SwarmLabelView", "SwarmVectorEnv", "check_rows"]
