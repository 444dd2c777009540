"""What an agent knows about its env, and how it turns the sensor numbers into network input.

The observation is ``num_sectors`` rangefinder readings then the target's distance and bearing
(18 numbers at the paper's 16 sectors). An agent is built for one width, ``EnvSpec.obs_dim``, read
from the scenario (``from_scenario``) and saved in its checkpoint; :func:`check_obs_width` raises a
ValueError naming ``num_sectors`` when an env's observation has another width.

``target_memory`` (a config field, on by default for every algorithm): while the target is covered
(GPS loss: target distance == -1) the two target features are replaced by the target dead-reckoned from its
last seen offset and the UAV's own flown headings at its known speed, exactly as
``planners/greedy.py`` does. It uses only what the UAV knows (what it saw, what it commanded). Before
the target was ever seen the covered features stay (-1, 0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from uavnav.sim.sensors import BEARING, OBS_SIZE, num_sectors_of, obs_size, target_bearing_of, target_distance_of
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS

OBS_DIM = OBS_SIZE
"""The observation width at the paper's 16 sectors (18): :data:`uavnav.sim.sensors.OBS_SIZE`."""


@dataclass(frozen=True)
class EnvSpec:
    """The numbers of the env an agent is built for (saved with the agent)."""

    obs_dim: int = OBS_DIM
    """Observation size: num_sectors rangefinder readings + target distance + bearing (18 = the paper)."""
    n_actions: int = NUM_HEADINGS
    """Number of headings."""
    uav_speed: float = 5.0
    """Metres the UAV flies per frame (for dead reckoning)."""
    diagonal: float = 500.0 * math.sqrt(2.0)
    """Airspace diagonal, metres (obs[num_sectors] = d_target / diagonal)."""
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
        return cls(obs_dim=obs_size(s.num_sectors), uav_speed=float(s.uav_speed), diagonal=float(s.diagonal),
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

    @property
    def num_sectors(self) -> int:
        """Rangefinder sectors of the observation (obs_dim - 2; 16 = the paper)."""
        return num_sectors_of(self.obs_dim)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)


def check_obs_width(spec: EnvSpec, width: int, what: str = "the env") -> None:
    """Raise ValueError unless observations of ``width`` numbers fit an agent built for ``spec``."""
    width = int(width)
    if width != spec.obs_dim:
        raise ValueError(f"the agent was built for {spec.obs_dim} observation numbers (num_sectors={spec.num_sectors}) "
                         f"but {what} gives {width} (num_sectors={num_sectors_of(width)}); use a scenario with "
                         f"num_sectors={spec.num_sectors} or train a new agent")


def env_obs_width(env: Any) -> int | None:
    """The observation width of an env (single or vector), a Scenario, or None if it has none."""
    from uavnav.sim.scenarios import Scenario

    if isinstance(env, Scenario):
        return obs_size(env.num_sectors)
    space = getattr(env, "single_observation_space", None)
    if space is None:
        space = getattr(env, "observation_space", None)
    shape = getattr(space, "shape", None)
    if shape:
        return int(shape[-1])
    return None


def seen_offset(obs: np.ndarray, diagonal: float) -> tuple[np.ndarray, np.ndarray]:
    """(visible (N,), offset to the target in metres (N, 2), NaN where covered) from the sensors."""
    dist = target_distance_of(obs)                         # the last two columns, whatever num_sectors is
    visible = dist >= 0.0
    d = dist.astype(np.float64) * diagonal
    b = target_bearing_of(obs).astype(np.float64) * np.pi
    off = np.stack([d * np.cos(b), d * np.sin(b)], axis=1)
    off[~visible] = np.nan
    return visible, off


def network_input(obs: np.ndarray, memory_n2: np.ndarray, spec: EnvSpec,
                  target_memory: bool) -> tuple[np.ndarray, np.ndarray]:
    """(float32 network input (N, obs_dim), target offset now (N, 2), NaN if never seen).

    ``memory_n2`` is the dead-reckoned offset carried in the agent's state (NaN: none yet).
    """
    obs = np.asarray(obs, dtype=np.float32)
    visible, seen = seen_offset(obs, spec.diagonal)
    offset = np.where(visible[:, None], seen, memory_n2)
    if not target_memory:
        return obs, offset
    use = ~visible & np.isfinite(offset[:, 0])
    if not use.any():
        return obs, offset
    x = obs.copy()
    o = offset[use]
    x[use, -2] = np.minimum(np.hypot(o[:, 0], o[:, 1]) / spec.diagonal, 1.0)
    x[use, -1] = np.arctan2(o[:, 1], o[:, 0]) / np.pi
    return x, offset


BEARING_ENCODINGS = ("angle", "cos_sin")
"""How the baselines' network input carries the target bearing (``bearing_encoding``, DQN family and DRQN):
"angle" = the sensor's bearing / pi (jumps from +1 to -1 at +-pi), "cos_sin" = (cos b, sin b) in its place
(continuous; one number wider; (0, 0) while the target was never seen)."""


def input_width(obs_dim: int, bearing_encoding: str = "angle") -> int:
    """Network input width of one frame under ``bearing_encoding`` (obs_dim, or obs_dim + 1 for cos_sin)."""
    return int(obs_dim) + (1 if bearing_encoding == "cos_sin" else 0)


def encode_bearing(x_n: np.ndarray, bearing_encoding: str = "angle") -> np.ndarray:
    """The network input ``x_n`` (N, obs_dim) with the bearing (last column, angle / pi) encoded.

    "angle": unchanged. "cos_sin": (N, obs_dim + 1), the last column replaced by cos b and sin b, both 0
    where the target distance column is negative (covered and never seen).
    """
    if bearing_encoding == "angle":
        return x_n
    if bearing_encoding != "cos_sin":
        raise ValueError(f"bearing_encoding must be one of {', '.join(BEARING_ENCODINGS)}, got {bearing_encoding!r}")
    x = np.asarray(x_n, dtype=np.float32)
    b = target_bearing_of(x).astype(np.float64) * np.pi
    known = target_distance_of(x) >= 0.0
    cs = np.where(known[:, None], np.stack([np.cos(b), np.sin(b)], axis=1), 0.0).astype(np.float32)
    return np.concatenate([x[:, :BEARING], cs], axis=1)


PROXIMITIES = ("sensors", "obstacles")
"""Closeness term of the baselines' learning reward (``proximity``): "sensors" = the env's reward as it is (the
nearest reading, walls included), "obstacles" = the same term on the nearest obstacle surface (``d_obstacle``),
walls keeping only their boundary penalty (as Layered-RQN's ``avoid_proximity``)."""


def learning_reward(reward_n: np.ndarray, info: dict, spec: EnvSpec, proximity: str = "sensors") -> np.ndarray:
    """The env's reward with its closeness term measured as ``proximity`` says (float64, (N,))."""
    r = np.asarray(reward_n, dtype=np.float64)
    if proximity == "sensors":
        return r
    if proximity != "obstacles":
        raise ValueError(f"proximity must be one of {', '.join(PROXIMITIES)}, got {proximity!r}")

    def closeness(d: Any) -> np.ndarray:
        return spec.alpha * (1.0 - np.minimum(np.asarray(d, dtype=np.float64) / spec.sensor_range, 1.0)) ** spec.beta

    return r + closeness(info["d_min"]) - closeness(info["d_obstacle"])


def fly(offset_n2: np.ndarray, actions_n: np.ndarray, spec: EnvSpec) -> np.ndarray:
    """The target offset after flying ``actions_n`` for one frame (dead reckoning)."""
    return offset_n2 - spec.uav_speed * UNIT_HEADINGS[np.asarray(actions_n, dtype=np.int64)]
