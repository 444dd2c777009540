"""Named scenario presets and validated overrides (the typed config of the airspace).

A :class:`Scenario` holds every number the world, the sensors and the rewards use. Presets
(`convergence`, `mixed`, `fast`) follow ``DESIGN.md``; any field can be overridden by keyword or
from a TOML file, and every override is checked: an unknown key, a wrong type, a NaN or a value
out of range raises ``ValueError`` naming the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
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
PLACEMENT_ROUNDS, PLACEMENT_BATCH = 10_000, 64
"""World placement draws up to PLACEMENT_ROUNDS batches of PLACEMENT_BATCH start/target pairs per reset."""
MIN_PLACEMENT_FRACTION = 1e-4
"""The least fraction of drawn start/target pairs that may satisfy min_distance..max_distance: at 1e-4 the
PLACEMENT_ROUNDS * PLACEMENT_BATCH = 640,000 pairs of a reset all miss with probability exp(-64)."""
POSITION_STEPS = 1000
"""Every length of a scenario (uav_radius, uav_speed, obstacle_radius, target_radius) must span at least this
many float64 steps at the airspace's far wall (positions are float64: 0.1% precision or better)."""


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
    if s.uav_radius > s.size / 4:
        raise ValueError(f"uav_radius={s.uav_radius!r} leaves no room in the airspace: the start keeps margin >= "
                         f"uav_radius from the walls and margin <= size/4, so uav_radius must be <= size/4 = "
                         f"{s.size / 4:g} (size={s.size:g})")
    _num("uav_speed", s.uav_speed, 0.0, lo_open=True)
    _num("num_obstacles", s.num_obstacles, 0, 1000, integer=True)
    if not isinstance(s.obstacle_speeds, tuple) or len(s.obstacle_speeds) == 0:
        raise ValueError(f"obstacle_speeds must be a non-empty list of numbers, got {s.obstacle_speeds!r}")
    for v in s.obstacle_speeds:
        _num("obstacle_speeds", v, 0.0, 200.0)
    _num("obstacle_radius", s.obstacle_radius, 0.0, lo_open=True)
    if s.obstacle_radius >= s.size / 2:
        raise ValueError(f"obstacle_radius={s.obstacle_radius!r} leaves no room in the airspace: obstacle centres "
                         f"move in [obstacle_radius, size - obstacle_radius], so it must be < size/2 = "
                         f"{s.size / 2:g} (size={s.size:g})")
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
        shortest = math.hypot(s.size - 2 * s.corner_size, s.size - 2 * s.corner_size)
        if s.max_distance < shortest:
            raise ValueError(f"max_distance={s.max_distance:g} is shorter than the shortest corner-to-corner "
                             f"distance {shortest:.6g} (placement='corners': (size - 2 * corner_size) * sqrt(2), "
                             f"size={s.size:g}, corner_size={s.corner_size:g}); raise max_distance or corner_size, "
                             "or lower size")
    elif s.min_distance > (s.size - 2 * s.margin) * math.sqrt(2):
        raise ValueError(f"min_distance={s.min_distance} cannot fit in the airspace")
    _check_placement(s)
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
    _check_precision(s)


def _axis_gap_cdf(placement: str, size: float, margin: float, corner_size: float):
    """(CDF, lo, hi) of the distance along one axis between a start and a target as the world draws them.

    'uniform': |a - b| with a, b ~ U[margin, size - margin] (density 2 (L - x) / L^2 on [0, L]);
    'corners': size - u - v with u, v ~ U[margin, corner_size] (triangular on [size - 2c, size - 2m]).
    """
    if placement == "uniform":
        span = size - 2 * margin

        def cdf(x: float) -> float:
            z = min(max(x / span, 0.0), 1.0)
            return z * (2.0 - z)

        return cdf, 0.0, span
    w = corner_size - margin
    lo = size - 2 * corner_size

    def cdf(x: float) -> float:
        t = min(max((x - lo) / w, 0.0), 2.0)
        return t * t / 2.0 if t <= 1.0 else 1.0 - (2.0 - t) ** 2 / 2.0

    return cdf, lo, lo + 2 * w


def placement_fraction(s: Scenario) -> float:
    """Fraction of the start/target pairs the world draws that lie min_distance..max_distance apart."""
    return _placement_fraction(s.placement, s.size, s.margin, s.corner_size, s.min_distance, s.max_distance)


@functools.lru_cache(maxsize=256)
def _placement_fraction(placement: str, size: float, margin: float, corner_size: float, min_distance: float,
                        max_distance: float, steps: int = 256) -> float:
    cdf, lo, hi = _axis_gap_cdf(placement, size, margin, corner_size)
    longest = math.hypot(hi, hi)
    dmin, dmax = min(min_distance, longest), min(max_distance, longest)
    top = min(hi, dmax)
    if top < lo:
        return 0.0
    total = 0.0
    edges = [lo + (top - lo) * k / steps for k in range(steps + 1)]
    for x0, x1 in zip(edges, edges[1:]):        # P(x0 <= X < x1) * P(dmin <= |(x, Y)| <= dmax) at the midpoint
        x = 0.5 * (x0 + x1)
        y_hi = math.sqrt(max(dmax * dmax - x * x, 0.0))
        y_lo = math.sqrt(dmin * dmin - x * x) if dmin > x else -1.0
        total += (cdf(x1) - cdf(x0)) * (cdf(y_hi) - cdf(y_lo))
    return total


def _check_placement(s: Scenario) -> None:
    q = placement_fraction(s)
    if q < MIN_PLACEMENT_FRACTION:
        raise ValueError(f"min_distance={s.min_distance:g} and max_distance={s.max_distance:g} leave almost no room "
                         f"for the start and the target: only a fraction {q:.3g} of the pairs that placement="
                         f"{s.placement!r} draws (size={s.size:g}, margin={s.margin:g}"
                         + (f", corner_size={s.corner_size:g}" if s.placement == "corners" else "")
                         + f") are that far apart, and a reset draws at most {PLACEMENT_ROUNDS * PLACEMENT_BATCH:,} "
                         f"pairs (it needs a fraction >= {MIN_PLACEMENT_FRACTION:g}); widen the distance range "
                         "or change size")


def _check_precision(s: Scenario) -> None:
    step = math.ulp(s.size)
    for key in ("uav_radius", "uav_speed", "obstacle_radius", "target_radius"):
        v = getattr(s, key)
        if v < POSITION_STEPS * step:
            raise ValueError(f"size={s.size:g} is too large for {key}={v:g}: positions are float64, which near "
                             f"{s.size:g} m are {step:.3g} m apart, and {key} must span at least {POSITION_STEPS} "
                             f"such steps (>= {POSITION_STEPS * step:.3g} m); lower size or raise {key}")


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
    return read_toml(path, "scenario file")


def read_toml(path: str | Path, what: str = "file") -> dict[str, Any]:
    """Read a TOML file into a dict; ValueError naming ``what`` and the path if it is missing, a directory,
    unreadable, not UTF-8 text or not valid TOML. A relative ``configs/...`` path missing from the current
    directory is looked up in uavnav's data folder (:func:`uavnav.paths.resolve`)."""
    from uavnav.paths import resolve

    p = resolve(path)
    if p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a directory, not a file")
    if not p.exists():
        raise ValueError(f"{what} {str(p)!r} does not exist")
    if not p.is_file():
        raise ValueError(f"{what} {str(p)!r} is not a regular file")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{what} {str(p)!r} is not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {str(p)!r} is not valid TOML: not UTF-8 text (byte {e.start}: {e.reason})") from None
    except OSError as e:
        raise ValueError(f"{what} {str(p)!r} cannot be read: {e.strerror or e}") from None


__all__ = ["Scenario", "PRESETS", "make_scenario", "apply_overrides", "check_choice", "read_toml"]
