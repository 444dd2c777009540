"""Shared sensing: the echo points each UAV's rangefinder sensed, sent to the other UAVs within a share range.

A UAV v that is flying sends, for every sector k whose reading r is below 1 (an echo), the point
``p_v + d * (cos th_k, sin th_k)`` with ``d = r * sensor_range`` and ``th_k = 2 pi k / S`` the sector's centre: where
the echo lies, up to the sector's bearing uncertainty, whose half-width at that range is ``d * tan(pi / S)``
(``spread``). The readings are what v sensed (noise and dropout included), not the truth.

- **What a sender drops.** UAVs exchange their positions, and each knows the airspace's walls, so a sender drops
  the echoes it can explain: a reading within :func:`echo_tolerance` of the wall's distance in that sector, or of
  the surface of another flying UAV lying in that sector (the distance the rangefinder would read of that UAV
  alone). What is left are echoes of obstacles (or of a body the sender cannot tell from one).
- **Who hears whom.** Receiver u gets the echoes of every other flying UAV v whose centre lies within
  ``share_range`` of u's centre (at the frame the echoes were sensed); ``inf`` = every UAV, ``None`` = no sharing
  (no valid points). A UAV that is not flying neither sends nor receives.
- **Layout.** For receiver u the senders are the other UAVs in index order (u skipped), each with its S sectors:
  ``M = (N - 1) * S`` slots. Points are relative to the receiver's position (world axes, metres); NaN where
  ``valid`` is False.

:func:`shared_echoes` computes the messages of one frame. :class:`uavnav.swarm.core.SwarmAirspace` delivers them
one frame late (:func:`delay`): the echoes sensed after frame t arrive in the info of step t + 1, relative to where
the receiver is after step t + 1.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavnav.sim import sensors

ECHO_TOL = 0.5
"""Metres: a reading this close to the wall's distance (or another UAV's surface) in its sector is explained by it
(:func:`echo_tolerance` widens it by the sensor noise)."""
SHARED_INFO_KEYS = ("shared_points", "shared_spread", "shared_valid")
"""The info keys of the shared echoes (present only when ``share_range`` is not None)."""


def check_share_range(share_range: Any) -> float | None:
    """``share_range`` as a float (metres, ``inf`` = all) or None (no sharing); ValueError naming it otherwise."""
    if share_range is None:
        return None
    if isinstance(share_range, (bool, np.bool_)) or not isinstance(share_range, numbers.Real):
        raise ValueError(f"share_range must be None, a number of metres >= 0 or inf, got {share_range!r}")
    v = float(share_range)
    if math.isnan(v) or v < 0:
        raise ValueError(f"share_range must be None, a number of metres >= 0 or inf, got {share_range!r}")
    return v


def echo_tolerance(scenario: Any) -> float:
    """Metres within which a reading is explained by a wall or a UAV: ``ECHO_TOL + 3 * sensor_noise_std *
    sensor_range`` (three noise standard deviations, so a noisy wall echo is still told from an obstacle)."""
    return ECHO_TOL + 3.0 * float(scenario.sensor_noise_std) * float(scenario.sensor_range)


@dataclass(frozen=True)
class SharedEchoes:
    """The echoes each receiver gets from the other UAVs: leading axes (E, N), or (R,) rows when sliced."""

    points: np.ndarray
    """(..., M, 2) float64: echo points relative to the receiver (world axes, metres); NaN where not valid."""
    spread: np.ndarray
    """(..., M) float64: the sector's half-width at the echo's range, ``d * tan(pi / S)`` metres; NaN where not
    valid."""
    valid: np.ndarray
    """(..., M) bool: the slots holding an echo."""

    def rows(self, index: Any) -> SharedEchoes:
        """The echoes of the receivers ``index`` picks on the leading axes (e.g. a flat row index of (E*N,))."""
        return SharedEchoes(self.points[index], self.spread[index], self.valid[index])

    def flat(self) -> SharedEchoes:
        """The (E, N, ...) echoes as (E * N, ...) rows, receiver u of world i at row i * N + u."""
        r, m = int(np.prod(self.valid.shape[:-1])), self.valid.shape[-1]
        return SharedEchoes(self.points.reshape(r, m, 2), self.spread.reshape(r, m), self.valid.reshape(r, m))


def no_echoes(num_envs: int, num_uavs: int, num_sectors: int) -> SharedEchoes:
    """(E, N) receivers with nothing delivered (what a reset gives)."""
    m = (num_uavs - 1) * num_sectors
    return SharedEchoes(np.full((num_envs, num_uavs, m, 2), np.nan), np.full((num_envs, num_uavs, m), np.nan),
                        np.zeros((num_envs, num_uavs, m), dtype=bool))


def others(n: int) -> np.ndarray:
    """(N, N - 1) int: for receiver u, the senders in slot order (every UAV but u, by index)."""
    idx = np.arange(n)
    return np.stack([idx[idx != u] for u in range(n)]) if n > 1 else np.zeros((n, 0), dtype=np.int64)


def explained(world: Any, pos: np.ndarray, active: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(e, N, S) bool: the distances ``dist`` each UAV at ``pos`` read that a wall or another flying UAV explains
    (within :func:`echo_tolerance`)."""
    s = world.scenario
    e, n, k = dist.shape
    tol = echo_tolerance(s)
    wall = sensors.wall_distances(pos.reshape(-1, 2), s.size, k).reshape(e, n, k)
    out = np.abs(dist - wall) <= tol
    if n > 1:
        viewer = np.broadcast_to(pos[:, :, None, :], (e, n, n, 2)).reshape(-1, 2)
        body = np.broadcast_to(pos[:, None, :, :], (e, n, n, 2)).reshape(-1, 1, 2)
        surf = sensors.obstacle_distances(viewer, body, np.array([float(s.uav_radius)]), k).reshape(e, n, n, k)
        seen = active[:, None, :] & ~np.eye(n, dtype=bool)[None]            # (e, v, w): w a body to v
        surf = np.where(seen[..., None], surf, np.inf)
        out |= (np.abs(dist[:, :, None, :] - surf) <= tol).any(axis=2)
    return out


def shared_echoes(world: Any, readings_ens: np.ndarray, share_range: float | None,
                  rows: np.ndarray | None = None) -> SharedEchoes:
    """The echoes each flying UAV of ``world`` (a :class:`uavnav.swarm.world.SwarmWorld`) receives from the others
    this frame (see the module doc), relative to the receiver's current position.

    ``readings_ens``: (E, N, S) readings in [0, 1] the UAVs sensed this frame (noise and dropout included);
    ``share_range``: metres (``inf`` = all, None = no sharing); ``rows``: the worlds the readings belong to
    ((len(rows), N, S) readings and the result's leading axis), default all.
    """
    share_range = check_share_range(share_range)
    s = world.scenario
    rows = np.arange(world.e) if rows is None else np.asarray(rows, dtype=np.int64)
    r = np.asarray(readings_ens, dtype=np.float64)
    e, n, k = len(rows), world.n, s.num_sectors
    if r.shape != (e, n, k):
        raise ValueError(f"readings_ens must have shape {(e, n, k)} (worlds, UAVs, sectors), got {r.shape}")
    if n == 1 or share_range is None:
        return no_echoes(e, n, k)
    pos, active = world.uav_pos_en2[rows], world.active_en[rows]
    d = r * float(s.sensor_range)
    send = (r < 1.0) & active[..., None] & ~explained(world, pos, active, d)
    pts = pos[:, :, None, :] + d[..., None] * sensors.sector_units(k)           # (e, N, S, 2) absolute
    gap = pos[:, :, None, :] - pos[:, None, :, :]
    near = np.hypot(gap[..., 0], gap[..., 1]) <= share_range                     # (e, u, v)
    link = near & active[:, :, None] & active[:, None, :]
    o = others(n)
    heard = link[:, np.arange(n)[:, None], o]                                     # (e, N, N - 1)
    valid = (send[:, o] & heard[..., None]).reshape(e, n, -1)
    rel = (pts[:, o] - pos[:, :, None, None, :]).reshape(e, n, -1, 2)
    spread = (d * math.tan(math.pi / k))[:, o].reshape(e, n, -1)
    return SharedEchoes(np.where(valid[..., None], rel, np.nan), np.where(valid, spread, np.nan), valid)


def delay(echoes: SharedEchoes, sent_from: np.ndarray, now_at: np.ndarray, receiving: np.ndarray) -> SharedEchoes:
    """The echoes computed when the receivers stood at ``sent_from`` (E, N, 2), delivered now that they stand at
    ``now_at`` (relative to the new positions), to the receivers ``receiving`` (E, N) only."""
    valid = echoes.valid & np.asarray(receiving, dtype=bool)[..., None]
    pts = echoes.points + (sent_from - now_at)[:, :, None, :]
    return SharedEchoes(np.where(valid[..., None], pts, np.nan), np.where(valid, echoes.spread, np.nan), valid)
