"""The sensor-only tracker `track`: it never reads the world, its estimates match the truth, it dodges."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import uavnav  # noqa: F401
from uavnav.eval import run_episodes
from uavnav.planners import make_planner
from uavnav.planners.track import TrackPlanner, pick_heading, wall_scale
from uavnav.planners.tracker import STATE_KEYS
from uavnav.sim.sensors import wall_distances


def _fly(planner, steps, seed, scenario="mixed", **overrides):
    """Fly one env with world=None; yield (planner state, env) after each step."""
    env = gym.make("uavnav/Airspace-v0", scenario=scenario, mode="validation", **overrides)
    obs, _ = env.reset(seed=seed)
    state = planner.reset_state(planner.initial_state(1), np.ones(1, dtype=bool))
    for _ in range(steps):
        a, state = planner.act(obs[None], state, world=None)
        obs, _, term, trunc, _ = env.step(int(a[0]))
        if term or trunc:
            break
        yield state, env, obs


def test_track_flies_without_the_world():
    p = make_planner("track", "mixed")
    assert p.uses_ground_truth is False
    frames = sum(1 for _ in _fly(p, 60, seed=3))
    assert frames > 10


def test_dead_reckoning_and_wall_fix_match_the_truth():
    """After the walls have been seen, the tracker's absolute position is the UAV's true centre."""
    p = make_planner("track", "mixed")
    for state, env, _ in _fly(p, 40, seed=11):
        origin, pos = state["trk_origin"][0], state["trk_pos"][0]
        truth = env.unwrapped.snapshot()["uav_pos"]
        for axis in (0, 1):
            if not np.isnan(origin[axis]):
                assert abs(origin[axis] + pos[axis] - truth[axis]) < 0.5
    # `mixed` starts in a corner square (walls within 100 m): both axes are fixed by then
    assert not np.isnan(origin).any()


def test_wall_scale_matches_the_sensor():
    """The tracker's wall model is the sensor's: predicted wall readings equal wall_distances."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(3, 497, (50, 2))
    scale = wall_scale(16)
    perp = np.stack([500 - pos[:, 0], 500 - pos[:, 1], pos[:, 0], pos[:, 1]], axis=1)
    with np.errstate(invalid="ignore"):
        pred = np.where(np.isfinite(scale)[None], perp[:, :, None] * np.where(np.isfinite(scale), scale, 0)[None],
                        np.inf).min(axis=1)
    np.testing.assert_allclose(pred, wall_distances(pos, 500.0), rtol=1e-12)


def test_tracks_follow_constant_velocity_obstacles():
    """With straight-moving obstacles every confirmed track sits near a true obstacle with its velocity."""
    p = make_planner("track", "convergence")
    checked = 0
    for state, env, _ in _fly(p, 30, seed=5, scenario="convergence", motion="constant_velocity",
                              obstacle_speed=10.0, num_obstacles=12):
        pos = state["trk_pos"][0]
        snap = env.unwrapped.snapshot()
        # tracks were predicted to this frame; in the tracker's frame (origin at the start)
        q_next = snap["obstacle_pos"] - (snap["uav_pos"] - pos)
        for x, cov, misses in zip(state["trk_x"][0], state["trk_p"][0], state["trk_misses"][0]):
            if misses != 0 or cov[2, 2] > 4.0 or np.hypot(*(x[:2] - pos)) > 100.0:   # empty, unconfirmed, coasting, far
                continue
            j = np.argmin(np.hypot(*(q_next - x[:2]).T))
            assert np.hypot(*(q_next[j] - x[:2])) < 5.0
            assert np.hypot(*(snap["obstacle_vel"][j] - x[2:])) < 2.0
            checked += 1
    assert checked > 5


def test_track_dodges_better_than_greedy():
    greedy = run_episodes(make_planner("greedy", "mixed"), "mixed", "validation", 40, seed=9)
    track = run_episodes(make_planner("track", "mixed"), "mixed", "validation", 40, seed=9)
    sr_g = np.mean([r["success"] for r in greedy])
    sr_t = np.mean([r["success"] for r in track])
    assert sr_t >= sr_g + 0.15
    assert sum(r["collisions"] for r in track) < 0.5 * sum(r["collisions"] for r in greedy)
    assert all(r["reached"] for r in track)


@pytest.mark.parametrize("kw", [{"horizon": 0}, {"margin": -1.0}, {"gate": float("nan")}, {"max_misses": 1.5},
                                {"max_tracks": 0}, {"wall_frames": True}])
def test_bad_settings_name_the_field(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        TrackPlanner(**kw)



def test_the_tracker_is_act_and_follows_other_headings():
    """The planner's tracker, observe + predict(flown), equals act() when the flown headings are track's own; with
    other headings flown, its dead reckoning still follows the true UAV."""
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=21)
    start = env.unwrapped.world.uav_pos_n2.copy()
    planner = make_planner("track", "mixed")
    front = planner.tracker(16)
    sa, sb = planner.initial_state(3), front.initial_state(3)
    rng = np.random.default_rng(0)
    for t in range(30):
        clear, mid = front.observe(obs, sb)
        if t < 15:
            flown, sa = planner.act(obs, sa)
            assert ((clear[np.arange(3), flown] > 0) | ~(clear > 0).any(axis=1)).all()   # a clear one, if any
        else:
            flown = rng.integers(0, 16, 3)
        sb = front.predict(mid, flown)
        if t < 15:
            for k in STATE_KEYS:
                np.testing.assert_array_equal(sb[k], sa[k])
        obs, _, term, trunc, _ = env.step(flown)
        assert not (term | trunc).any()
        np.testing.assert_allclose(sb["trk_pos"] + start, env.unwrapped.world.uav_pos_n2, atol=1e-9)


def test_a_world_flies_the_same_alone_or_in_a_batch():
    """Every row is computed on its own: 5 worlds batched give each world's clearances and tracks bit for bit as
    flown alone (the graph's only cross-row quantity, the slots in use, changes nothing)."""
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=5, vectorization_mode="vector_entry_point",
                       scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=2)
    front = make_planner("track", "mixed").tracker(16)
    batch = front.initial_state(5)
    alone = [front.initial_state(1) for _ in range(5)]
    rng = np.random.default_rng(1)
    most = 0
    for _ in range(40):
        a = rng.integers(0, 16, 5)
        clear, mid = front.observe(obs, batch)
        batch = front.predict(mid, a)
        for i in range(5):
            c1, m1 = front.observe(obs[i:i + 1], alone[i])
            np.testing.assert_array_equal(c1[0], clear[i])
            alone[i] = front.predict(m1, a[i:i + 1])
            for k in STATE_KEYS:
                np.testing.assert_array_equal(alone[i][k][0], batch[k][i])
        most = max(most, int((batch["trk_misses"] >= 0).sum()))
        obs, _, term, trunc, _ = env.step(a)
        if (term | trunc).any():
            break
    assert most >= 3                                             # there were tracks to compare


def test_bad_observations_and_actions_name_what_is_wrong():
    front = make_planner("track", "mixed").tracker(16)
    with pytest.raises(ValueError, match="observations"):
        front.observe(np.zeros((2, 10), np.float32), front.initial_state(2))
    _, mid = front.observe(np.ones((2, 18), np.float32), front.initial_state(2))
    with pytest.raises(ValueError, match="3 actions for 2 worlds"):
        front.predict(mid, np.zeros(3, np.int64))


def test_pick_heading_takes_the_clear_one_nearest_the_target_else_the_least_blocked():
    clear = np.full((3, 16), -5.0)
    clear[0, [3, 6]] = 1.0                                   # clear: 3 and 6; the target at 5.2 -> 6
    clear[1, [4, 6]] = 1.0                                   # a tie at 5.0: the last heading (4) wins
    clear[2, 9] = -0.5                                       # none clear: the least blocked
    got = pick_heading(clear, np.array([5.2, 5.0, 0.0]), np.array([-1, 4, -1]))
    np.testing.assert_array_equal(got, [6, 4, 9])
