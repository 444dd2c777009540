"""The sensor-only tracker `track`: it never reads the world, its estimates match the truth, it dodges."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import uavnav  # noqa: F401
from uavnav.eval import run_episodes
from uavnav.planners import make_planner
from uavnav.planners.track import TrackPlanner, wall_scale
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
        e = state.envs[0]
        truth = env.unwrapped.snapshot()["uav_pos"]
        for axis in (0, 1):
            if e.origin[axis] is not None:
                assert abs(e.origin[axis] + e.pos[axis] - truth[axis]) < 0.5
    # `mixed` starts in a corner square (walls within 100 m): both axes are fixed by then
    assert None not in e.origin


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
        e = state.envs[0]
        snap = env.unwrapped.snapshot()
        # tracks were predicted to this frame; in the tracker's frame (origin at the start)
        q_next = snap["obstacle_pos"] - (snap["uav_pos"] - e.pos)
        for x, cov, misses in zip(e.x, e.p, e.misses):
            if cov[2, 2] > 4.0 or misses or np.hypot(*(x[:2] - e.pos)) > 100.0:   # unconfirmed, coasting, far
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
                                {"bearing": "uniform"}, {"speeds": (5.0, -1.0)}, {"fallback": ((1.0, 2.0),)},
                                {"boxed": (1.0, 2.0)}])
def test_bad_settings_name_the_field(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        TrackPlanner(**kw)



def test_teacher_mode_is_act_and_follows_other_headings():
    """clearances() + advance(flown) equals act() when the flown headings are track's own; with other
    headings flown, its dead reckoning still follows the true UAV."""
    env = gym.make_vec("uavnav/Airspace-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       scenario="mixed", mode="validation")
    obs, _ = env.reset(seed=21)
    start = env.unwrapped.world.uav_pos_n2.copy()
    a_pol, b_pol = make_planner("track", "mixed"), make_planner("track", "mixed")
    sa, sb = a_pol.initial_state(3), b_pol.initial_state(3)
    rng = np.random.default_rng(0)
    for t in range(30):
        clear = b_pol.clearances(obs, sb)
        if t < 15:
            flown, sa = a_pol.act(obs, sa)
            np.testing.assert_array_equal(clear, np.stack([e.clear for e in sa.envs]))
        else:
            flown = rng.integers(0, 16, 3)
        sb = b_pol.advance(obs, sb, flown)
        obs, _, term, trunc, _ = env.step(flown)
        assert not (term | trunc).any()
        np.testing.assert_allclose(np.stack([e.pos for e in sb.envs]) + start, env.unwrapped.world.uav_pos_n2,
                                   atol=1e-9)


def _one_track(planner: TrackPlanner, bearing_deg: float, dist: float = 60.0, std_deg: float = 1.0):
    """An env state with the UAV at the origin and one track at ``bearing_deg`` (lateral std ``std_deg``)."""
    from uavnav.planners.track import _Env

    b = np.radians(bearing_deg)
    e = _Env()
    e.x = np.array([[dist * np.cos(b), dist * np.sin(b), 0.0, 0.0]])
    lat = (dist * np.radians(std_deg)) ** 2
    u = np.array([-np.sin(b), np.cos(b)])
    e.p = np.zeros((1, 4, 4))
    e.p[0, :2, :2] = lat * np.outer(u, u) + 0.3 ** 2 * np.eye(2)
    e.p[0, 2, 2] = e.p[0, 3, 3] = 4.0
    e.misses = np.zeros(1, dtype=np.int64)
    return e


def test_interval_bearing_keeps_an_off_centre_track_where_it_is():
    """A track 8 deg off a sector's centre, detected in that sector for 10 frames: the Gaussian model pulls it
    toward the centre; the interval model, whose likelihood is flat inside the sector, leaves it near 8 deg."""
    r = np.full(16, 100.0)
    r[0] = 59.0                                    # sector 0 (centred on 0 deg) reads the disc's near side
    got = {}
    for model in ("gaussian", "interval"):
        p = TrackPlanner(bearing=model)
        e = _one_track(p, 8.0, std_deg=3.0)
        for _ in range(10):
            p._observe(e, r, 16)
        got[model] = np.degrees(np.arctan2(e.x[0, 1], e.x[0, 0]))
        assert abs(np.hypot(e.x[0, 0], e.x[0, 1]) - 60.0) < 0.5       # the range is used by both
    assert got["gaussian"] < 4.0
    assert abs(got["interval"] - 8.0) < 1.5


def test_interval_bearing_pulls_a_track_outside_the_sector_to_its_edge():
    """The same detection with the track predicted at 14 deg (outside sector 0's 11.25 deg edge): the
    interval update moves it inside, near the edge, not to the centre."""
    r = np.full(16, 100.0)
    r[0] = 59.0
    p = TrackPlanner(bearing="interval")
    e = _one_track(p, 14.0, std_deg=3.0)
    p._observe(e, r, 16)
    b = np.degrees(np.arctan2(e.x[0, 1], e.x[0, 0]))
    assert 8.0 < b < 12.5


def test_speed_hypotheses_have_the_known_speed_and_the_measured_range_rate():
    p = TrackPlanner(speeds=(15.0, 25.0), hyp_sigma=10.0)
    e = _one_track(p, 30.0)
    b = np.radians(30.0)
    e.x[0, 2:] = -10.0 * np.array([np.cos(b), np.sin(b)])      # closing at 10 m/frame, no lateral estimate
    e.p[0, 2:, 2:] = 100.0 * np.eye(2)
    xs, ps = p._hypotheses(e)
    assert xs.shape == (5, 4) and ps.shape == (5, 4, 4)           # the estimate + 2 speeds x 2 sides
    u = np.array([np.cos(b), np.sin(b)])
    np.testing.assert_allclose(xs[1:, 2:] @ u, -10.0, atol=1e-9)
    np.testing.assert_allclose(np.sort(np.hypot(xs[1:, 2], xs[1:, 3])), [15, 15, 25, 25], atol=1e-9)
    # a track whose lateral velocity is already known keeps only the hypotheses near it
    e.p[0, 2:, 2:] = 0.01 * np.eye(2)
    assert p._hypotheses(e)[0].shape[0] == 1
