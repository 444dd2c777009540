"""Dense labels from the simulator's true future: which headings are safe to hold (a training signal).

``heading_clear(world, horizon)`` answers, for every world i and every action heading k at once: if the
UAV held heading k for the next ``horizon`` frames from the world's current state, would it stay free of
collisions and of the boundary? It steps a copy of the worlds (the episode tape included, so the obstacles'
drift is their real future), never the worlds themselves. Reaching the target ends the look
ahead as safe. Ground truth: for training signals only, never for acting. The obstacles' motion does not depend
on the UAV, so it is stepped once for the N worlds and every heading's swept contacts are checked against it.
"""

from __future__ import annotations

import copy

import numpy as np

from uavnav.sim.world import NUM_HEADINGS, UNIT_HEADINGS, World, segment_closest_approach


def heading_clear(world: World, horizon: int = 5) -> np.ndarray:
    """(N, 16) bool: holding heading k for ``horizon`` frames stays collision- and boundary-free."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    s = world.scenario
    w = copy.copy(world)            # the obstacles move the same whatever the UAV flies: once for all 16 headings
    step_u = np.broadcast_to(s.uav_speed * UNIT_HEADINGS, (world.n, NUM_HEADINGS, 2))
    p0 = np.repeat(world.uav_pos_n2[:, None, :], NUM_HEADINGS, axis=1)          # (N, 16, 2)
    target = world.target_pos_n2[:, None, :]
    bad = np.zeros((world.n, NUM_HEADINGS), dtype=bool)
    done = np.zeros_like(bad)
    for _ in range(int(horizon)):
        q0 = w.obs_pos_nm2
        q1, _, heading = w.obstacles_next()
        hit = w.swept_hits(p0, step_u, q0, q1).any(axis=2)
        reached = segment_closest_approach(p0 - target, step_u) <= s.target_radius
        p0 = p0 + step_u
        out = ((p0 < s.uav_radius) | (p0 > s.size - s.uav_radius)).any(axis=2) & ~reached
        bad |= ~done & (hit | out)
        done |= reached | bad
        w.obs_pos_nm2, w.obs_heading_nm = q1, np.arctan2(np.sin(heading), np.cos(heading))
        w.frame_n = w.frame_n + 1
    return ~bad
