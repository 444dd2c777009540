"""What the UAV senses: 16 rangefinder sectors and the target's distance and bearing (18 numbers).

- Sector k covers headings within 11.25 degrees of 2*pi*k/16. Its reading is the distance from the
  UAV's centre to the nearest point of any obstacle disc or wall lying inside the sector, capped at
  ``sensor_range`` and divided by it (1.0 = nothing within range). Computed exactly: the nearest
  point of a disc inside a wedge is along the direction to its centre when that lies in the wedge,
  else the first crossing of the nearer edge ray; a wall likewise along its normal or a wedge edge.
- obs[16] = d_target / diagonal (in [0, 1]); obs[17] = bearing to the target / pi (in [-1, 1],
  absolute, counter-clockwise from +x, like the action headings).
- Covered target (GPS loss, frame >= cover_target_from): obs[16:18] = COVERED = (-1, 0). A visible
  target never has a negative distance, so the value is unambiguous.
- Optional noise (Gaussian on readings) and dropout (a sector returns 1.0), drawn from the episode
  tape at reset; off by default.
"""

from __future__ import annotations

import numpy as np

from uavnav.sim.world import HEADINGS, NUM_HEADINGS, World

OBS_SIZE = NUM_HEADINGS + 2
HALF_SECTOR = np.pi / NUM_HEADINGS
COVERED = np.array([-1.0, 0.0], dtype=np.float32)
"""Target features while the target is covered."""
_WALL_NORMALS = np.array([0.0, 0.5 * np.pi, np.pi, -0.5 * np.pi])  # towards x=size, y=size, x=0, y=0


def _wrap(x: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(x), np.cos(x))


def obstacle_distances(uav_pos_n2: np.ndarray, obs_pos_nm2: np.ndarray, obs_radius_m: np.ndarray) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest obstacle point in it: (N, 16), inf if none."""
    n = uav_pos_n2.shape[0]
    if obs_pos_nm2.shape[1] == 0:
        return np.full((n, NUM_HEADINGS), np.inf)
    c = obs_pos_nm2 - uav_pos_n2[:, None, :]
    dist = np.hypot(c[..., 0], c[..., 1])[..., None]                     # (N, M, 1)
    phi = np.arctan2(c[..., 1], c[..., 0])[..., None]
    r = obs_radius_m[None, :, None]
    diff = _wrap(phi - HEADINGS[None, None, :])                           # (N, M, 16)
    inside = np.abs(diff) <= HALF_SECTOR
    proj = dist * np.cos(np.abs(diff) - HALF_SECTOR)                      # along the nearer edge ray
    disc = r * r - (dist * dist - proj * proj)
    edge_hit = (disc >= 0.0) & (proj > 0.0)
    t_edge = proj - np.sqrt(np.maximum(disc, 0.0))
    d = np.where(inside, dist - r, np.where(edge_hit, t_edge, np.inf))
    d = np.where(dist <= r, 0.0, d)
    return d.min(axis=1)


def wall_distances(uav_pos_n2: np.ndarray, size: float) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest wall point in it: (N, 16)."""
    x, y = uav_pos_n2[:, 0], uav_pos_n2[:, 1]
    perp = np.maximum(np.stack([size - x, size - y, x, y], axis=1), 0.0)[:, :, None]   # (N, 4, 1)
    diff = np.abs(_wrap(_WALL_NORMALS[:, None] - HEADINGS[None, :]))[None]               # (1, 4, 16)
    off = np.maximum(diff - HALF_SECTOR, 0.0)
    with np.errstate(divide="ignore"):
        d = np.where(off < 0.5 * np.pi, perp / np.cos(np.minimum(off, 0.5 * np.pi - 1e-12)), np.inf)
    return d.min(axis=1)


def range_distances(world: World) -> np.ndarray:
    """Exact per-sector distances (metres, capped at the sensor range), no noise: (N, 16)."""
    s = world.scenario
    d = np.minimum(obstacle_distances(world.uav_pos_n2, world.obs_pos_nm2, world.obstacle_radius_m),
                   wall_distances(world.uav_pos_n2, s.size))
    return np.minimum(d, s.sensor_range)


def target_features(world: World) -> tuple[np.ndarray, np.ndarray]:
    """(d_target metres (N,), bearing radians (N,)) from the UAV to the target, ground truth."""
    delta = world.target_pos_n2 - world.uav_pos_n2
    return np.hypot(delta[:, 0], delta[:, 1]), np.arctan2(delta[:, 1], delta[:, 0])


def target_visible(world: World) -> np.ndarray:
    """(N,) bool: the target's position is available this frame."""
    c = world.scenario.cover_target_from
    if c < 0:
        return np.ones(world.n, dtype=bool)
    return world.frame_n < c


def observe(world: World, distances_n16: np.ndarray | None = None) -> np.ndarray:
    """The (N, 18) float32 observation of every world."""
    s = world.scenario
    if distances_n16 is None:
        distances_n16 = range_distances(world)
    readings = distances_n16 / s.sensor_range
    t = np.minimum(world.frame_n, world.max_frames)
    rows = np.arange(world.n)
    if world.sensor_noise_nt16 is not None:
        readings = np.clip(readings + world.sensor_noise_nt16[rows, t], 0.0, 1.0)
    if world.sensor_drop_nt16 is not None:
        readings = np.where(world.sensor_drop_nt16[rows, t], 1.0, readings)
    d_target, bearing = target_features(world)
    tgt = np.stack([np.minimum(d_target / s.diagonal, 1.0), bearing / np.pi], axis=1)
    tgt = np.where(target_visible(world)[:, None], tgt, COVERED[None, :])
    return np.concatenate([readings, tgt], axis=1).astype(np.float32)
