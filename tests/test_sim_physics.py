"""Physics against brute-force references: swept collisions, reach, walls, obstacle motion, placement."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavnav.sim.scenarios import make_scenario
from uavnav.sim.world import UNIT_HEADINGS, World


def _world(n: int = 1, **overrides) -> World:
    sc = make_scenario("convergence", **overrides)
    w = World(sc, n, "validation")
    for i in range(n):
        w.seed(i, i)
    w.reset(range(n))
    return w


def brute_force_hits(p0, p1, q0, q1, reach, substeps=4000):
    """Sub-step both straight segments; a hit = some sub-step within reach, not in contact at t=0."""
    t = np.linspace(0.0, 1.0, substeps + 1)[:, None, None]
    p = p0[None, None, :] + t * (p1 - p0)[None, None, :]
    q = q0[None] + t * (q1 - q0)[None]
    d = np.linalg.norm(p - q, axis=-1)                       # (T, M)
    return (d.min(axis=0) <= reach) & (d[0] > reach), d.min(axis=0)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    speed=st.floats(0.0, 50.0),
    action=st.integers(0, 15),
)
def test_swept_collision_matches_substepped_reference(seed, speed, action):
    rng = np.random.default_rng(seed)
    w = _world(num_obstacles=10, obstacle_speed=speed, motion="constant_velocity")
    # put obstacles around the UAV so that hits are common
    uav = rng.uniform(120, 380, 2)
    w.uav_pos_n2[0] = uav
    w.obs_pos_nm2[0] = uav + rng.uniform(-speed - 8, speed + 8, (10, 2))
    w.obs_pos_nm2[0] = np.clip(w.obs_pos_nm2[0], 1.0, 499.0)
    before = w.snapshot()
    ev = w.step(np.array([action]))
    after = w.snapshot()
    reach = before["uav_radius"] + before["obstacle_radius"]
    hits, closest = brute_force_hits(before["uav_pos"], after["uav_pos"], before["obstacle_pos"],
                                     after["obstacle_pos"], reach)
    start = np.linalg.norm(before["uav_pos"] - before["obstacle_pos"], axis=1)
    # resolution of the reference: relative motion / substeps; skip razor-edge cases only
    clear = (np.abs(closest - reach) > 0.05) & (np.abs(start - reach) > 1e-6)
    ours = _per_obstacle_hits(before, after)
    assert np.array_equal(ours[clear], hits[clear])
    assert int(ev.collisions[0]) == int(ours.sum())


def _per_obstacle_hits(before, after):
    from uavnav.sim.world import segment_closest_approach

    d0 = before["uav_pos"][None] - before["obstacle_pos"]
    dv = (after["uav_pos"] - before["uav_pos"])[None] - (after["obstacle_pos"] - before["obstacle_pos"])
    reach = before["uav_radius"] + before["obstacle_radius"]
    return (segment_closest_approach(d0, dv) <= reach) & (np.linalg.norm(d0, axis=1) > reach)


def test_fast_obstacle_does_not_tunnel():
    w = _world(num_obstacles=1, obstacle_speed=40.0, motion="constant_velocity")
    w.uav_pos_n2[0] = [250.0, 250.0]
    w.obs_pos_nm2[0, 0] = [230.0, 252.0]            # 20 m to the left, passes right through
    w.obs_heading_nm[0, 0] = 0.0
    ev = w.step(np.array([4]))                      # UAV flies +y (heading pi/2)
    assert ev.collisions[0] == 1
    assert np.linalg.norm(w.obs_pos_nm2[0, 0] - w.uav_pos_n2[0]) > 4.0   # both endpoints are clear


def test_collision_is_an_event_not_every_frame_in_contact():
    w = _world(num_obstacles=1, obstacle_speed=0.0, motion="constant_velocity")
    w.uav_pos_n2[0] = [250.0, 250.0]
    w.obs_pos_nm2[0, 0] = [256.0, 250.0]
    counts = [int(w.step(np.array([0])).collisions[0]) for _ in range(3)]  # fly +x into and through it
    assert counts == [1, 0, 0]


def test_target_reach_is_swept():
    w = _world()
    w.uav_pos_n2[0] = [100.0, 100.0]
    w.target_pos_n2[0] = [102.5, 104.0]            # 4 m from the middle of the segment, >5 m from both ends
    assert np.linalg.norm(w.target_pos_n2[0] - [100, 100]) > 4.7
    ev = w.step(np.array([0]))
    assert ev.reached[0]
    w2 = _world()
    w2.uav_pos_n2[0] = [100.0, 100.0]
    w2.target_pos_n2[0] = [102.5, 106.0]
    assert not w2.step(np.array([0])).reached[0]


@pytest.mark.parametrize("start,action", [((4.0, 250.0), 8), ((496.0, 250.0), 0), ((250.0, 496.0), 4),
                                          ((250.0, 4.0), 12)])
def test_touching_the_boundary(start, action):
    w = _world()
    w.uav_pos_n2[0] = start
    w.target_pos_n2[0] = [250.0, 250.0]
    assert w.step(np.array([action])).out_of_bounds[0]


@pytest.mark.parametrize("motion", ["random_drift", "constant_velocity"])
def test_obstacles_stay_inside_at_constant_speed(motion):
    w = _world(n=4, num_obstacles=12, obstacle_speeds=[5.0, 25.0, 60.0], motion=motion, drift_std=0.3)
    speeds = w.obstacle_speed_m
    for _ in range(300):
        w.step(np.zeros(4, dtype=int))
        r = w.scenario.obstacle_radius
        assert (w.obs_pos_nm2 >= r - 1e-9).all() and (w.obs_pos_nm2 <= 500 - r + 1e-9).all()
        np.testing.assert_allclose(np.linalg.norm(w.obs_vel_nm2, axis=-1), np.broadcast_to(speeds, (4, 12)),
                                   rtol=1e-12)


def test_drift_heading_noise_has_the_pinned_std():
    w = _world(n=8, num_obstacles=12, obstacle_speed=1.0)   # slow: almost no wall reflections
    w.obs_pos_nm2[:] = 250.0
    changes = []
    for _ in range(60):
        h0 = np.arctan2(w.obs_vel_nm2[..., 1], w.obs_vel_nm2[..., 0])
        w.step(np.zeros(8, dtype=int))
        h1 = np.arctan2(w.obs_vel_nm2[..., 1], w.obs_vel_nm2[..., 0])
        changes.append(np.angle(np.exp(1j * (h1 - h0))).ravel())
    c = np.concatenate(changes)
    assert abs(c.std() - 0.05) < 0.004 and abs(c.mean()) < 0.004


def test_constant_velocity_is_straight_until_a_wall():
    w = _world(num_obstacles=5, obstacle_speed=3.0, motion="constant_velocity")
    w.obs_pos_nm2[0] = 250.0
    v0 = w.obs_vel_nm2.copy()
    for _ in range(10):
        w.step(np.zeros(1, dtype=int))
    np.testing.assert_allclose(w.obs_vel_nm2, v0)


def test_placement_and_spawn_clearances():
    for name in ("convergence", "fast", "mixed"):
        sc = make_scenario(name)
        w = World(sc, 200, "training")
        for i in range(200):
            w.seed(i, 1000 + i)
        w.reset(range(200))
        d = np.linalg.norm(w.target_pos_n2 - w.uav_pos_n2, axis=1)
        lo, hi = sc.margin, sc.size - sc.margin
        assert ((w.uav_pos_n2 >= lo) & (w.uav_pos_n2 <= hi)).all()
        assert ((w.target_pos_n2 >= lo) & (w.target_pos_n2 <= hi)).all()
        if name == "mixed":
            assert (d >= 510).all()
            # opposite corner squares: each coordinate within corner_size of opposite walls
            near_low = w.uav_pos_n2 <= sc.corner_size
            assert (near_low | (w.uav_pos_n2 >= sc.size - sc.corner_size)).all()
            assert (near_low == (w.target_pos_n2 >= sc.size - sc.corner_size)).all()
            assert len({tuple(x) for x in near_low.astype(int)}) == 4      # all four corners occur
        else:
            assert ((d >= 250) & (d <= 400)).all()
        ds = np.linalg.norm(w.obs_pos_nm2 - w.uav_pos_n2[:, None], axis=-1)
        dt = np.linalg.norm(w.obs_pos_nm2 - w.target_pos_n2[:, None], axis=-1)
        assert (ds >= 50).all() and (dt >= 20).all()


def test_speed_classes_are_assigned_round_robin():
    w = _world(num_obstacles=12, obstacle_speeds=[5, 15, 25])
    assert sorted(np.bincount(w.obstacle_speed_m.astype(int))[[5, 15, 25]]) == [4, 4, 4]


def test_mutations_count_turns_over_45_degrees():
    w = _world()
    w.uav_pos_n2[0] = [250.0, 250.0]
    w.target_pos_n2[0] = [20.0, 20.0]
    w.obs_pos_nm2[0] = 490.0
    for a in [0, 2, 4, 7, 7, 15, 12]:   # turns: 2, 2, 3*, 0, 8*, 3*  (in 22.5-degree steps)
        w.step(np.array([a]))
    assert w.mutations_n[0] == 3
    assert w.path_length_n[0] == pytest.approx(7 * 5.0)


def test_uav_flies_its_heading_at_its_speed():
    w = _world()
    p0 = w.uav_pos_n2[0].copy()
    w.step(np.array([3]))
    np.testing.assert_allclose(w.uav_pos_n2[0] - p0, 5.0 * UNIT_HEADINGS[3])
