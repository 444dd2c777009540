"""The multi-UAV airspace as a PettingZoo ParallelEnv (one world of :class:`uavnav.swarm.core.SwarmAirspace`).

Agents ``uav_0`` ... ``uav_{N-1}``; each observes the single UAV's ``num_sectors + 2`` numbers and flies one of the
16 headings. ``step`` takes one action for every agent in ``env.agents`` and returns dicts over those agents; an
agent whose episode ends (terminated or truncated) is then removed from ``env.agents`` (PettingZoo's semantics).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from uavnav.envs.core import check_actions
from uavnav.envs.single import observation_space, python_scalar
from uavnav.sim.scenarios import MODES, Scenario, check_choice, make_scenario
from uavnav.sim.world import NUM_HEADINGS
from uavnav.swarm.core import SwarmAirspace, metrics_of
from uavnav.swarm.sharing import SHARED_INFO_KEYS, check_share_range

__all__ = ["SwarmParallelEnv", "agent_name", "check_share_range"]


def agent_name(u: int) -> str:
    """The agent id of UAV u: ``uav_{u}``."""
    return f"uav_{u}"


class SwarmParallelEnv(ParallelEnv):
    """N UAVs in one airspace of a scenario (see :mod:`uavnav.swarm.core` for the semantics).

    Args:
        scenario: preset name, a path to a TOML file, or a Scenario.
        num_uavs: UAVs in the airspace (>= 1; 1 flies exactly as ``uavnav/Airspace-v0``).
        mode: 'training' (a collision ends that UAV's episode) or 'validation' (collisions are counted only).
        share_range: metres within which UAVs share their echoes (None = no sharing, inf = all): each agent's info
            then holds ``shared_points`` (M, 2), ``shared_spread`` (M,), ``shared_valid`` (M,), the other UAVs'
            echoes of the previous frame (:mod:`uavnav.swarm.sharing`; none at the reset).
        **overrides: any Scenario field, validated.
    """

    metadata = {"name": "uavnav_swarm_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: str | Scenario = "mixed", num_uavs: int = 4, mode: str = "training",
                 share_range: float | None = None, **overrides: Any) -> None:
        check_choice("mode", mode, MODES)
        self.scenario = make_scenario(scenario, **overrides)
        self.share_range = check_share_range(share_range)
        self.core = SwarmAirspace(self.scenario, 1, num_uavs, mode, share_range=self.share_range)
        self.mode, self.num_uavs, self.render_mode = mode, self.core.num_uavs, None
        self.possible_agents = [agent_name(u) for u in range(self.num_uavs)]
        self.agents: list[str] = []
        self._index = {a: u for u, a in enumerate(self.possible_agents)}
        self.observation_spaces = {a: observation_space(self.scenario.num_sectors) for a in self.possible_agents}
        self.action_spaces = {a: gym.spaces.Discrete(NUM_HEADINGS) for a in self.possible_agents}
        self._started = False

    @property
    def world(self):
        """The underlying one-world SwarmWorld (read it; do not mutate it)."""
        return self.core.world

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self.observation_spaces[self._agent(agent)]

    def action_space(self, agent: str) -> gym.spaces.Discrete:
        return self.action_spaces[self._agent(agent)]

    def _agent(self, agent: Any) -> str:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; the agents are uav_0 ... uav_{self.num_uavs - 1}")
        return agent

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """A new episode: every UAV back in ``agents``. ``seed`` seeds the world's generator (None: go on with it);
        ``options`` (a dict or None) has no keys in use yet and is ignored."""
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {options!r}")
        if seed is not None:
            self.core.seed([seed])
        obs = self.core.reset([0])[0]
        self.agents = list(self.possible_agents)
        self._started = True
        w = self.world
        d_target, _ = w.target_features()
        d_min = w.range_distances().min(axis=-1)
        d_obstacle, d_uav = w.clearances()
        vis = w.target_visible()
        infos = {a: {"target_visible": bool(vis[0, u]), "d_target": float(d_target[0, u]),
                     "d_min": float(d_min[0, u]), "d_obstacle": float(d_obstacle[0, u]), "d_uav": float(d_uav[0, u])}
                 for u, a in enumerate(self.agents)}
        if self.share_range is not None:
            m = (self.num_uavs - 1) * self.scenario.num_sectors
            for info in infos.values():
                info.update(shared_points=np.full((m, 2), np.nan), shared_spread=np.full(m, np.nan),
                            shared_valid=np.zeros(m, dtype=bool))
        return {a: obs[u].copy() for u, a in enumerate(self.agents)}, infos

    def _actions(self, actions: Any) -> np.ndarray:
        """The (1, N) heading indices of a step's action dict; ValueError naming the agent on any bad entry."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: heading index}}, got {type(actions).__name__}")
        alive = set(self.agents)
        out = np.zeros((1, self.num_uavs), dtype=np.int64)
        for agent, action in actions.items():
            u = self._index[self._agent(agent)]
            if agent not in alive:
                raise ValueError(f"action for {agent}, which has left the episode (terminated or truncated); "
                                 f"act only for env.agents = {self.agents}")
            try:
                out[0, u] = check_actions(action, 1)[0]
            except ValueError as e:
                raise ValueError(f"action for {agent}: {e}") from None
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}: every agent in env.agents needs one")
        return out

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self._started or not self.agents:
            raise RuntimeError("no UAV is in the episode (it has ended or never started): call reset() first")
        a = self._actions(actions)
        obs, reward, term, trunc, info = self.core.step(a)
        flying = list(self.agents)
        metrics = self.core.episode_metrics() if (term | trunc).any() else None
        out_obs, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in flying:
            u = self._index[agent]
            out_obs[agent] = obs[0, u]
            rewards[agent] = float(reward[0, u])
            terminations[agent], truncations[agent] = bool(term[0, u]), bool(trunc[0, u])
            infos[agent] = {k: python_scalar(v[0, u]) for k, v in info.items()
                            if k != "acted" and k not in SHARED_INFO_KEYS}
            infos[agent].update({k: info[k][0, u].copy() for k in SHARED_INFO_KEYS if k in info})
            if term[0, u] or trunc[0, u]:
                infos[agent]["episode_metrics"] = metrics_of(metrics, 0, u)
        self.agents = [agent for agent in flying if not (terminations[agent] or truncations[agent])]
        return out_obs, rewards, terminations, truncations, infos

    def snapshot(self) -> dict:
        """Read-only ground truth of the airspace (:meth:`uavnav.swarm.world.SwarmWorld.snapshot`)."""
        return self.world.snapshot(0)

    def close(self) -> None:
        pass
