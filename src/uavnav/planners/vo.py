"""`vo`: velocity obstacles on ground-truth positions with velocities estimated between frames.

Uses ground truth (``uses_ground_truth = True``): the UAV's and the obstacles' centres in the
current frame are read from ``world.uav_pos_n2`` and ``world.obs_pos_nm2`` (row i of the
observations is world i), the radii from ``world.obstacle_radius_m``, the airspace size from the
constructor. Obstacle velocities are *not* read: each is estimated as the
difference of its positions in two consecutive frames (kept in the policy state), i.e. the last
frame's velocity; on an episode's first frame no previous position exists and the estimate is
zero (obstacles spawn at least 50 m from the UAV, so the first frame is safe; from the second
frame on the estimate is exact up to the drift of one frame and wall reflections).

Each of the 16 headings is tested by flying it straight for ``horizon`` frames while every
obstacle moves at its estimated velocity: frame t's segments are checked exactly like the world
checks a collision (closest approach of the two segments), against a clearance of
``uav_radius + obstacle_radius + margin + growth * |v_j| * (t - 1)`` (the extrapolation's error
grows with the obstacle's speed and the look-ahead). A heading also fails when its next
``wall_frames`` steps would let the UAV's disc touch the boundary. The UAV flies the clear
heading closest to the target bearing (ties: the current heading first); when no heading is
clear it flies the one whose worst clearance shortfall is smallest.

Other UAVs (a swarm's world view, :class:`uavnav.eval.swarm.SwarmView`: ``peer_pos_nk2``, ``peer_active_nk``,
``peer_reciprocal``) are moving bodies of radius ``uav_radius``, their velocities estimated between frames like the
obstacles'. Against a drifting obstacle the UAV takes the whole avoidance: it tests heading k by the relative
motion ``step_k - v_B`` a frame. Against another UAV flying the same planner (``peer_reciprocal``) it takes half:
the reciprocal velocity obstacle (van den Berg et al., 2008), which counts on the other UAV to turn away by as
much, is the velocity obstacle with its apex shifted from v_B by half of the relative velocity difference, to
(v_A + v_B) / 2 (v_A: the UAV's own last step): heading k is tested by the relative motion
``step_k - (v_A + v_B) / 2``. ``reciprocal=False`` takes the whole avoidance against UAVs too. UAVs that have
left are not bodies. Among UAVs, of two headings equally near the target bearing the one turning right (clockwise)
is flown, as the rules of the air have two aircraft meeting head-on both alter course to the right: without it
two UAVs meeting head-on pick mirror turns to the same side of the airspace and never pass. Without peers in the
world (the single env) nothing of this runs.

The target comes from the sensors with greedy's dead reckoning once it is covered (the state
carries the remembered offset). Defaults: ``horizon = 5`` frames, ``margin = 1.0`` m,
``growth = 0.05`` (about the drift's heading noise), ``wall_frames = 2``, ``reciprocal = True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uavnav.planners.greedy import GreedyPlanner
from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS, segment_closest_approach


@dataclass
class VOState:
    """Per env: remembered target offset (N, 2), last obstacle positions (N, M, 2), whether known (N,),
    last flown heading (N,), -1 at an episode's start, and the other UAVs' last positions (N, K, 2) in a swarm."""

    offset: np.ndarray
    prev_pos: np.ndarray | None
    has_prev: np.ndarray
    last: np.ndarray
    prev_peer: np.ndarray | None = None


def _angle_steps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs(a - b) % NUM_HEADINGS
    return np.minimum(d, NUM_HEADINGS - d)


class VOPlanner:
    """Target-seeking with velocity obstacles (ground-truth positions, finite-difference velocities)."""

    name = "vo"
    uses_ground_truth = True

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0, uav_radius: float = 3.0,
                 size: float = 500.0, horizon: int = 5, margin: float = 1.0, growth: float = 0.05,
                 wall_frames: int = 2, reciprocal: bool = True) -> None:
        if not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"vo: horizon must be a positive integer, got {horizon!r}")
        if not isinstance(wall_frames, (int, np.integer)) or wall_frames < 0:
            raise ValueError(f"vo: wall_frames must be a non-negative integer, got {wall_frames!r}")
        for key, v in (("margin", margin), ("growth", growth)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"vo: {key} must be a non-negative number, got {v!r}")
        if not isinstance(reciprocal, (bool, np.bool_)):
            raise ValueError(f"vo: reciprocal must be true or false, got {reciprocal!r}")
        self.reciprocal = bool(reciprocal)
        self.target = GreedyPlanner(diagonal=diagonal, uav_speed=uav_speed)
        self.uav_speed, self.uav_radius, self.size = float(uav_speed), float(uav_radius), float(size)
        self.horizon, self.margin, self.growth, self.wall_frames = int(horizon), float(margin), float(growth), \
            int(wall_frames)

    def initial_state(self, n: int) -> VOState:
        """n envs at an episode start: no target memory, no previous obstacle positions."""
        return VOState(self.target.initial_state(n), None, np.zeros(n, dtype=bool), np.full(n, -1, dtype=np.int64))

    def reset_state(self, state: VOState, mask_n: np.ndarray) -> VOState:
        """``state`` with the envs where ``mask_n`` is True back at an episode start."""
        mask = np.asarray(mask_n, dtype=bool)
        has_prev = state.has_prev.copy()
        has_prev[mask] = False
        last = state.last.copy()
        last[mask] = -1
        return VOState(self.target.reset_state(state.offset, mask), state.prev_pos, has_prev, last, state.prev_peer)

    def clearance(self, uav_pos_n2: np.ndarray, obs_pos_nm2: np.ndarray, obs_vel_nm2: np.ndarray,
                  obs_radius_m: np.ndarray, speed_nm: np.ndarray | None = None,
                  present_nm: np.ndarray | None = None) -> np.ndarray:
        """Worst clearance (metres, negative = predicted contact) of each heading: (N, 16), the bodies moving at
        ``obs_vel`` (the apex of their velocity obstacles); ``speed_nm``: the bodies' speeds the clearance grows with
        (default |obs_vel|); ``present_nm``: the bodies that count (default all)."""
        n, m = obs_pos_nm2.shape[:2]
        if m == 0:
            return np.full((n, NUM_HEADINGS), np.inf)
        step = self.uav_speed * UNIT_HEADINGS                                   # (16, 2)
        d0 = uav_pos_n2[:, None, None, :] - obs_pos_nm2[:, None, :, :]          # (N, 1, M, 2)
        dv = step[None, :, None, :] - obs_vel_nm2[:, None, :, :]                # (N, 16, M, 2)
        if speed_nm is None:
            speed_nm = np.hypot(obs_vel_nm2[..., 0], obs_vel_nm2[..., 1])
        speed = speed_nm[:, None, :]                                            # (N, 1, M)
        reach = self.uav_radius + obs_radius_m[None, None, :] + self.margin
        worst = np.full((n, NUM_HEADINGS), np.inf)
        for t in range(self.horizon):
            gap = segment_closest_approach(d0 + t * dv, dv) - reach - self.growth * speed * t   # frame t+1
            if present_nm is not None:
                gap = np.where(present_nm[:, None, :], gap, np.inf)
            worst = np.minimum(worst, gap.min(axis=2))
        return worst

    def peer_clearance(self, world: Any, p: np.ndarray, state: VOState, has_prev: np.ndarray) -> tuple[np.ndarray,
                                                                                                      np.ndarray]:
        """(worst clearance (N, 16) against the other UAVs of a swarm view, their positions now (N, K, 2)); the
        reciprocal rule against UAVs flying this planner (see the module doc)."""
        n = len(p)
        pp = np.asarray(world.peer_pos_nk2, dtype=np.float64)[:n]
        present = np.asarray(world.peer_active_nk, dtype=bool)[:n]
        same = state.prev_peer is not None and state.prev_peer.shape == pp.shape
        prev, known = (state.prev_peer, has_prev) if same else (pp, np.zeros(n, dtype=bool))
        v_b = np.where(known[:, None, None], pp - prev, 0.0)                    # last frame's velocities
        radius = np.full(pp.shape[1], self.uav_radius)
        speed = np.hypot(v_b[..., 0], v_b[..., 1])
        apex = v_b
        if self.reciprocal and getattr(world, "peer_reciprocal", False):
            v_a = np.where(state.last[:, None] >= 0, self.uav_speed * UNIT_HEADINGS[np.maximum(state.last, 0)], 0.0)
            apex = 0.5 * (v_a[:, None, :] + v_b)                               # v_B + (v_A - v_B) / 2
        return self.clearance(p, pp, apex, radius, speed_nm=speed, present_nm=present), pp.copy()

    def act(self, obs: np.ndarray, state: VOState, explore: bool = False,
            world: Any = None) -> tuple[np.ndarray, VOState]:
        """Policy protocol: (int64 headings (N,), next state) for a batch of observations (N, num_sectors + 2);
        ``world`` is required (ground truth)."""
        if world is None:
            raise ValueError("vo uses ground-truth obstacle positions: pass world=")
        n = obs.shape[0]
        q = np.asarray(world.obs_pos_nm2, dtype=np.float64)[:n]
        p = np.asarray(world.uav_pos_n2, dtype=np.float64)[:n]
        if state.prev_pos is None or state.prev_pos.shape != q.shape:
            prev, has_prev = q.copy(), np.zeros(n, dtype=bool)
        else:
            prev, has_prev = state.prev_pos, state.has_prev
        vel = np.where(has_prev[:, None, None], q - prev, 0.0)
        off = self.target.target_offset(obs, state.offset)
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * NUM_HEADINGS        # fractional heading index

        clear = self.clearance(p, q, vel, np.asarray(world.obstacle_radius_m, dtype=np.float64))
        peers = None
        if getattr(world, "peer_pos_nk2", None) is not None:
            peer_clear, peers = self.peer_clearance(world, p, state, has_prev)
            clear = np.minimum(clear, peer_clear)
        if self.wall_frames > 0:
            ahead = p[:, None, :] + self.wall_frames * self.uav_speed * UNIT_HEADINGS[None]   # (N, 16, 2)
            inside = ((ahead >= self.uav_radius) & (ahead <= self.size - self.uav_radius)).all(axis=2)
            clear = np.where(inside, clear, -1e9)
        ks = np.arange(NUM_HEADINGS)
        dist = np.abs(want[:, None] - ks[None, :]) % NUM_HEADINGS
        dist = np.minimum(dist, NUM_HEADINGS - dist)                                 # (N, 16) in steps
        tie = np.where(ks[None, :] == state.last[:, None], -1e-3, 0.0)
        if peers is not None:                  # among UAVs: of two equal turns, the one to the right (see above)
            left = (ks[None, :] - want[:, None]) % NUM_HEADINGS
            tie = tie + np.where((left > 1e-9) & (left < NUM_HEADINGS / 2), 1e-4, 0.0)
        ok = clear > 0.0
        score = np.where(ok, dist + tie, 1e6 - np.minimum(clear, 0.0) + 1e-3 * dist)
        a = np.argmin(score, axis=1).astype(np.int64)
        new_off = off - self.uav_speed * UNIT_HEADINGS[a]
        return a, VOState(new_off, q.copy(), np.ones(n, dtype=bool), a.copy(), peers)
