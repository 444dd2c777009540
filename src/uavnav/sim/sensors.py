"""What the UAV senses: rangefinder sectors and the target's distance and bearing.

The paper's sensor, and the default: 16 sectors + 2 target features = 18 numbers. The scenario field
``num_sectors`` (S >= 4) changes the number of sectors; the observation is then S + 2 numbers, laid
out the same way (readings first, the two target features last). The 16 action headings do not change.

- Sector k covers headings within pi/S of 2*pi*k/S (11.25 degrees of 2*pi*k/16 at the default). Its
  reading is the distance from the UAV's centre to the nearest point of any obstacle disc or wall
  lying inside the sector, capped at ``sensor_range`` and divided by it (1.0 = nothing within range).
  Computed exactly: the nearest point of a disc inside a wedge is along the direction to its centre
  when that lies in the wedge, else the first crossing of the nearer edge ray; a wall likewise along
  its normal or a wedge edge.
- obs[S] = d_target / diagonal (in [0, 1]); obs[S+1] = bearing to the target / pi (in [-1, 1],
  absolute, counter-clockwise from +x, like the action headings). Read them with
  :func:`target_features_of` / :func:`target_distance_of` / :func:`target_bearing_of` and the
  readings with :func:`readings` (they use the last two columns, whatever S is), index the columns
  with :data:`DIST` / :data:`BEARING` (-2, -1), or slice with :func:`readings_slice` / :func:`target_slice`.
- Covered target (GPS loss, frame >= cover_target_from): obs[S:S+2] = COVERED = (-1, 0). A visible
  target never has a negative distance, so the value is unambiguous.
- Optional noise (Gaussian on readings) and dropout (a sector returns 1.0), drawn from the episode
  tape at reset; off by default.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from uavnav.sim.scenarios import MIN_SECTORS
from uavnav.sim.world import NUM_HEADINGS, World

NUM_SECTORS = NUM_HEADINGS
"""The paper's (and the default) number of rangefinder sectors."""
HALF_SECTOR = np.pi / NUM_SECTORS
"""Half-width of a sector at the default 16 sectors; in general pi / num_sectors."""
COVERED = np.array([-1.0, 0.0], dtype=np.float32)
"""Target features while the target is covered."""
_WALL_NORMALS = np.array([0.0, 0.5 * np.pi, np.pi, -0.5 * np.pi])  # towards x=size, y=size, x=0, y=0


DIST = -2
"""Column of the target distance (d_target / diagonal, -1 while covered) in an observation, counted from the end
(the same at any num_sectors): ``obs[:, DIST]``, as :func:`target_distance_of`."""
BEARING = -1
"""Column of the target bearing (angle / pi, 0 while covered) in an observation, counted from the end: the last."""


def _check_sectors(num_sectors: int) -> int:
    if (isinstance(num_sectors, (bool, np.bool_)) or not isinstance(num_sectors, (int, np.integer))
            or num_sectors < MIN_SECTORS):
        raise ValueError(f"num_sectors must be an integer >= {MIN_SECTORS} (16 = the paper), got {num_sectors!r}")
    return int(num_sectors)


def obs_size(num_sectors: int = NUM_SECTORS) -> int:
    """Observation length: ``num_sectors`` readings + target distance + bearing."""
    return _check_sectors(num_sectors) + 2


OBS_SIZE = obs_size(NUM_SECTORS)
"""Observation size at the default 16 sectors (18); in general :func:`obs_size` (num_sectors + 2)."""


def num_sectors_of(obs: np.ndarray | int) -> int:
    """The sector count of an observation (or of an observation width): its last axis minus 2."""
    width = obs if isinstance(obs, (int, np.integer)) else np.shape(obs)[-1]
    return int(width) - 2


def readings_slice(num_sectors: int = NUM_SECTORS) -> slice:
    """Columns of the rangefinder readings in an observation."""
    return slice(0, _check_sectors(num_sectors))


def target_slice(num_sectors: int = NUM_SECTORS) -> slice:
    """Columns of the target features (distance/diagonal, bearing/pi) in an observation."""
    s = _check_sectors(num_sectors)
    return slice(s, s + 2)


def readings(obs: np.ndarray) -> np.ndarray:
    """The rangefinder readings of observations (..., S + 2) -> (..., S) (a view)."""
    return np.asarray(obs)[..., :DIST]


def target_features_of(obs: np.ndarray) -> np.ndarray:
    """The two target features of observations (..., S + 2) -> (..., 2): distance/diagonal, bearing/pi."""
    return np.asarray(obs)[..., DIST:]


def target_distance_of(obs: np.ndarray) -> np.ndarray:
    """d_target / diagonal (-1 while covered) of observations (..., S + 2) -> (...)."""
    return np.asarray(obs)[..., DIST]


def target_bearing_of(obs: np.ndarray) -> np.ndarray:
    """Bearing to the target / pi (0 while covered) of observations (..., S + 2) -> (...)."""
    return np.asarray(obs)[..., BEARING]


@cache
def _sector_tables(num_sectors: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centres (S,), unit vectors (S, 2), wall-visible (4, S), wall scale (4, S)) of S sectors, read-only."""
    s = num_sectors
    centres = 2.0 * np.pi * np.arange(s) / s
    units = np.stack([np.cos(centres), np.sin(centres)], axis=1)
    half = np.pi / s
    diff = np.abs(np.arctan2(np.sin(_WALL_NORMALS[:, None] - centres[None, :]),
                             np.cos(_WALL_NORMALS[:, None] - centres[None, :])))
    off = np.maximum(diff - half, 0.0)
    visible = off < 0.5 * np.pi - 1e-9
    scale = np.where(visible, 1.0 / np.cos(np.where(visible, off, 0.0)), np.inf)
    for a in (centres, units, visible, scale):
        a.flags.writeable = False
    return centres, units, visible, scale


def sector_centres(num_sectors: int = NUM_SECTORS) -> np.ndarray:
    """(S,) read-only: sector k's centre heading 2*pi*k/S (radians, counter-clockwise from +x)."""
    return _sector_tables(_check_sectors(num_sectors))[0]


def sector_units(num_sectors: int = NUM_SECTORS) -> np.ndarray:
    """(S, 2) read-only: unit vectors of the sector centres."""
    return _sector_tables(_check_sectors(num_sectors))[1]


def wall_tables(num_sectors: int = NUM_SECTORS) -> tuple[np.ndarray, np.ndarray]:
    """(visible (4, S), scale (4, S)): distance to wall w in sector k = perpendicular distance * scale[w, k]
    where visible (inf elsewhere); walls towards x=size, y=size, x=0, y=0. Cached per sector count."""
    return _sector_tables(_check_sectors(num_sectors))[2:]


_SECTOR = 2.0 * np.pi / NUM_SECTORS
_WALL_VISIBLE, _WALL_SCALE = wall_tables(NUM_SECTORS)
"""(4, 16): distance to wall w in sector k = perpendicular distance * _WALL_SCALE[w, k] (inf: not visible)."""


def obstacle_distances(uav_pos_n2: np.ndarray, obs_pos_nm2: np.ndarray, obs_radius_m: np.ndarray,
                       num_sectors: int = NUM_SECTORS) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest obstacle point in it: (N, S), inf if none.

    Only the sectors a disc can reach are evaluated: the one holding the direction to its centre
    (distance |c| - r) and, k sectors either side, the first crossing of the nearer edge ray,
    for k up to 1 + asin(r/|c|) / sector width.
    """
    ns = _check_sectors(num_sectors)
    sector = 2.0 * np.pi / ns
    n, m = obs_pos_nm2.shape[:2]
    out = np.full((n, m, ns), np.inf)
    if m == 0:
        return out.min(axis=1, initial=np.inf)
    c = obs_pos_nm2 - uav_pos_n2[:, None, :]
    dist = np.hypot(c[..., 0], c[..., 1])                                   # (N, M)
    r = obs_radius_m[None, :]
    r2 = r * r
    u = np.arctan2(c[..., 1], c[..., 0]) / sector
    centre = np.round(u)
    e = (u - centre) * sector                                               # offset from sector centre
    sc = centre.astype(np.int64) % ns
    nn, mm = _grid(n, m)
    out[nn, mm, sc] = dist - r
    ratio = np.minimum(r / np.maximum(dist, 1e-300), 1.0)
    reach = int(np.floor(np.arcsin(ratio).max() / sector)) + 1 if n * m else 0
    for k in range(1, min(reach, ns // 2) + 1):
        for sign in (1, -1):
            delta = (k - 0.5) * sector - sign * e                           # angle centre -> nearer edge
            proj = dist * np.cos(delta)
            perp = dist * np.sin(delta)
            disc = r2 - perp * perp
            t = np.where((disc >= 0.0) & (proj > 0.0), proj - np.sqrt(np.maximum(disc, 0.0)), np.inf)
            idx = (sc + sign * k) % ns
            out[nn, mm, idx] = np.minimum(out[nn, mm, idx], t)
    inside = dist <= r
    if inside.any():
        out[inside] = 0.0
    return out.min(axis=1)


def wall_distances(uav_pos_n2: np.ndarray, size: float, num_sectors: int = NUM_SECTORS) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest wall point in it: (N, S)."""
    visible, _ = wall_tables(num_sectors)
    x, y = uav_pos_n2[:, 0], uav_pos_n2[:, 1]
    perp = np.maximum(np.stack([size - x, size - y, x, y], axis=1), 0.0)   # (N, 4)
    d = perp[:, :, None] * _finite_scale(num_sectors)[None]                # 0 where a wall is not visible
    d = np.where(visible[None], d, np.inf)
    return d.min(axis=1)


@cache
def _finite_scale(num_sectors: int) -> np.ndarray:
    """:func:`wall_tables`' scale with 0 where the wall is not visible (no 0 * inf: those are replaced anyway)."""
    visible, scale = wall_tables(num_sectors)
    out = np.where(visible, scale, 0.0)
    out.flags.writeable = False
    return out


@cache
def _grid(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.indices((n, m))``, read-only, made once per shape."""
    nn, mm = np.indices((n, m))
    nn.flags.writeable = mm.flags.writeable = False
    return nn, mm


def range_distances(world: World, rows: np.ndarray | None = None) -> np.ndarray:
    """Exact per-sector distances (metres, capped at the sensor range), no noise: (N, S) or (len(rows), S)."""
    s = world.scenario
    uav = world.uav_pos_n2 if rows is None else world.uav_pos_n2[rows]
    obs = world.obs_pos_nm2 if rows is None else world.obs_pos_nm2[rows]
    d = np.minimum(obstacle_distances(uav, obs, world.obstacle_radius_m, s.num_sectors),
                   wall_distances(uav, s.size, s.num_sectors))
    return np.minimum(d, s.sensor_range)


def obstacle_clearance(world: World) -> np.ndarray:
    """Distance from the UAV centre to the nearest obstacle surface in any direction, capped at the range: (N,)."""
    c = world.obs_pos_nm2 - world.uav_pos_n2[:, None, :]
    d = np.hypot(c[..., 0], c[..., 1]) - world.obstacle_radius_m[None, :]
    return np.minimum(np.maximum(d.min(axis=1, initial=np.inf), 0.0), world.scenario.sensor_range)


def target_features(world: World, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(d_target metres, bearing radians) from the UAV to the target, ground truth, per world (or rows)."""
    delta = world.target_pos_n2 - world.uav_pos_n2
    if rows is not None:
        delta = delta[rows]
    return np.hypot(delta[:, 0], delta[:, 1]), np.arctan2(delta[:, 1], delta[:, 0])


def target_visible(world: World, rows: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: the target's position is available this frame."""
    frame = world.frame_n if rows is None else world.frame_n[rows]
    c = world.scenario.cover_target_from
    if c < 0:
        return np.ones(frame.shape[0], dtype=bool)
    return frame < c


def observe(world: World, distances_n16: np.ndarray | None = None, rows: np.ndarray | None = None) -> np.ndarray:
    """The (N, S + 2) float32 observation of every world (or of ``rows`` only); S = scenario.num_sectors.

    ``distances_n16``: the (N, S) :func:`range_distances` if already computed (the name is historical).
    """
    s = world.scenario
    if rows is None:
        rows = np.arange(world.n)
        if distances_n16 is None:
            distances_n16 = range_distances(world)
    elif distances_n16 is None:
        distances_n16 = range_distances(world, rows)
    readings = distances_n16 / s.sensor_range
    t = np.minimum(world.frame_n[rows], world.max_frames)
    if world.sensor_noise_nt16 is not None:
        readings = np.clip(readings + world.sensor_noise_nt16[rows, t], 0.0, 1.0)
    if world.sensor_drop_nt16 is not None:
        readings = np.where(world.sensor_drop_nt16[rows, t], 1.0, readings)
    d_target, bearing = target_features(world, rows)
    tgt = np.stack([np.minimum(d_target / s.diagonal, 1.0), bearing / np.pi], axis=1)
    tgt = np.where(target_visible(world, rows)[:, None], tgt, COVERED[None, :])
    return np.concatenate([readings, tgt], axis=1).astype(np.float32)
