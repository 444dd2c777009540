"""What an agent knows about its env, and how it turns the 18 sensor numbers into network input.

``target_memory`` (a config field, on by default for every algorithm): while the target is covered
(GPS loss: obs[16] == -1) the two target features are replaced by the target dead-reckoned from its
last seen offset and the UAV's own flown headings at its known speed, exactly as
``planners/greedy.py`` does. It uses only what the UAV knows (what it saw, what it commanded). Before
the target was ever seen the covered features stay (-1, 0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS

OBS_DIM = NUM_HEADINGS + 2


@dataclass(frozen=True)
class EnvSpec:
    """The numbers of the env an agent is built for (saved with the agent)."""

    obs_dim: int = OBS_DIM
    """Observation size (16 rangefinder sectors + target distance + bearing)."""
    n_actions: int = NUM_HEADINGS
    """Number of headings."""
    uav_speed: float = 5.0
    """Metres the UAV flies per frame (for dead reckoning)."""
    diagonal: float = 500.0 * math.sqrt(2.0)
    """Airspace diagonal, metres (obs[16] = d_target / diagonal)."""
    max_frames: int = 100
    """Training-mode frame limit (episode length bound, for per-episode buffers)."""
    scenario: str = ""
    """Scenario the agent was built for (informational)."""
    sensor_range: float = 100.0
    """Rangefinder range, metres (for rewards an agent rebuilds from info distances)."""
    alpha: float = 4.0
    """The scenario's avoid reward scale (reward_avoid = -alpha * closeness^beta - penalties)."""
    beta: float = 2.0
    """The scenario's avoid reward exponent."""

    @classmethod
    def from_scenario(cls, scenario: Any = "convergence", **overrides: Any) -> EnvSpec:
        """The spec of a scenario name / TOML path / Scenario (with overrides)."""
        from uavnav.sim.scenarios import make_scenario

        s = make_scenario(scenario, **overrides)
        return cls(uav_speed=float(s.uav_speed), diagonal=float(s.diagonal),
                   max_frames=int(s.max_frames_training), scenario=s.name,
                   sensor_range=float(s.sensor_range), alpha=float(s.alpha), beta=float(s.beta))

    @classmethod
    def coerce(cls, spec: Any) -> EnvSpec:
        """Accept an EnvSpec, a dict, a scenario name/Scenario, or an env with ``.scenario``."""
        if spec is None:
            return cls.from_scenario("convergence")
        if isinstance(spec, EnvSpec):
            return spec
        if isinstance(spec, dict):
            known = set(cls.__dataclass_fields__)
            unknown = sorted(set(spec) - known)
            if unknown:
                raise ValueError(f"unknown env_spec key(s): {', '.join(unknown)}")
            return cls(**spec)
        scen = getattr(getattr(spec, "unwrapped", spec), "scenario", None)
        if scen is not None and not isinstance(spec, str):
            return cls.from_scenario(scen)
        return cls.from_scenario(spec)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)


def seen_offset(obs_n18: np.ndarray, diagonal: float) -> tuple[np.ndarray, np.ndarray]:
    """(visible (N,), offset to the target in metres (N, 2), NaN where covered) from the sensors."""
    visible = obs_n18[:, 16] >= 0.0
    d = obs_n18[:, 16].astype(np.float64) * diagonal
    b = obs_n18[:, 17].astype(np.float64) * np.pi
    off = np.stack([d * np.cos(b), d * np.sin(b)], axis=1)
    off[~visible] = np.nan
    return visible, off


def network_input(obs_n18: np.ndarray, memory_n2: np.ndarray, spec: EnvSpec,
                  target_memory: bool) -> tuple[np.ndarray, np.ndarray]:
    """(float32 network input (N, 18), target offset now (N, 2), NaN if never seen).

    ``memory_n2`` is the dead-reckoned offset carried in the agent's state (NaN: none yet).
    """
    obs = np.asarray(obs_n18, dtype=np.float32)
    visible, seen = seen_offset(obs, spec.diagonal)
    offset = np.where(visible[:, None], seen, memory_n2)
    if not target_memory:
        return obs, offset
    use = ~visible & np.isfinite(offset[:, 0])
    if not use.any():
        return obs, offset
    x = obs.copy()
    o = offset[use]
    x[use, 16] = np.minimum(np.hypot(o[:, 0], o[:, 1]) / spec.diagonal, 1.0)
    x[use, 17] = np.arctan2(o[:, 1], o[:, 0]) / np.pi
    return x, offset


def fly(offset_n2: np.ndarray, actions_n: np.ndarray, spec: EnvSpec) -> np.ndarray:
    """The target offset after flying ``actions_n`` for one frame (dead reckoning)."""
    return offset_n2 - spec.uav_speed * UNIT_HEADINGS[np.asarray(actions_n, dtype=np.int64)]
