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


_SECTOR = 2.0 * np.pi / NUM_HEADINGS
_WALL_DIFF = np.abs(np.arctan2(np.sin(_WALL_NORMALS[:, None] - HEADINGS[None, :]),
                               np.cos(_WALL_NORMALS[:, None] - HEADINGS[None, :])))
_WALL_OFF = np.maximum(_WALL_DIFF - HALF_SECTOR, 0.0)
_WALL_VISIBLE = _WALL_OFF < 0.5 * np.pi - 1e-9
_WALL_SCALE = np.where(_WALL_VISIBLE, 1.0 / np.cos(np.where(_WALL_VISIBLE, _WALL_OFF, 0.0)), np.inf)
"""(4, 16): distance to wall w in sector k = perpendicular distance * _WALL_SCALE[w, k] (inf: not visible)."""


def obstacle_distances(uav_pos_n2: np.ndarray, obs_pos_nm2: np.ndarray, obs_radius_m: np.ndarray) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest obstacle point in it: (N, 16), inf if none.

    Only the sectors a disc can reach are evaluated: the one holding the direction to its centre
    (distance |c| - r) and, k sectors either side, the first crossing of the nearer edge ray,
    for k up to 1 + asin(r/|c|) / sector width.
    """
    n, m = obs_pos_nm2.shape[:2]
    out = np.full((n, m, NUM_HEADINGS), np.inf)
    if m == 0:
        return out.min(axis=1, initial=np.inf)
    c = obs_pos_nm2 - uav_pos_n2[:, None, :]
    dist = np.hypot(c[..., 0], c[..., 1])                                   # (N, M)
    r = np.broadcast_to(obs_radius_m[None, :], (n, m))
    u = np.arctan2(c[..., 1], c[..., 0]) / _SECTOR
    centre = np.round(u)
    e = (u - centre) * _SECTOR                                               # offset from sector centre
    sc = centre.astype(np.int64) % NUM_HEADINGS
    nn, mm = np.indices((n, m))
    out[nn, mm, sc] = dist - r
    ratio = np.minimum(r / np.maximum(dist, 1e-300), 1.0)
    reach = int(np.floor(np.arcsin(ratio).max() / _SECTOR)) + 1 if n * m else 0
    for k in range(1, min(reach, NUM_HEADINGS // 2) + 1):
        for sign in (1, -1):
            delta = (k - 0.5) * _SECTOR - sign * e                           # angle centre -> nearer edge
            proj = dist * np.cos(delta)
            perp = dist * np.sin(delta)
            disc = r * r - perp * perp
            t = np.where((disc >= 0.0) & (proj > 0.0), proj - np.sqrt(np.maximum(disc, 0.0)), np.inf)
            idx = (sc + sign * k) % NUM_HEADINGS
            out[nn, mm, idx] = np.minimum(out[nn, mm, idx], t)
    inside = dist <= r
    if inside.any():
        out[inside] = 0.0
    return out.min(axis=1)


def wall_distances(uav_pos_n2: np.ndarray, size: float) -> np.ndarray:
    """Per sector, distance from the UAV centre to the nearest wall point in it: (N, 16)."""
    x, y = uav_pos_n2[:, 0], uav_pos_n2[:, 1]
    perp = np.maximum(np.stack([size - x, size - y, x, y], axis=1), 0.0)   # (N, 4)
    with np.errstate(invalid="ignore"):  # 0 * inf where the UAV sits on an invisible wall
        d = perp[:, :, None] * _WALL_SCALE[None]
    d = np.where(_WALL_VISIBLE[None], d, np.inf)
    return d.min(axis=1)


def range_distances(world: World, rows: np.ndarray | None = None) -> np.ndarray:
    """Exact per-sector distances (metres, capped at the sensor range), no noise: (N, 16) or (len(rows), 16)."""
    s = world.scenario
    uav = world.uav_pos_n2 if rows is None else world.uav_pos_n2[rows]
    obs = world.obs_pos_nm2 if rows is None else world.obs_pos_nm2[rows]
    d = np.minimum(obstacle_distances(uav, obs, world.obstacle_radius_m), wall_distances(uav, s.size))
    return np.minimum(d, s.sensor_range)


def obstacle_clearance(world: World) -> np.ndarray:
    """Distance from the UAV centre to the nearest obstacle surface in any direction, capped at the range: (N,)."""
    c = world.obs_pos_nm2 - world.uav_pos_n2[:, None, :]
    d = np.hypot(c[..., 0], c[..., 1]) - world.obstacle_radius_m[None, :]
    return np.clip(d.min(axis=1, initial=np.inf), 0.0, world.scenario.sensor_range)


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
    """The (N, 18) float32 observation of every world (or of ``rows`` only)."""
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
