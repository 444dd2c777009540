"""The batched swarm episode logic: E worlds x N UAVs, each UAV with the single UAV's rewards, ends and indicators.

:class:`SwarmAirspace` is the vectorised swarm (``num_envs`` worlds, partial resets by index) and the engine of the
PettingZoo face (:mod:`uavnav.swarm.parallel`, one world). Per UAV, everything is as in
:class:`uavnav.envs.core.Airspace`, with the other UAVs as bodies:

- the rangefinder, ``d_min`` and the avoid reward see the other active UAVs like obstacles;
- a UAV-UAV contact is a collision for both: it costs ``collision_penalty``, sets ``info["collision"]``, ends the
  UAV's episode in training mode and spoils its success, but is counted apart (``uav_collisions``; the metric
  ``collisions`` stays the obstacle collisions, as the single env's);
- a UAV ends (terminated) when it reaches its target or touches the wall, and in training mode also at any
  collision; all UAVs still flying at the frame limit are truncated. A UAV that ended leaves the episode: it is
  no longer a body and its rows read reward 0, terminated = truncated = False from then on (``info["acted"]``
  tells which rows flew this frame). Validation mode counts collisions and flies on, as the single env does.
- with ``share_range`` set (metres, ``inf`` = all), each step's info also holds the echoes the other UAVs sensed
  one frame earlier (:mod:`uavnav.swarm.sharing`): the echoes sensed after frame t (or at the reset, frame 0) are
  delivered in the info of step t + 1 as ``shared_points`` (E, N, M, 2), relative to the receiver's position after
  step t + 1, ``shared_spread`` (E, N, M) and ``shared_valid`` (E, N, M), to the UAVs that flew step t + 1. A reset
  delivers none. With ``share_range=None`` (the default) the info has no such keys and nothing is computed.
- with ``respawn=True`` (the training airspaces; default False, the episodic airspace above): a UAV that terminates
  (target, wall, or a collision in training mode) before the frame limit respawns in the same step
  (:meth:`uavnav.swarm.world.SwarmWorld.respawn`: a fresh start and target drawn as at the reset, apart from the
  UAVs flying now, the obstacles' spawn clearance from the new start), and its row of the returned observations is
  its new episode's first; the airspace flies on to its frame limit, where every UAV still flying is truncated and
  the airspace waits for ``reset``. A step in which any UAV ended adds ``final_obs`` (E, N, S + 2: every row's
  observation before the respawns, the ended UAVs' last) and ``episode_metrics`` (the ended episodes' indicators,
  (E, N) each, read before the respawns); every step adds ``respawned`` (E, N). A respawned UAV covers its target
  from its own frames flown. The echoes it sensed in its last frame are still sent (delivered next step, relative
  to each receiver's position then); the echoes delivered to it in the next step are those sensed in the frame it
  ended, moved to its new position (the share-range test used its old one).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.envs.core import check_actions
from uavnav.sim.scenarios import Scenario
from uavnav.swarm.sharing import SharedEchoes, check_share_range, delay, no_echoes, shared_echoes
from uavnav.swarm.world import SwarmWorld

METRIC_KEYS = ("collisions", "uav_collisions", "path_length", "mutations", "reached", "success", "frames")
"""Per-UAV indicators: the single env's (``uavnav.envs.core.METRIC_KEYS``) and ``uav_collisions``."""
STEP_INFO_KEYS = ("collision", "reached", "out_of_bounds", "target_visible", "d_min", "d_obstacle", "d_target",
                  "reward_avoid", "reward_acquire", "collisions_in_frame", "uav_collision", "uav_collisions_in_frame",
                  "d_uav")
"""Per-UAV step info: the single env's keys (``d_obstacle`` the nearest body, obstacle or UAV) and the UAV ones."""


class SwarmAirspace:
    """E episodes of one scenario with N UAVs each: world + sensors + rewards + ends + indicators."""

    def __init__(self, scenario: Scenario, num_envs: int = 1, num_uavs: int = 1, mode: str = "training",
                 share_range: float | None = None, respawn: bool = False) -> None:
        self.share_range = check_share_range(share_range)
        if not isinstance(respawn, (bool, np.bool_)):
            raise ValueError(f"respawn must be True or False, got {respawn!r}")
        self.respawn = bool(respawn)
        self.world = SwarmWorld(scenario, num_envs, num_uavs, mode)
        self.world.uav_clock = self.respawn
        self.scenario, self.mode = scenario, mode
        self.num_envs, self.num_uavs = self.world.e, self.world.n
        self.max_frames = self.world.max_frames
        self._pending = no_echoes(self.num_envs, self.num_uavs, scenario.num_sectors)
        """The echoes sensed after the last frame, relative to the receivers at ``_sent_from`` (delivered next)."""
        self._sent_from = np.zeros((self.num_envs, self.num_uavs, 2))

    @property
    def active(self) -> np.ndarray:
        """(E, N) bool: the UAVs still in their episode (a copy)."""
        return self.world.active_en.copy()

    def seed(self, seed: int | list[int | None] | None) -> None:
        """Seed world i with ``seed + i`` (an int), or each world with its own entry of a list (None: entropy)."""
        if seed is None:
            return
        seeds = [int(seed) + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be an int or a list of {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0):
                raise ValueError(f"seed must be a non-negative integer or None, got {s!r}")
            self.world.seed(i, None if s is None else int(s))

    def reset(self, indices: np.ndarray | list[int]) -> np.ndarray:
        """Start new episodes in worlds ``indices``; returns their observations (len(indices), N, S + 2)."""
        idx = np.asarray(indices, dtype=np.int64)
        self.world.reset(idx)
        obs = self.world.observe(rows=idx)
        if self.share_range is not None:
            sent = shared_echoes(self.world, obs[..., :self.scenario.num_sectors], self.share_range, rows=idx)
            for mine, new in zip((self._pending.points, self._pending.spread, self._pending.valid),
                                 (sent.points, sent.spread, sent.valid)):
                mine[idx] = new
            self._sent_from[idx] = self.world.uav_pos_en2[idx]
        return obs

    def _share(self, obs: np.ndarray, acted: np.ndarray) -> SharedEchoes:
        """The echoes delivered in this step's info (sensed after the previous frame, for the UAVs that flew this
        one), and this frame's echoes kept for the next step (while ``world.active_en`` is still ``acted``)."""
        w = self.world
        out = delay(self._pending, self._sent_from, w.uav_pos_en2, acted)
        self._pending = shared_echoes(w, obs[..., :self.scenario.num_sectors], self.share_range)
        self._sent_from = w.uav_pos_en2.copy()
        return out

    def observe(self) -> np.ndarray:
        """Current (E, N, S + 2) observations."""
        return self.world.observe()

    def step(self, actions_en: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """One frame everywhere: (obs (E, N, S + 2), reward (E, N), terminated (E, N), truncated (E, N), info of
        (E, N) arrays). Actions of UAVs that left are ignored; the UAVs that end leave (see the module doc)."""
        s, w = self.scenario, self.world
        a = check_actions(np.asarray(actions_en).reshape(-1), self.num_envs * self.num_uavs)
        acted = w.active_en.copy()
        ev = w.step(a.reshape(self.num_envs, self.num_uavs))
        dist = w.range_distances(only=acted)       # the UAVs that left are not sensed (their rows are not read)
        obs = w.observe(dist)
        d_min = dist.min(axis=-1)
        d_obstacle, d_uav = w.clearances()
        d_target, _ = w.target_features()
        closeness = 1.0 - np.minimum(d_min / s.sensor_range, 1.0)
        events = ev.collisions + ev.uav_collisions
        reward_avoid = (-s.alpha * closeness ** s.beta - s.collision_penalty * events
                        - s.boundary_penalty * ev.out_of_bounds)
        heading_error = w.uav_heading_en - ev.bearing_before
        reward_acquire = (s.rho * np.cos(heading_error) * np.exp(-s.sigma * d_target / s.diagonal)
                          + s.reach_bonus * ev.reached)
        collision = events > 0
        ends = collision | ev.reached | ev.out_of_bounds if self.mode == "training" else ev.reached | ev.out_of_bounds
        terminated = ends & acted
        truncated = acted & ~terminated & (w.frame_e[:, None] >= self.max_frames)
        shared = None if self.share_range is None else self._share(obs, acted)
        w.active_en = acted & ~(terminated | truncated)
        info = {
            "acted": acted, "collision": collision, "collisions_in_frame": ev.collisions,
            "uav_collision": ev.uav_collisions > 0, "uav_collisions_in_frame": ev.uav_collisions,
            "reached": ev.reached.copy(), "out_of_bounds": ev.out_of_bounds, "target_visible": w.target_visible(),
            "d_min": d_min, "d_obstacle": d_obstacle, "d_uav": d_uav, "d_target": d_target,
            "reward_avoid": np.where(acted, reward_avoid, 0.0), "reward_acquire": np.where(acted, reward_acquire, 0.0),
        }
        if shared is not None:
            info.update(shared_points=shared.points, shared_spread=shared.spread, shared_valid=shared.valid)
        if self.respawn:
            obs = self._respawn(obs, terminated, truncated, info)
        return obs, np.where(acted, reward_avoid + reward_acquire, 0.0), terminated, truncated, info

    def _respawn(self, obs: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                 info: dict[str, Any]) -> np.ndarray:
        """``respawn=True``: the UAVs that terminated before the frame limit start again (their rows of ``obs``
        become the new episodes' first observations); ``final_obs``, ``episode_metrics`` and ``respawned`` go
        into ``info``."""
        w = self.world
        again = terminated & (w.frame_e[:, None] < self.max_frames)
        info["respawned"] = again
        if not (terminated | truncated).any():
            return obs
        info["final_obs"] = obs.copy()
        info["episode_metrics"] = self.episode_metrics()
        if not again.any():
            return obs
        for i, u in zip(*np.nonzero(again)):
            w.respawn(int(i), int(u))
        rows = np.flatnonzero(again.any(axis=1))
        obs = obs.copy()
        obs[rows] = np.where(again[rows][..., None], w.observe(rows=rows), obs[rows])
        return obs

    def state_dict(self) -> tuple[dict[str, np.ndarray], list[dict]]:
        """(arrays, generator states) that restore this airspace exactly (:meth:`load_state_dict`): the world's and
        the echoes waiting to be delivered."""
        arrays, rngs = self.world.state_dict()
        arrays = {f"world.{k}": v for k, v in arrays.items()}
        arrays.update({"pending.points": self._pending.points, "pending.spread": self._pending.spread,
                       "pending.valid": self._pending.valid, "sent_from": self._sent_from})
        return {k: np.array(v) for k, v in arrays.items()}, rngs

    def load_state_dict(self, arrays: dict[str, np.ndarray], rng_states: list[dict]) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.world.load_state_dict({k[6:]: v for k, v in arrays.items() if k.startswith("world.")}, rng_states)
        self._pending = SharedEchoes(np.array(arrays["pending.points"]), np.array(arrays["pending.spread"]),
                                     np.array(arrays["pending.valid"], dtype=bool))
        self._sent_from = np.array(arrays["sent_from"], dtype=np.float64)

    def episode_metrics(self) -> dict[str, np.ndarray]:
        """Indicators of the current episodes so far, (E, N) each: CN (obstacles), UAV collisions, PL, MN, reached,
        success (reached without any collision), frames flown."""
        w = self.world
        return {
            "collisions": w.collisions_en.copy(),
            "uav_collisions": w.uav_collisions_en.copy(),
            "path_length": w.path_length_en.copy(),
            "mutations": w.mutations_en.copy(),
            "reached": w.reached_en.copy(),
            "success": w.reached_en & (w.collisions_en == 0) & (w.uav_collisions_en == 0),
            "frames": w.frames_en.copy(),
        }


def metrics_of(all_metrics: dict[str, np.ndarray], i: int, u: int) -> dict[str, Any]:
    """UAV u of world i's indicators as plain Python values."""
    out: dict[str, Any] = {}
    for k in METRIC_KEYS:
        v = all_metrics[k][i, u]
        out[k] = bool(v) if v.dtype == bool else float(v) if k == "path_length" else int(v)
    return out
