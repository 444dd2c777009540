"""The airspace itself: N independent worlds stepped together in numpy.

State, dynamics, swept collision, target and boundaries. Every random number an episode uses is
drawn at reset from that world's own generator (the "episode tape"), so a step is pure
vectorised arithmetic and world i evolves exactly as it would alone: same seed, same actions,
same trajectory, single or batched.

Within a frame each body moves on the straight segment from its position before the step to its
position after it (an obstacle reflected at a wall is, for that frame, the chord to its reflected
position). A collision with obstacle j is the event: closest approach of the two segments
<= uav_radius + obstacle_radius, and not already in contact at the frame's start.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavnav.sim.scenarios import MODES, PLACEMENT_BATCH, PLACEMENT_ROUNDS, Scenario, check_choice

START_REDRAWS = 50
"""Start/target pairs drawn before giving up when the obstacles find no room away from them (only huge obstacles
ever need a second pair; the first pair's episode, and so every seeded stream, is unchanged otherwise)."""

NUM_HEADINGS = 16
HEADINGS = 2.0 * np.pi * np.arange(NUM_HEADINGS) / NUM_HEADINGS
"""Action k flies heading HEADINGS[k] (radians, counter-clockwise from +x)."""
UNIT_HEADINGS = np.stack([np.cos(HEADINGS), np.sin(HEADINGS)], axis=1)
MUTATION_STEPS = 3
"""A heading change of more than 45 degrees (>= 3 of the 22.5-degree steps) is a mutation."""


def heading_towards(start: np.ndarray, target: np.ndarray) -> float:
    """The heading (radians) of the 16 nearest the bearing from ``start`` to ``target`` (an episode's first)."""
    b = math.atan2(target[1] - start[1], target[0] - start[0])
    return float(HEADINGS[int(round(b / (2 * math.pi) * NUM_HEADINGS)) % NUM_HEADINGS])


def segment_closest_approach(d0: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """Min over t in [0, 1] of |d0 + t dv| (vectors on the last axis of size 2)."""
    dx, dy, vx, vy = d0[..., 0], d0[..., 1], dv[..., 0], dv[..., 1]
    vv = vx * vx + vy * vy
    dvv = dx * vx + dy * vy
    moving = vv > 0.0
    t = np.where(moving, -dvv / np.where(moving, vv, 1.0), 0.0)     # never divides by zero
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    cx, cy = dx + t * vx, dy + t * vy
    return np.sqrt(cx * cx + cy * cy)


def obstacle_motion(scenario: Scenario, pos: np.ndarray, heading: np.ndarray, drift: np.ndarray,
                    speed_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame of the obstacles of a batch of airspaces: (positions, velocities, headings) after it, from
    positions (B, M, 2), headings (B, M), this frame's drift of the headings (B, M) and the speeds (M,): heading
    perturbed, moved, mirrored at the walls."""
    heading = heading + drift
    vel = speed_m[None, :, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    q1 = pos + vel
    lo, hi = scenario.obstacle_radius, scenario.size - scenario.obstacle_radius
    over, under = q1 > hi, q1 < lo
    q1 = np.where(over, 2 * hi - q1, np.where(under, 2 * lo - q1, q1))
    flip = over | under
    vel = np.where(flip, -vel, vel)
    heading = np.where(flip[..., 0], np.pi - heading, heading)
    heading = np.where(flip[..., 1], -heading, heading)
    return q1, vel, heading


def save_arrays(obj: Any, names: Sequence[str]) -> tuple[dict[str, np.ndarray], list[dict]]:
    """(copies of ``obj``'s arrays ``names`` that are not None, the states of its generators ``obj.rngs``)."""
    arrays = {k: np.array(getattr(obj, k)) for k in names if getattr(obj, k) is not None}
    return arrays, [r.bit_generator.state for r in obj.rngs]


def load_arrays(obj: Any, names: Sequence[str], arrays: dict[str, np.ndarray], rng_states: list[dict],
                what: str) -> None:
    """Restore :func:`save_arrays`'s output into ``obj`` (a ValueError naming ``what`` and an array of another
    shape, or a wrong count of generator states)."""
    for k in names:
        cur = getattr(obj, k)
        if cur is None:
            continue
        if k not in arrays or np.shape(arrays[k]) != cur.shape:
            raise ValueError(f"{what} state {k!r}: expected shape {cur.shape}, "
                             f"got {None if k not in arrays else np.shape(arrays[k])}")
        setattr(obj, k, np.array(arrays[k], dtype=cur.dtype))
    if len(rng_states) != len(obj.rngs):
        raise ValueError(f"{what} state: expected {len(obj.rngs)} generator states, got {len(rng_states)}")
    for i, st in enumerate(rng_states):
        g = np.random.Generator(getattr(np.random, st["bit_generator"])())
        g.bit_generator.state = st
        obj.rngs[i] = g


@dataclass
class StepEvents:
    """What happened in one frame, per world (arrays of shape (N,))."""

    collisions: np.ndarray
    """Number of new collision events (entering contact) this frame."""
    reached: np.ndarray
    """The UAV's path passed within target_radius of the target."""
    out_of_bounds: np.ndarray
    """The UAV's disc touched the boundary (and the target was not reached)."""
    mutation: np.ndarray
    """The flown heading changed by more than 45 degrees from the previous frame's."""
    bearing_before: np.ndarray
    """Bearing from the UAV to the target at the frame's start, radians."""


class Airspaces:
    """What the single and the swarm world share: one generator per airspace (``rngs``), seeding and resets by
    index (each airspace's episode drawn by the subclass's ``_reset_one(i)``)."""

    rngs: list[np.random.Generator]

    def seed(self, i: int, seed: int | None) -> None:
        """Give world i a fresh generator (``seed=None``: from OS entropy)."""
        self.rngs[i] = np.random.default_rng(seed)

    def reset(self, indices: np.ndarray | list[int]) -> None:
        """Draw a new episode for each world in ``indices`` from its own generator."""
        for i in indices:
            self._reset_one(int(i))

    def _reset_one(self, i: int) -> None:
        raise NotImplementedError


class World(Airspaces):
    """N airspaces of one scenario, in one set of arrays (shape suffixes: _n worlds, _m obstacles)."""

    def __init__(self, scenario: Scenario, num_worlds: int = 1, mode: str = "training") -> None:
        check_choice("mode", mode, MODES)
        if not isinstance(num_worlds, int) or num_worlds < 1:
            raise ValueError(f"num_worlds must be a positive integer, got {num_worlds!r}")
        self.scenario = scenario
        self.mode = mode
        self.n = num_worlds
        self.m = scenario.num_obstacles
        self.max_frames = scenario.max_frames(mode)
        s = scenario
        speeds = np.asarray(s.obstacle_speeds, dtype=np.float64)
        self.obstacle_speed_m = speeds[np.arange(self.m) % len(speeds)]
        self.obstacle_radius_m = np.full(self.m, s.obstacle_radius)
        n, m = self.n, self.m
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
        self.uav_pos_n2 = np.zeros((n, 2))
        self.uav_heading_n = np.zeros(n)
        self.last_action_n = np.full(n, -1, dtype=np.int64)
        self.target_pos_n2 = np.zeros((n, 2))
        self.obs_pos_nm2 = np.zeros((n, m, 2))
        self.obs_heading_nm = np.zeros((n, m))
        self.obs_vel_nm2 = np.zeros((n, m, 2))
        self.frame_n = np.zeros(n, dtype=np.int64)
        self.drift_ntm = np.zeros((n, self.max_frames, m))
        k = s.num_sectors    # the tapes are (N, T, num_sectors); "nt16" names the paper's default
        self.sensor_noise_nt16 = np.zeros((n, self.max_frames + 1, k)) if s.sensor_noise_std > 0 else None
        self.sensor_drop_nt16 = (np.zeros((n, self.max_frames + 1, k), dtype=bool)
                                 if s.sensor_dropout > 0 else None)
        self.collisions_n = np.zeros(n, dtype=np.int64)
        self.last_hit_nm = np.zeros((n, m), dtype=bool)
        """Which obstacles the last frame's collision events were with (transient: not in the state)."""
        self.mutations_n = np.zeros(n, dtype=np.int64)
        self.path_length_n = np.zeros(n)
        self.reached_n = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ reset
    def _reset_one(self, i: int) -> None:
        rng = self.rngs[i]
        for _ in range(START_REDRAWS):
            start, target = self._draw_start_target(rng)
            obstacles = self._draw_obstacles(rng, start, target)
            if obstacles is not None:
                break
        else:
            raise RuntimeError("could not place obstacles; the spawn clearances leave no room")
        self.uav_pos_n2[i] = start
        self.target_pos_n2[i] = target
        self.uav_heading_n[i] = heading_towards(start, target)
        self.last_action_n[i] = -1
        self.obs_pos_nm2[i] = obstacles
        self.obs_heading_nm[i], self.obs_vel_nm2[i], self.drift_ntm[i] = self._draw_motion(rng)
        noise, drop = self._draw_sensor_tape(rng, self.sensor_noise_nt16, self.sensor_drop_nt16)
        if noise is not None:
            self.sensor_noise_nt16[i] = noise
        if drop is not None:
            self.sensor_drop_nt16[i] = drop
        self.frame_n[i] = 0
        self.collisions_n[i] = 0
        self.mutations_n[i] = 0
        self.path_length_n[i] = 0.0
        self.reached_n[i] = False

    def _draw_start_target(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        s = self.scenario
        lo, hi = s.margin, s.size - s.margin
        for _ in range(PLACEMENT_ROUNDS):      # the scenario checks that enough of these pairs fit
            if s.placement == "uniform":
                a = rng.uniform(lo, hi, (PLACEMENT_BATCH, 2))
                b = rng.uniform(lo, hi, (PLACEMENT_BATCH, 2))
            else:
                corner = int(rng.integers(4))
                bits = np.array([corner & 1, corner >> 1])
                a = self._in_corner(rng, bits, PLACEMENT_BATCH)
                b = self._in_corner(rng, 1 - bits, PLACEMENT_BATCH)
            d = np.hypot(*(b - a).T)
            ok = np.flatnonzero((d >= s.min_distance) & (d <= s.max_distance))
            if ok.size:
                return a[ok[0]].copy(), b[ok[0]].copy()
        raise RuntimeError("could not place start and target; check min_distance/max_distance")

    def _in_corner(self, rng: np.random.Generator, bits: np.ndarray, k: int) -> np.ndarray:
        s = self.scenario
        u = rng.uniform(s.margin, s.corner_size, (k, 2))
        return np.where(bits == 1, s.size - u, u)

    def _draw_obstacles(self, rng: np.random.Generator, start: np.ndarray, target: np.ndarray) -> np.ndarray | None:
        """The obstacles' start centres (M, 2), or None where this start and target leave them no room (huge
        obstacles: their centres' square can lie inside a spawn clearance); the caller then draws another pair.
        ``start`` and ``target`` may be (K, 2): the centres then keep their clearances from every one of them."""
        s = self.scenario
        r = s.obstacle_radius
        starts, targets = np.atleast_2d(start), np.atleast_2d(target)
        out = np.zeros((0, 2))
        for _ in range(10_000):
            if len(out) >= self.m:
                break
            c = rng.uniform(r, s.size - r, (4 * self.m + 8, 2))
            d_start = np.hypot(*(c[:, None, :] - starts[None]).transpose(2, 0, 1)).min(axis=1)
            d_target = np.hypot(*(c[:, None, :] - targets[None]).transpose(2, 0, 1)).min(axis=1)
            out = np.concatenate([out, c[(d_start >= s.spawn_clear_start) & (d_target >= s.spawn_clear_target)]])
        if len(out) < self.m:
            return None
        return out[: self.m].copy()

    def _draw_motion(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """An episode's obstacle headings (M,), velocities (M, 2) and drift tape (T, M) (zeros without drift)."""
        s = self.scenario
        heading = rng.uniform(-math.pi, math.pi, self.m)
        vel = self.obstacle_speed_m[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        if s.motion == "random_drift" and s.drift_std > 0:
            drift = rng.normal(0.0, s.drift_std, (self.max_frames, self.m))
        else:
            drift = np.zeros((self.max_frames, self.m))
        return heading, vel, drift

    def _draw_sensor_tape(self, rng: np.random.Generator, noise_like: np.ndarray | None,
                          drop_like: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """An episode's sensor noise and dropout tapes, shaped like one row of ``noise_like`` / ``drop_like`` (None
        where the scenario has none)."""
        s = self.scenario
        noise = None if noise_like is None else rng.normal(0.0, s.sensor_noise_std, noise_like.shape[1:])
        drop = None if drop_like is None else rng.random(drop_like.shape[1:]) < s.sensor_dropout
        return noise, drop

    # ------------------------------------------------------------------- step
    def step(self, actions_n: np.ndarray) -> StepEvents:
        """Advance every world one frame with the given heading indices."""
        s = self.scenario
        a = np.asarray(actions_n, dtype=np.int64)
        p0 = self.uav_pos_n2
        bearing_before = np.arctan2(self.target_pos_n2[:, 1] - p0[:, 1], self.target_pos_n2[:, 0] - p0[:, 0])
        step_u = s.uav_speed * UNIT_HEADINGS[a]
        p1 = p0 + step_u

        q0 = self.obs_pos_nm2
        q1, vel, heading = self.obstacles_next()
        hit = self.swept_hits(p0, step_u, q0, q1)
        collisions = hit.sum(axis=1)
        self.last_hit_nm = hit

        # target: the UAV's path passes within target_radius (target is static)
        reached = segment_closest_approach(p0 - self.target_pos_n2, step_u) <= s.target_radius
        out = ((p1 < s.uav_radius) | (p1 > s.size - s.uav_radius)).any(axis=1) & ~reached

        prev = self.last_action_n
        turn = np.abs(a - prev) % NUM_HEADINGS
        turn = np.minimum(turn, NUM_HEADINGS - turn)
        mutation = (prev >= 0) & (turn >= MUTATION_STEPS)

        self.uav_pos_n2 = p1
        self.uav_heading_n = HEADINGS[a].copy()
        self.last_action_n = a.copy()
        self.obs_pos_nm2 = q1
        self.obs_vel_nm2 = vel
        self.obs_heading_nm = np.arctan2(np.sin(heading), np.cos(heading))
        self.frame_n = self.frame_n + 1
        self.collisions_n = self.collisions_n + collisions
        self.mutations_n = self.mutations_n + mutation
        self.path_length_n = self.path_length_n + s.uav_speed
        self.reached_n = self.reached_n | reached
        return StepEvents(collisions, reached, out, mutation, bearing_before)

    def obstacles_next(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, headings) of the obstacles after this frame, (N, M, ...): heading perturbed by
        the episode's drift tape, moved, mirrored at the walls. Changes nothing."""
        t = np.minimum(self.frame_n, self.max_frames - 1)
        return obstacle_motion(self.scenario, self.obs_pos_nm2, self.obs_heading_nm,
                               self.drift_ntm[np.arange(self.n), t], self.obstacle_speed_m)

    def swept_hits(self, p0: np.ndarray, step_u: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """(N, ..., M) bool: the UAV flying from ``p0`` by ``step_u`` ((N, ..., 2) each) enters contact with obstacle
        m, moving from ``q0`` to ``q1`` ((N, M, 2)), within the frame: the closest approach of the relative motion
        is <= the radii's sum and they were not in contact at the frame's start."""
        extra = (1,) * (p0.ndim - 2)            # the UAV's axes between the worlds' and the obstacles'
        q0 = q0.reshape(q0.shape[:1] + extra + q0.shape[1:])
        q1 = q1.reshape(q0.shape)
        d0 = p0[..., None, :] - q0
        dv = step_u[..., None, :] - (q1 - q0)
        reach_r = self.scenario.uav_radius + self.obstacle_radius_m
        in_contact_before = np.sqrt(d0[..., 0] * d0[..., 0] + d0[..., 1] * d0[..., 1]) <= reach_r
        return (segment_closest_approach(d0, dv) <= reach_r) & ~in_contact_before

    # ------------------------------------------------------------ inspection
    def snapshot(self, i: int = 0) -> dict:
        """Read-only ground truth of world i (see DESIGN.md for the keys)."""
        s = self.scenario

        def ro(x: np.ndarray) -> np.ndarray:
            y = np.array(x, dtype=np.float64, copy=True)
            y.setflags(write=False)
            return y

        return {
            "frame": int(self.frame_n[i]),
            "size": float(s.size),
            "uav_pos": ro(self.uav_pos_n2[i]),
            "uav_heading": float(self.uav_heading_n[i]),
            "uav_radius": float(s.uav_radius),
            "uav_speed": float(s.uav_speed),
            "target_pos": ro(self.target_pos_n2[i]),
            "target_radius": float(s.target_radius),
            "obstacle_pos": ro(self.obs_pos_nm2[i]),
            "obstacle_vel": ro(self.obs_vel_nm2[i]),
            "obstacle_radius": ro(self.obstacle_radius_m),
            "obstacle_speed": ro(self.obstacle_speed_m),
        }

    ARRAYS = ("uav_pos_n2", "uav_heading_n", "last_action_n", "target_pos_n2", "obs_pos_nm2", "obs_heading_nm",
              "obs_vel_nm2", "frame_n", "drift_ntm", "collisions_n", "mutations_n", "path_length_n", "reached_n",
              "sensor_noise_nt16", "sensor_drop_nt16")
    """Names of the state arrays (what state_dict saves)."""

    def state_dict(self) -> tuple[dict[str, np.ndarray], list[dict]]:
        """(arrays, generator states): everything needed to continue exactly (JSON-able rng states)."""
        return save_arrays(self, self.ARRAYS)

    def load_state_dict(self, arrays: dict[str, np.ndarray], rng_states: list[dict]) -> None:
        """Restore what state_dict returned (shapes must match this World)."""
        load_arrays(self, self.ARRAYS, arrays, rng_states, "world")

    def clone(self) -> World:
        """An independent deep copy (same future: the episode tape is copied too)."""
        return copy.deepcopy(self)

    def select(self, i: int) -> World:
        """A one-world deep copy of world i (for planners that simulate ahead)."""
        w = copy.copy(self)
        w.n = 1
        for name in self.ARRAYS:
            arr = getattr(self, name)
            setattr(w, name, None if arr is None else arr[i:i + 1].copy())
        w.rngs = [copy.deepcopy(self.rngs[i])]
        return w

    def tile(self, k: int) -> World:
        """A k-world copy of this one-world World (k identical futures)."""
        if self.n != 1:
            raise ValueError("tile() needs a one-world World; use select(i) first")
        w = copy.copy(self)
        w.n = k
        for name in self.ARRAYS:
            arr = getattr(self, name)
            setattr(w, name, None if arr is None else np.repeat(arr, k, axis=0))
        w.rngs = [copy.deepcopy(self.rngs[0]) for _ in range(k)]
        return w
