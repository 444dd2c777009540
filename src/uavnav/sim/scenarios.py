"""Named scenario presets and validated overrides (the typed config of the airspace).

A :class:`Scenario` holds every number the world, the sensors and the rewards use. Presets
(`convergence`, `mixed`, `fast`) follow ``DESIGN.md``; any field can be overridden by keyword or
from a TOML file, and every override is checked: an unknown key, a wrong type, a NaN or a value
out of range raises ``ValueError`` naming the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

MOTIONS = ("random_drift", "constant_velocity")
PLACEMENTS = ("uniform", "corners")
MODES = ("training", "validation")
MIN_SECTORS = 4
"""The fewest rangefinder sectors a scenario may have (``num_sectors``)."""


@dataclass(frozen=True)
class Scenario:
    """Everything that defines one airspace. Units: metres, frames, radians."""

    name: str = "custom"
    """Preset this scenario was built from (informational)."""
    size: float = 500.0
    """Side of the square airspace, metres (origin at a corner, y up)."""
    uav_radius: float = 3.0
    """UAV disc radius, metres."""
    uav_speed: float = 5.0
    """Distance the UAV flies each frame, metres."""
    num_obstacles: int = 12
    """Number of drifting obstacles."""
    obstacle_speeds: tuple[float, ...] = (15.0,)
    """Speed classes in metres/frame; obstacle j gets class j mod len (so 12 over 3 classes is 4 each)."""
    obstacle_radius: float = 1.0
    """Obstacle disc radius, metres."""
    motion: str = "random_drift"
    """'random_drift' (constant speed, heading + N(0, drift_std) each frame) or 'constant_velocity'."""
    drift_std: float = 0.05
    """Standard deviation of the per-frame heading change of a drifting obstacle, radians."""
    spawn_clear_start: float = 50.0
    """Obstacles spawn at least this far (centre to centre) from the UAV's start, metres."""
    spawn_clear_target: float = 20.0
    """Obstacles spawn at least this far from the target, metres."""
    placement: str = "uniform"
    """'uniform': start and target uniform in [margin, size-margin]^2 with a distance in
    [min_distance, max_distance]; 'corners': in opposite corner squares of side corner_size."""
    margin: float = 20.0
    """Start and target keep at least this distance from the walls, metres."""
    min_distance: float = 250.0
    """Smallest start-target distance, metres."""
    max_distance: float = 400.0
    """Largest start-target distance, metres."""
    corner_size: float = 100.0
    """Side of the corner squares used by placement='corners', metres."""
    target_radius: float = 5.0
    """The target is reached when the UAV's path in a frame passes within this distance, metres."""
    sensor_range: float = 100.0
    """Rangefinder range, metres; readings are distance / sensor_range, capped at 1."""
    num_sectors: int = 16
    """Rangefinder sectors (>= 4; 16 = the paper): sector k is centred on 2*pi*k/num_sectors, the observation
    is num_sectors readings + target distance + bearing; the 16 action headings do not change."""
    sensor_noise_std: float = 0.0
    """Gaussian noise added to each normalised rangefinder reading (0 = exact)."""
    sensor_dropout: float = 0.0
    """Probability that a sector returns no echo (reading 1.0) in a frame."""
    cover_target_from: int = -1
    """Frame from which the target features are covered (GPS loss); -1 = never."""
    max_frames_training: int = 100
    """Frame limit (truncation) in training mode."""
    max_frames_validation: int = 1000
    """Frame limit (truncation) in validation mode."""
    alpha: float = 4.0
    """Avoid reward scale: reward_avoid = -alpha * (1 - d_min/sensor_range)^beta."""
    beta: float = 2.0
    """Avoid reward shape exponent."""
    rho: float = 2.0
    """Acquire reward scale: reward_acquire = rho * cos(heading error) * exp(-sigma * d_target/diagonal)."""
    sigma: float = 2.0
    """Acquire reward decay with distance."""
    collision_penalty: float = 10.0
    """Subtracted from reward_avoid on each collision event."""
    boundary_penalty: float = 10.0
    """Subtracted from reward_avoid when the UAV touches the boundary."""
    reach_bonus: float = 10.0
    """Added to reward_acquire when the target is reached."""

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def diagonal(self) -> float:
        """Length of the airspace diagonal, metres."""
        return self.size * math.sqrt(2.0)

    def max_frames(self, mode: str) -> int:
        """Frame limit of ``mode`` ('training' or 'validation')."""
        check_choice("mode", mode, MODES)
        return self.max_frames_training if mode == "training" else self.max_frames_validation

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with validated overrides; ``obstacle_speed=V`` sets a single speed class."""
        return apply_overrides(self, overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML/JSON friendly)."""
        d = dataclasses.asdict(self)
        d["obstacle_speeds"] = list(self.obstacle_speeds)
        return d


PRESETS: dict[str, dict[str, Any]] = {
    "convergence": dict(obstacle_speeds=(15.0,), max_frames_training=100),
    "fast": dict(obstacle_speeds=(25.0,), max_frames_training=100),
    "mixed": dict(
        obstacle_speeds=(5.0, 15.0, 25.0),
        placement="corners",
        min_distance=510.0,
        max_distance=1e9,
        cover_target_from=100,
        max_frames_training=200,
    ),
}
"""Preset name -> the fields it changes from the defaults."""

FIELD_NAMES = tuple(f.name for f in fields(Scenario))
OVERRIDE_KEYS = tuple(k for k in FIELD_NAMES if k != "name") + ("obstacle_speed",)


def check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    """Raise ValueError unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not allowed; choose one of {', '.join(allowed)}")


def _num(name: str, v: Any, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, integer: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} must be a number, got {v!r}")
    if integer and not float(v).is_integer():
        raise ValueError(f"{name} must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {v!r}")


def _validate(s: Scenario) -> None:
    _num("size", s.size, 50.0, lo_open=False)
    _num("uav_radius", s.uav_radius, 0.0, lo_open=True)
    _num("uav_speed", s.uav_speed, 0.0, lo_open=True)
    _num("num_obstacles", s.num_obstacles, 0, 1000, integer=True)
    if not isinstance(s.obstacle_speeds, tuple) or len(s.obstacle_speeds) == 0:
        raise ValueError(f"obstacle_speeds must be a non-empty list of numbers, got {s.obstacle_speeds!r}")
    for v in s.obstacle_speeds:
        _num("obstacle_speeds", v, 0.0, 200.0)
    _num("obstacle_radius", s.obstacle_radius, 0.0, lo_open=True)
    check_choice("motion", s.motion, MOTIONS)
    _num("drift_std", s.drift_std, 0.0, 10.0)
    _num("spawn_clear_start", s.spawn_clear_start, 0.0, s.size / 2)
    _num("spawn_clear_target", s.spawn_clear_target, 0.0, s.size / 2)
    check_choice("placement", s.placement, PLACEMENTS)
    _num("margin", s.margin, s.uav_radius, s.size / 4)
    _num("min_distance", s.min_distance, 0.0)
    _num("max_distance", s.max_distance, 0.0)
    if s.max_distance < s.min_distance:
        raise ValueError(f"max_distance ({s.max_distance}) must be >= min_distance ({s.min_distance})")
    _num("corner_size", s.corner_size, s.margin, s.size / 2, lo_open=True)
    if s.placement == "corners":
        a, b = s.margin, s.size - s.margin
        longest = math.hypot(b - a, b - a)
        if s.min_distance > longest:
            raise ValueError(f"min_distance={s.min_distance} exceeds the longest corner-to-corner "
                             f"distance {longest:.1f}")
    elif s.min_distance > (s.size - 2 * s.margin) * math.sqrt(2):
        raise ValueError(f"min_distance={s.min_distance} cannot fit in the airspace")
    _num("target_radius", s.target_radius, 0.0, lo_open=True)
    _num("sensor_range", s.sensor_range, 0.0, lo_open=True)
    if (isinstance(s.num_sectors, bool) or not isinstance(s.num_sectors, numbers.Integral)
            or s.num_sectors < MIN_SECTORS):
        raise ValueError(f"num_sectors must be an integer >= {MIN_SECTORS} (16 = the paper), got {s.num_sectors!r}")
    _num("sensor_noise_std", s.sensor_noise_std, 0.0, 1.0)
    _num("sensor_dropout", s.sensor_dropout, 0.0, 1.0)
    _num("cover_target_from", s.cover_target_from, -1, integer=True)
    _num("max_frames_training", s.max_frames_training, 1, 1_000_000, integer=True)
    _num("max_frames_validation", s.max_frames_validation, 1, 1_000_000, integer=True)
    for k in ("alpha", "beta", "rho", "sigma", "collision_penalty", "boundary_penalty", "reach_bonus"):
        _num(k, getattr(s, k), 0.0)


def apply_overrides(base: Scenario, overrides: dict[str, Any]) -> Scenario:
    """Return ``base`` with ``overrides`` applied; every key and value is validated."""
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if key not in OVERRIDE_KEYS:
            raise ValueError(f"unknown scenario key {key!r}; allowed keys: {', '.join(OVERRIDE_KEYS)}")
        if key == "obstacle_speed":
            _num("obstacle_speed", value, 0.0, 200.0)
            changes["obstacle_speeds"] = (float(value),)
            continue
        if key == "obstacle_speeds":
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = (value,)
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"obstacle_speeds must be a list of numbers, got {value!r}")
            for v in value:
                _num("obstacle_speeds", v, 0.0, 200.0)
            value = tuple(float(v) for v in value)
        elif key in ("motion", "placement"):
            if not isinstance(value, str):
                raise ValueError(f"{key} must be a string, got {value!r}")
        elif key in ("num_obstacles", "cover_target_from", "max_frames_training", "max_frames_validation"):
            _num(key, value, integer=True)
            value = int(value)
        elif key == "num_sectors":   # like the other integer fields, 32.0 is 32; 4.5, '32' or True are errors
            if (isinstance(value, bool) or not isinstance(value, (numbers.Integral, float))
                    or not math.isfinite(value) or not float(value).is_integer()):
                raise ValueError(f"num_sectors must be an integer >= {MIN_SECTORS} (16 = the paper), got {value!r}")
            value = int(value)
        else:
            _num(key, value)
            value = float(value)
        changes[key] = value
    return dataclasses.replace(base, **changes)


def make_scenario(name: str | Scenario = "mixed", **overrides: Any) -> Scenario:
    """The preset ``name`` (or a path to a TOML file) with validated overrides.

    A TOML file holds scenario fields at the top level; ``base = "mixed"`` picks the preset it
    starts from (default: the plain defaults).
    """
    if isinstance(name, Scenario):
        return name.with_overrides(**overrides)
    if not isinstance(name, str):
        raise ValueError(f"scenario must be a name or a .toml path, got {name!r}")
    if name.endswith(".toml"):
        file_fields = load_toml(name)
        base_name = file_fields.pop("base", None)
        base = make_scenario(base_name) if base_name is not None else Scenario(name=Path(name).stem)
        return base.with_overrides(**file_fields).with_overrides(**overrides)
    check_choice("scenario", name, tuple(PRESETS))
    return Scenario(name=name, **PRESETS[name]).with_overrides(**overrides)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dict, with a clear error for a missing or malformed file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scenario file {str(p)!r} does not exist")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"scenario file {str(p)!r} is not valid TOML: {e}") from e


__all__ = ["Scenario", "PRESETS", "make_scenario", "apply_overrides", "check_choice"]
