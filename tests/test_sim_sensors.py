"""Sensors against brute-force references: rangefinder by ray-marching and by dense boundary sampling."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uavnav.sim import sensors
from uavnav.sim.scenarios import make_scenario
from uavnav.sim.world import HEADINGS, World

HALF = np.pi / 16


def _sector_of(angles: np.ndarray) -> np.ndarray:
    """(P, 16) bool: which sectors hold each direction (edges belong to both neighbours)."""
    diff = np.abs(np.angle(np.exp(1j * (angles[:, None] - HEADINGS[None, :]))))
    return diff <= HALF + 1e-12


def sampled_reference(uav, obs_pos, obs_r, size=500.0, sensor_range=100.0, k=20000):
    """Nearest obstacle-boundary or wall point per sector by dense sampling, capped at the range."""
    best = np.full(16, sensor_range)
    pts = []
    phi = np.linspace(0, 2 * np.pi, k, endpoint=False)
    for c, r in zip(obs_pos, obs_r):
        if np.linalg.norm(c - uav) <= r:
            return np.zeros(16)
        pts.append(c + r * np.stack([np.cos(phi), np.sin(phi)], 1))
    s = np.linspace(0, size, 50001)
    z = np.zeros_like(s)
    pts += [np.stack([s, z], 1), np.stack([s, z + size], 1), np.stack([z, s], 1), np.stack([z + size, s], 1)]
    p = np.concatenate(pts) - uav
    d = np.hypot(p[:, 0], p[:, 1])
    keep = d <= sensor_range
    p, d = p[keep], d[keep]
    inside = _sector_of(np.arctan2(p[:, 1], p[:, 0]))
    for j in range(16):
        if inside[:, j].any():
            best[j] = min(best[j], d[inside[:, j]].min())
    return best


def ray_march_reference(uav, obs_pos, obs_r, size=500.0, sensor_range=100.0, rays=181, step=0.5):
    """March rays (edges included) outwards; refine the first hit by bisection; min over the sector's rays."""
    out = np.full(16, sensor_range)
    for j in range(16):
        ang = HEADINGS[j] + np.linspace(-HALF, HALF, rays)
        u = np.stack([np.cos(ang), np.sin(ang)], 1)                        # (R, 2)

        def blocked(t, u=u):                                               # t: (R, S)
            p = uav[None, None, :] + t[..., None] * u[:, None, :]
            wall = (p < 0).any(-1) | (p > size).any(-1)
            dd = np.linalg.norm(p[:, :, None, :] - obs_pos[None, None], axis=-1)
            return wall | (dd <= obs_r[None, None]).any(-1)

        ts = np.arange(0.0, sensor_range + step, step)
        b = blocked(np.broadcast_to(ts, (rays, ts.size)))
        first = np.where(b.any(1), b.argmax(1), -1)
        for ri in np.flatnonzero(first >= 0):
            hi = ts[first[ri]]
            lo = max(hi - step, 0.0)
            if first[ri] == 0:
                return np.zeros(16)
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if _blocked_one(uav, u[ri], mid, obs_pos, obs_r, size):
                    hi = mid
                else:
                    lo = mid
            out[j] = min(out[j], hi)
    return out


def _blocked_one(uav, u, t, obs_pos, obs_r, size):
    p = uav + t * u
    return bool((p < 0).any() or (p > size).any() or (np.linalg.norm(obs_pos - p, axis=1) <= obs_r).any())


def _place(uav, obs_pos, obs_r=1.0):
    sc = make_scenario("convergence", num_obstacles=len(obs_pos), obstacle_radius=obs_r)
    w = World(sc, 1, "validation")
    w.seed(0, 0)
    w.reset([0])
    w.uav_pos_n2[0] = uav
    w.obs_pos_nm2[0] = obs_pos
    return w


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), radius=st.sampled_from([1.0, 4.0, 15.0]),
       near_wall=st.booleans())
def test_rangefinder_matches_dense_sampling(seed, radius, near_wall):
    rng = np.random.default_rng(seed)
    uav = rng.uniform(5, 60, 2) if near_wall else rng.uniform(60, 440, 2)
    obs = uav + rng.uniform(-110, 110, (8, 2))
    obs = np.clip(obs, radius, 500 - radius)
    w = _place(uav, obs, radius)
    ours = sensors.range_distances(w)[0]
    ref = sampled_reference(uav, obs, np.full(8, radius))
    np.testing.assert_allclose(ours, ref, atol=0.02)


def test_rangefinder_matches_ray_march():
    rng = np.random.default_rng(7)
    for _ in range(4):
        uav = rng.uniform(20, 480, 2)
        obs = np.clip(uav + rng.uniform(-60, 60, (6, 2)), 1, 499)
        w = _place(uav, obs)
        ours = sensors.range_distances(w)[0]
        ref = ray_march_reference(uav, obs, np.ones(6))
        # rays are 0.125 degrees apart: a 1 m disc cut by a sector edge is resolved to ~0.25 m
        np.testing.assert_allclose(ours, ref, atol=0.3)


def test_obstacle_on_a_sector_edge_is_seen_by_both_sectors():
    uav = np.array([250.0, 250.0])
    ang = HEADINGS[2] + HALF                       # exactly on the edge between sectors 2 and 3
    obs = uav + 40.0 * np.array([[np.cos(ang), np.sin(ang)]])
    r = sensors.range_distances(_place(uav, obs))[0]
    assert abs(r[2] - 39.0) < 1e-9 and abs(r[3] - 39.0) < 1e-9
    assert r[4] == 100.0 and r[1] == 100.0


def test_observation_layout_and_covering():
    sc = make_scenario("mixed")
    w = World(sc, 1, "validation")
    w.seed(0, 3)
    w.reset([0])
    obs = sensors.observe(w)[0]
    assert obs.shape == (18,) and obs.dtype == np.float32
    d = np.linalg.norm(w.target_pos_n2[0] - w.uav_pos_n2[0])
    b = np.arctan2(*(w.target_pos_n2[0] - w.uav_pos_n2[0])[::-1])
    assert abs(obs[16] - d / (500 * np.sqrt(2))) < 1e-6 and abs(obs[17] - b / np.pi) < 1e-6
    assert (obs[:16] >= 0).all() and (obs[:16] <= 1).all()
    for _ in range(99):
        w.step(np.array([0]))
    assert sensors.observe(w)[0, 16] >= 0           # frame 99: still visible
    w.step(np.array([0]))
    np.testing.assert_array_equal(sensors.observe(w)[0, 16:], sensors.COVERED)   # frame 100: covered


def test_noise_and_dropout_are_seeded_and_bounded():
    sc = make_scenario("convergence", sensor_noise_std=0.05, sensor_dropout=0.2)
    obs = []
    for _ in range(2):
        w = World(sc, 1, "training")
        w.seed(0, 11)
        w.reset([0])
        obs.append(sensors.observe(w)[0])
    np.testing.assert_array_equal(obs[0], obs[1])
    clean = sensors.range_distances(w)[0] / 100.0
    assert (obs[0][:16] >= 0).all() and (obs[0][:16] <= 1).all()
    assert not np.allclose(obs[0][:16], clean)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), radius=st.sampled_from([1.0, 4.0]))
def test_obstacle_clearance_is_the_nearest_obstacle_surface_the_rangefinder_sees(seed, radius):
    rng = np.random.default_rng(seed)
    uav = rng.uniform(5, 495, 2)
    obs = np.clip(uav + rng.uniform(-150, 150, (6, 2)), radius, 500 - radius)
    inside = np.linalg.norm(obs - uav, axis=1) <= radius
    w = _place(uav, obs, radius)
    if inside.any():                              # the UAV's centre inside a disc: no clearance at all
        assert sensors.obstacle_clearance(w)[0] == 0.0
        obs, w = obs[~inside], _place(uav, obs[~inside], radius)
    # without walls: the smallest per-sector obstacle reading (the sensor's own geometry), capped at the range
    per_sector = sensors.obstacle_distances(w.uav_pos_n2, w.obs_pos_nm2, w.obstacle_radius_m)[0]
    np.testing.assert_allclose(sensors.obstacle_clearance(w)[0], min(per_sector.min(), 100.0), atol=1e-9)
    # and by a dense ring of sample points around the UAV
    ang = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    proj = (obs - uav) @ dirs.T                                   # (M, rays)
    perp2 = np.sum((obs - uav) ** 2, 1)[:, None] - proj ** 2
    hit = np.where((proj > 0) & (perp2 <= radius ** 2), proj - np.sqrt(np.maximum(radius ** 2 - perp2, 0)), np.inf)
    np.testing.assert_allclose(sensors.obstacle_clearance(w)[0], min(hit.min(), 100.0), atol=0.01)   # 0.1 deg rays
