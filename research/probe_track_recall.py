"""How well do `track`'s clearances predict the simulator's look-ahead labels? (docs/findings.md)

32 `mixed` training envs flown by `track` with 20 % random headings for 600 steps (seed 777). Each frame, a
heading is "unsafe" by the truth when holding it for H frames collides or leaves the airspace
(`heading_clear`), and by `track` when its clearance is <= 0. Prints recall of the unsafe labels and false
alarms on the safe ones, for H = 3 and 5: the reference a learnt predictor of the same labels is held to.

    python research/probe_track_recall.py
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import uavnav  # noqa: F401
from uavnav.planners import make_planner
from uavnav.planners.track import pick_heading
from uavnav.sim.lookahead import heading_clear
from uavnav.sim.world import UNIT_HEADINGS


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    n = 32
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       scenario="mixed", mode="training")
    world = env.unwrapped.world
    pol = make_planner("track", "mixed")
    front = pol.tracker(16)                             # the planner's batched tracker: observe, then predict
    obs, _ = env.reset(seed=777)
    state = pol.reset_state(pol.initial_state(n), np.ones(n, bool))
    rng = np.random.default_rng(0)
    counts = {h: np.zeros(4) for h in (3, 5)}           # hits, unsafe, false alarms, safe
    skip = np.zeros(n, bool)                            # next_step autoreset: this step only resets
    for _ in range(600):
        labels = {h: heading_clear(world, h) for h in counts}
        clear, mid = front.observe(obs, state)                      # this frame's, before any heading is flown
        off = pol.target.target_offset(obs, state["offset"])
        want = np.arctan2(off[:, 1], off[:, 0]) / (2 * np.pi) * 16
        flown = pick_heading(clear, want, state["last"])
        flown = np.where(rng.random(n) < 0.2, rng.integers(0, 16, n), flown)
        for h, y in labels.items():
            y, unsafe_pred = y[~skip], clear[~skip] <= 0
            counts[h] += [(unsafe_pred & ~y).sum(), (~y).sum(), (unsafe_pred & y).sum(), y.sum()]
        state = {**front.predict(mid, flown), "offset": off - pol.uav_speed * UNIT_HEADINGS[flown], "last": flown}
        obs, _, term, trunc, _ = env.step(flown)
        if skip.any():
            state = pol.reset_state(state, skip)
        skip = term | trunc
    for h, (tp, p, fp, neg) in counts.items():
        print(f"horizon {h}: unsafe rate {p / (p + neg):.3f}, recall {tp / p:.3f}, false alarms {fp / neg:.3f}")


if __name__ == "__main__":
    main()
