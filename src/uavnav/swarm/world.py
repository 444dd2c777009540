"""The batched multi-UAV airspace: E independent worlds of N UAVs each, stepped together in numpy.

Every UAV flies as the single UAV of :class:`uavnav.sim.world.World` does (16 headings, ``uav_speed`` a frame, the
same target and wall tests), among the same drifting obstacles, which all UAVs of a world share. Shape suffixes
of the arrays: ``_e`` worlds, ``_n`` UAVs, ``_m`` obstacles, ``_t`` frames, ``_s`` sectors.

- Placement. Each UAV's start and target are drawn like the single UAV's (the same draw, from the world's own
  generator, UAV 0 first), redrawn until its start lies at least :func:`separation` from every earlier UAV's
  start and its target as far from every earlier target; the obstacles keep their spawn clearances from every
  start and every target. With one UAV the draws are the single world's, number for number.
- Bodies. A UAV that is ``active`` (still in the episode) is a disc of ``uav_radius`` to the others: their
  rangefinders see it, and a contact is a collision for both. A UAV that has left (the caller clears its
  ``active`` flag) stays where it left, is no longer a body and no longer moves.
- Swept contacts. Within a frame every body moves on the straight segment from its position before the step to
  its position after it; a contact of two UAVs is the event: closest approach of the two segments
  <= 2 * uav_radius, and not already in contact at the frame's start (the rule of the obstacle collisions, with
  the relative motion of the two UAVs).
- Respawn (:meth:`SwarmWorld.respawn`, the training airspaces of ``SwarmAirspace(respawn=True)``): one UAV starts a
  new episode while its airspace flies on, placed as at the reset but apart from the UAVs flying now and from the
  obstacles where they are now; it covers its target from its own frames flown (``uav_clock``).
- Tapes. Every random number an episode uses is drawn at reset: the obstacles' drift (per world) and the sensor
  noise and dropout (per UAV), so a step is pure arithmetic and world i evolves as it would alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavnav.sim import sensors
from uavnav.sim.scenarios import MODES, Scenario, check_choice
from uavnav.sim.world import (
    HEADINGS,
    MUTATION_STEPS,
    NUM_HEADINGS,
    START_REDRAWS,
    UNIT_HEADINGS,
    Airspaces,
    World,
    heading_towards,
    load_arrays,
    obstacle_motion,
    save_arrays,
)
from uavnav.sim.world import segment_closest_approach as closest_approach

PLACE_TRIES = 1000
"""Start/target pairs drawn for one UAV before giving up (the room check keeps a failure out of reach)."""
MAX_COVERAGE = 0.1
"""The most UAVs a scenario takes: their discs of diameter :func:`separation` cover at most this fraction of the
area their starts are drawn in (and likewise their targets), so that a UAV drawn at random finds room."""


def separation(scenario: Scenario) -> float:
    """Least distance between two UAVs' starts (and between two targets), metres:
    2 * (uav_radius + max(uav_speed, target_radius)). Two UAVs that far apart cannot touch in the first frame,
    and two UAVs at their targets do not touch."""
    s = scenario
    return 2.0 * (s.uav_radius + max(s.uav_speed, s.target_radius))


def max_uavs(scenario: Scenario) -> int:
    """The most UAVs :class:`SwarmWorld` places in ``scenario`` (at least 1); see :data:`MAX_COVERAGE`."""
    s, d = scenario, separation(scenario)
    area = (s.size - 2 * s.margin + d) ** 2
    if s.placement == "corners":
        area = min(area, 4 * (s.corner_size - s.margin + d) ** 2)
    return max(1, int(MAX_COVERAGE * area / (math.pi * d * d / 4)))


def check_num_uavs(num_uavs: object, scenario: Scenario) -> int:
    """``num_uavs`` as an int; ValueError naming it if it is not an integer >= 1 or more than the scenario holds."""
    if isinstance(num_uavs, (bool, np.bool_)) or not isinstance(num_uavs, (int, np.integer)) or num_uavs < 1:
        raise ValueError(f"num_uavs must be an integer >= 1, got {num_uavs!r}")
    cap = max_uavs(scenario)
    if num_uavs > cap:
        raise ValueError(f"num_uavs={num_uavs} is too many to place in scenario {scenario.name!r}: at most {cap} UAVs "
                         f"fit with starts (and targets) {separation(scenario):g} m apart (placement="
                         f"{scenario.placement!r}, size={scenario.size:g}, margin={scenario.margin:g})")
    return int(num_uavs)


@dataclass
class SwarmEvents:
    """What happened in one frame, per UAV (arrays of shape (E, N); zero / False for UAVs that had left)."""

    collisions: np.ndarray
    """New obstacle collision events (entering contact) this frame."""
    uav_collisions: np.ndarray
    """New UAV-UAV collision events this frame (each contact counts for both UAVs)."""
    reached: np.ndarray
    """The UAV's path passed within target_radius of its target."""
    out_of_bounds: np.ndarray
    """The UAV's disc touched the boundary (and its target was not reached)."""
    mutation: np.ndarray
    """The flown heading changed by more than 45 degrees from the previous frame's."""
    bearing_before: np.ndarray
    """Bearing from the UAV to its target at the frame's start, radians."""


class SwarmWorld(Airspaces):
    """E airspaces of one scenario with N UAVs each, in one set of arrays (see the module doc)."""

    def __init__(self, scenario: Scenario, num_worlds: int = 1, num_uavs: int = 1, mode: str = "training") -> None:
        check_choice("mode", mode, MODES)
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, int) or num_worlds < 1:
            raise ValueError(f"num_worlds must be a positive integer, got {num_worlds!r}")
        self.n = check_num_uavs(num_uavs, scenario)
        self.scenario, self.mode, self.e, self.m = scenario, mode, num_worlds, scenario.num_obstacles
        self.max_frames = scenario.max_frames(mode)
        self.separation = separation(scenario)
        self._placer = World(scenario, 1, mode)        # draws a start/target pair exactly as the single world
        self.obstacle_speed_m = self._placer.obstacle_speed_m
        self.obstacle_radius_m = self._placer.obstacle_radius_m
        e, n, m, k = self.e, self.n, self.m, scenario.num_sectors
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(e)]
        self.uav_pos_en2 = np.zeros((e, n, 2))
        self.uav_heading_en = np.zeros((e, n))
        self.last_action_en = np.full((e, n), -1, dtype=np.int64)
        self.target_pos_en2 = np.zeros((e, n, 2))
        self.active_en = np.zeros((e, n), dtype=bool)
        self.obs_pos_em2 = np.zeros((e, m, 2))
        self.obs_heading_em = np.zeros((e, m))
        self.obs_vel_em2 = np.zeros((e, m, 2))
        self.frame_e = np.zeros(e, dtype=np.int64)
        self.drift_etm = np.zeros((e, self.max_frames, m))
        t = self.max_frames + 1
        self.sensor_noise_ents = np.zeros((e, n, t, k)) if scenario.sensor_noise_std > 0 else None
        self.sensor_drop_ents = np.zeros((e, n, t, k), dtype=bool) if scenario.sensor_dropout > 0 else None
        self.collisions_en = np.zeros((e, n), dtype=np.int64)
        self.uav_collisions_en = np.zeros((e, n), dtype=np.int64)
        self.mutations_en = np.zeros((e, n), dtype=np.int64)
        self.path_length_en = np.zeros((e, n))
        self.reached_en = np.zeros((e, n), dtype=bool)
        self.frames_en = np.zeros((e, n), dtype=np.int64)
        """Frames each UAV has flown in this episode (the world's frame until it left)."""
        self._not_self_nn = ~np.eye(n, dtype=bool)
        self.uav_clock = False
        """True (the respawning airspaces): a UAV's target is covered from its own ``frames_en``, not the world's
        frame (a UAV that respawned starts its own clock); False: the world's frame, as the single world."""

    # ------------------------------------------------------------------ reset (seed, reset: Airspaces's)
    def _reset_one(self, i: int) -> None:
        rng = self.rngs[i]
        for _ in range(START_REDRAWS):
            starts, targets = self._draw_starts_targets(rng)
            obstacles = self._placer._draw_obstacles(rng, starts, targets)
            if obstacles is not None:
                break
        else:
            raise RuntimeError("could not place obstacles; the spawn clearances leave no room")
        self.uav_pos_en2[i] = starts
        self.target_pos_en2[i] = targets
        self.uav_heading_en[i] = [heading_towards(a, b) for a, b in zip(starts, targets)]
        self.last_action_en[i] = -1
        self.obs_pos_em2[i] = obstacles
        self.obs_heading_em[i], self.obs_vel_em2[i], self.drift_etm[i] = self._placer._draw_motion(rng)
        noise, drop = self._placer._draw_sensor_tape(rng, self.sensor_noise_ents, self.sensor_drop_ents)
        if noise is not None:
            self.sensor_noise_ents[i] = noise
        if drop is not None:
            self.sensor_drop_ents[i] = drop
        self.frame_e[i] = 0
        for arr in (self.collisions_en, self.uav_collisions_en, self.mutations_en, self.path_length_en,
                    self.reached_en, self.frames_en):
            arr[i] = 0
        self.active_en[i] = True

    def _draw_starts_targets(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(starts (N, 2), targets (N, 2)): each UAV's pair drawn as the single world's, apart from the earlier ones."""
        starts, targets = np.zeros((self.n, 2)), np.zeros((self.n, 2))
        for u in range(self.n):
            for _ in range(PLACE_TRIES):
                a, b = self._placer._draw_start_target(rng)
                if u == 0 or (np.hypot(*(starts[:u] - a).T).min() >= self.separation
                              and np.hypot(*(targets[:u] - b).T).min() >= self.separation):
                    starts[u], targets[u] = a, b
                    break
            else:
                raise ValueError(f"num_uavs={self.n} is too many to place: UAV {u} found no start and target "
                                 f"{self.separation:g} m from the others' in {PLACE_TRIES} draws")
        return starts, targets

    def respawn(self, i: int, u: int) -> None:
        """UAV u of world i starts a new episode where the airspace is: a start and target drawn as at the reset
        (the world's own generator), the start :attr:`separation` from every other flying UAV's position and its
        target as far from their targets, the start ``spawn_clear_start`` from every obstacle's centre; its
        heading towards the target, no heading flown yet, its indicators at zero, flying again. RuntimeError if
        no draw of :data:`PLACE_TRIES` fits."""
        s, rng = self.scenario, self.rngs[i]
        flying = self.active_en[i] & (np.arange(self.n) != u)
        pos, tgt, obs = self.uav_pos_en2[i, flying], self.target_pos_en2[i, flying], self.obs_pos_em2[i]
        for _ in range(PLACE_TRIES):
            a, b = self._placer._draw_start_target(rng)
            if (np.hypot(*(pos - a).T).min(initial=np.inf) >= self.separation
                    and np.hypot(*(tgt - b).T).min(initial=np.inf) >= self.separation
                    and np.hypot(*(obs - a).T).min(initial=np.inf) >= s.spawn_clear_start):
                break
        else:
            raise RuntimeError(f"UAV {u} of world {i} found no start and target to respawn at in {PLACE_TRIES} "
                               "draws (the other UAVs' separation and the obstacles' spawn clearance)")
        self.uav_pos_en2[i, u], self.target_pos_en2[i, u] = a, b
        self.uav_heading_en[i, u] = heading_towards(a, b)
        self.last_action_en[i, u] = -1
        for arr in (self.collisions_en, self.uav_collisions_en, self.mutations_en, self.path_length_en,
                    self.reached_en, self.frames_en):
            arr[i, u] = 0
        self.active_en[i, u] = True

    STATE = ("uav_pos_en2", "uav_heading_en", "last_action_en", "target_pos_en2", "active_en", "obs_pos_em2",
             "obs_heading_em", "obs_vel_em2", "frame_e", "drift_etm", "sensor_noise_ents", "sensor_drop_ents",
             "collisions_en", "uav_collisions_en", "mutations_en", "path_length_en", "reached_en", "frames_en")
    """The state arrays (what :meth:`state_dict` saves)."""

    def state_dict(self) -> tuple[dict[str, np.ndarray], list[dict]]:
        """(arrays, generator states): everything to continue exactly (JSON-able generator states)."""
        return save_arrays(self, self.STATE)

    def load_state_dict(self, arrays: dict[str, np.ndarray], rng_states: list[dict]) -> None:
        """Restore what :meth:`state_dict` returned (ValueError naming an array of another shape)."""
        load_arrays(self, self.STATE, arrays, rng_states, "swarm")

    # ------------------------------------------------------------------- step
    def step(self, actions_en: np.ndarray) -> SwarmEvents:
        """Advance every world one frame; ``actions_en`` (E, N) heading indices (ignored for UAVs that left)."""
        s, act = self.scenario, self.active_en
        a = np.where(act, np.asarray(actions_en, dtype=np.int64), 0)
        p0 = self.uav_pos_en2
        delta = self.target_pos_en2 - p0
        bearing_before = np.arctan2(delta[..., 1], delta[..., 0])
        step_u = np.where(act[..., None], s.uav_speed * UNIT_HEADINGS[a], 0.0)
        p1 = p0 + step_u
        q0 = self.obs_pos_em2
        q1, vel, heading = self._move_obstacles()

        # swept obstacle collisions: closest approach of the relative motion within the frame
        d0 = p0[:, :, None, :] - q0[:, None, :, :]
        dv = step_u[:, :, None, :] - (q1 - q0)[:, None, :, :]
        reach_r = s.uav_radius + self.obstacle_radius_m
        in_contact_before = np.sqrt(np.einsum("...i,...i->...", d0, d0)) <= reach_r
        hit = (closest_approach(d0, dv) <= reach_r) & ~in_contact_before & act[..., None]
        collisions = hit.sum(axis=2)
        uav_collisions = self._uav_contacts(p0, step_u)

        reached = (closest_approach(p0 - self.target_pos_en2, step_u) <= s.target_radius) & act
        out = ((p1 < s.uav_radius) | (p1 > s.size - s.uav_radius)).any(axis=-1) & ~reached & act
        prev = self.last_action_en
        turn = np.abs(a - prev) % NUM_HEADINGS
        turn = np.minimum(turn, NUM_HEADINGS - turn)
        mutation = (prev >= 0) & (turn >= MUTATION_STEPS) & act

        self.uav_pos_en2 = p1
        self.uav_heading_en = np.where(act, HEADINGS[a], self.uav_heading_en)
        self.last_action_en = np.where(act, a, self.last_action_en)
        self.obs_pos_em2, self.obs_vel_em2 = q1, vel
        self.obs_heading_em = np.arctan2(np.sin(heading), np.cos(heading))
        self.frame_e = self.frame_e + 1
        self.frames_en = self.frames_en + act
        self.collisions_en = self.collisions_en + collisions
        self.uav_collisions_en = self.uav_collisions_en + uav_collisions
        self.mutations_en = self.mutations_en + mutation
        self.path_length_en = np.where(act, self.path_length_en + s.uav_speed, self.path_length_en)
        self.reached_en = self.reached_en | reached
        return SwarmEvents(collisions, uav_collisions, reached, out, mutation, bearing_before)

    def _move_obstacles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, headings) of the obstacles after this frame: perturb, move, mirror at the walls."""
        t = np.minimum(self.frame_e, self.max_frames - 1)
        return obstacle_motion(self.scenario, self.obs_pos_em2, self.obs_heading_em,
                               self.drift_etm[np.arange(self.e), t], self.obstacle_speed_m)

    def _uav_contacts(self, p0: np.ndarray, step_u: np.ndarray) -> np.ndarray:
        """(E, N) new UAV-UAV contacts of each UAV this frame (the swept rule, between active UAVs)."""
        if self.n == 1:
            return np.zeros((self.e, 1), dtype=np.int64)
        act = self.active_en
        d0 = p0[:, :, None, :] - p0[:, None, :, :]                  # (E, N, N, 2): UAV u minus UAV v
        dv = step_u[:, :, None, :] - step_u[:, None, :, :]
        reach_r = 2.0 * self.scenario.uav_radius
        pair = act[:, :, None] & act[:, None, :] & self._not_self_nn
        in_contact_before = np.sqrt(np.einsum("...i,...i->...", d0, d0)) <= reach_r
        hit = (closest_approach(d0, dv) <= reach_r) & ~in_contact_before & pair
        return hit.sum(axis=2)

    # ---------------------------------------------------------------- sensing
    def range_distances(self, rows: np.ndarray | None = None, only: np.ndarray | None = None) -> np.ndarray:
        """(E, N, S) per-sector distances (metres, capped at the sensor range, no noise) to the obstacles, the other
        active UAVs and the walls; of worlds ``rows`` only, (len(rows), N, S), if given. ``only``: a bool mask of
        the same (rows, N) shape; the UAVs outside it are not sensed (they read the sensor range)."""
        s, n, k = self.scenario, self.n, self.scenario.num_sectors
        rows = np.arange(self.e) if rows is None else np.asarray(rows, dtype=np.int64)
        e = len(rows)
        uav = self.uav_pos_en2[rows]
        bodies = np.broadcast_to(self.obs_pos_em2[rows, None], (e, n, self.m, 2))
        radii = self.obstacle_radius_m
        if n > 1:                      # the other UAVs are bodies too (one call: the nearest of all)
            bodies = np.concatenate([bodies, self._bodies(rows)], axis=2)
            radii = np.concatenate([radii, np.full(n, s.uav_radius)])
        if only is None or only.all():
            uav, bodies = uav.reshape(e * n, 2), bodies.reshape(e * n, -1, 2)
        else:
            uav, bodies = uav[only], bodies[only]
        d = sensors.obstacle_distances(uav, bodies, radii, k)
        d = np.minimum(np.minimum(d, sensors.wall_distances(uav, s.size, k)), s.sensor_range)
        if only is None or only.all():
            return d.reshape(e, n, k)
        out = np.full((e, n, k), float(s.sensor_range))
        out[only] = d
        return out

    def _bodies(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), N, N, 2): for observer u, the centres of the other UAVs; itself and UAVs that left are moved
        out of every sensor's reach."""
        s, p = self.scenario, self.uav_pos_en2[rows]
        visible = self.active_en[rows, None, :] & self._not_self_nn[None]
        far = p[:, :, None, :] + np.array([10.0 * (s.size + s.sensor_range), 0.0])
        return np.where(visible[..., None], p[:, None, :, :], far)

    def clearances(self) -> tuple[np.ndarray, np.ndarray]:
        """(d_obstacle, d_uav), (E, N) each, metres capped at the sensor range: from the UAV's centre to the
        nearest body surface (obstacle or other active UAV) and to the nearest other active UAV's surface."""
        s = self.scenario
        c = self.obs_pos_em2[:, None, :, :] - self.uav_pos_en2[:, :, None, :]
        d_obs = (np.hypot(c[..., 0], c[..., 1]) - self.obstacle_radius_m).min(axis=2, initial=np.inf)
        d_uav = np.full((self.e, self.n), np.inf)
        if self.n > 1:
            c = self.uav_pos_en2[:, None, :, :] - self.uav_pos_en2[:, :, None, :]
            d = np.hypot(c[..., 0], c[..., 1]) - s.uav_radius
            visible = self.active_en[:, None, :] & self._not_self_nn[None]
            d_uav = np.where(visible, d, np.inf).min(axis=2)
        return (np.clip(np.minimum(d_obs, d_uav), 0.0, s.sensor_range),
                np.clip(d_uav, 0.0, s.sensor_range))

    def target_features(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(d_target metres, bearing radians) from each UAV to its target, ground truth, (E, N) each (or of rows)."""
        delta = self.target_pos_en2 - self.uav_pos_en2
        if rows is not None:
            delta = delta[rows]
        return np.hypot(delta[..., 0], delta[..., 1]), np.arctan2(delta[..., 1], delta[..., 0])

    def target_visible(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(E, N) bool (or (len(rows), N)): the targets' positions are available this frame."""
        frame = self.frame_e if rows is None else self.frame_e[rows]
        c = self.scenario.cover_target_from
        if self.uav_clock:
            own = self.frames_en if rows is None else self.frames_en[rows]
            return np.ones(own.shape, dtype=bool) if c < 0 else own < c
        vis = np.ones(len(frame), dtype=bool) if c < 0 else frame < c
        return np.broadcast_to(vis[:, None], (len(frame), self.n)).copy()

    def observe(self, distances_ens: np.ndarray | None = None, rows: np.ndarray | None = None) -> np.ndarray:
        """(E, N, S + 2) float32: every UAV's observation, laid out as the single UAV's (:mod:`uavnav.sim.sensors`);
        of worlds ``rows`` only if given. ``distances_ens``: their :meth:`range_distances` if already computed."""
        s = self.scenario
        rows = np.arange(self.e) if rows is None else np.asarray(rows, dtype=np.int64)
        if distances_ens is None:
            distances_ens = self.range_distances(rows)
        readings = distances_ens / s.sensor_range
        t = np.minimum(self.frame_e[rows], self.max_frames)
        if self.sensor_noise_ents is not None:
            readings = np.clip(readings + self.sensor_noise_ents[rows, :, t], 0.0, 1.0)
        if self.sensor_drop_ents is not None:
            readings = np.where(self.sensor_drop_ents[rows, :, t], 1.0, readings)
        d_target, bearing = self.target_features(rows)
        tgt = np.stack([np.minimum(d_target / s.diagonal, 1.0), bearing / np.pi], axis=-1)
        tgt = np.where(self.target_visible(rows)[..., None], tgt, sensors.COVERED)
        return np.concatenate([readings, tgt], axis=-1).astype(np.float32)

    def snapshot(self, i: int = 0) -> dict:
        """Read-only ground truth of world i: the single world's keys, with one row per UAV for the UAV's and
        the target's, and ``active``."""
        s = self.scenario

        def ro(x: np.ndarray) -> np.ndarray:
            y = np.array(x, copy=True)
            y.setflags(write=False)
            return y

        return {
            "frame": int(self.frame_e[i]), "size": float(s.size),
            "uav_pos": ro(self.uav_pos_en2[i]), "uav_heading": ro(self.uav_heading_en[i]),
            "uav_radius": float(s.uav_radius), "uav_speed": float(s.uav_speed), "active": ro(self.active_en[i]),
            "target_pos": ro(self.target_pos_en2[i]), "target_radius": float(s.target_radius),
            "obstacle_pos": ro(self.obs_pos_em2[i]), "obstacle_vel": ro(self.obs_vel_em2[i]),
            "obstacle_radius": ro(self.obstacle_radius_m), "obstacle_speed": ro(self.obstacle_speed_m),
        }
