"""Dense labels from the simulator's true future: which headings are safe to hold (a training signal).

``heading_clear(world, horizon)`` answers, for every world i and every action heading k at once: if the
UAV held heading k for the next ``horizon`` frames from the world's current state, would it stay free of
collisions and of the boundary? It steps a 16-fold copy of the worlds (the episode tape included, so the
obstacles' drift is their real future), never the worlds themselves. Reaching the target ends the look
ahead as safe. Ground truth: for training signals only, never for acting.
"""

from __future__ import annotations

import copy

import numpy as np

from uavnav.sim.world import NUM_HEADINGS, World


def repeat_worlds(world: World, k: int) -> World:
    """A copy of ``world`` with each world repeated ``k`` times in a row (world i -> rows i*k .. i*k+k-1)."""
    w = copy.copy(world)
    w.n = world.n * k
    for name in world.ARRAYS:
        arr = getattr(world, name)
        setattr(w, name, None if arr is None else np.repeat(arr, k, axis=0))
    w.rngs = []            # stepping draws nothing; a reset of the copy would be an error
    return w


def heading_clear(world: World, horizon: int = 5) -> np.ndarray:
    """(N, 16) bool: holding heading k for ``horizon`` frames stays collision- and boundary-free."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    w = repeat_worlds(world, NUM_HEADINGS)
    actions = np.tile(np.arange(NUM_HEADINGS), world.n)
    bad = np.zeros(w.n, dtype=bool)
    done = np.zeros(w.n, dtype=bool)
    for _ in range(int(horizon)):
        ev = w.step(actions)
        bad |= ~done & ((ev.collisions > 0) | ev.out_of_bounds)
        done |= ev.reached | bad
    return ~bad.reshape(world.n, NUM_HEADINGS)
