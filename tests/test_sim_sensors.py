"""Sensors against brute-force references: rangefinder by ray-marching and by dense boundary sampling."""

from __future__ import annotations

import numpy as np
import pytest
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


# ------------------------------------------------------------------------- num_sectors (beyond the paper)
def ray_cast_reference(uav, obs_pos, obs_r, num_sectors, size=500.0, sensor_range=100.0, rays=2049):
    """Per sector, the min first-hit distance over ``rays`` rays spread evenly across it, edges included.

    Each ray's first hit is exact (ray-disc and ray-wall intersections), so the reference is never
    below the true reading, and it exceeds it by at most the error of the nearest sampled direction:
    with spacing dtheta = 2*pi / (num_sectors * (rays - 1)), a disc's nearest point along its centre
    direction is missed by <= (dtheta/2)^2 * |c|^2 / (2 r) (+ |c| (dtheta/2)^2 / 2 for a wall's
    normal); edge-ray hits are sampled exactly.
    """
    half = np.pi / num_sectors
    out = np.empty(num_sectors)
    c = obs_pos - uav                                                     # (M, 2)
    if (np.hypot(c[:, 0], c[:, 1]) <= obs_r).any():
        return np.zeros(num_sectors)
    for k in range(num_sectors):
        ang = 2 * np.pi * k / num_sectors + np.linspace(-half, half, rays)
        u = np.stack([np.cos(ang), np.sin(ang)], 1)                        # (R, 2)
        proj = u @ c.T                                                     # (R, M)
        disc = obs_r[None, :] ** 2 - (np.sum(c * c, 1)[None, :] - proj ** 2)
        t = np.where((disc >= 0) & (proj > 0), proj - np.sqrt(np.maximum(disc, 0.0)), np.inf).min(1)
        with np.errstate(divide="ignore"):
            tx = np.where(u[:, 0] > 0, (size - uav[0]) / u[:, 0], np.where(u[:, 0] < 0, -uav[0] / u[:, 0], np.inf))
            ty = np.where(u[:, 1] > 0, (size - uav[1]) / u[:, 1], np.where(u[:, 1] < 0, -uav[1] / u[:, 1], np.inf))
        out[k] = min(np.minimum(t, np.minimum(tx, ty)).min(), sensor_range)
    return out


def _place_sectors(uav, obs_pos, obs_r, num_sectors):
    sc = make_scenario("convergence", num_obstacles=len(obs_pos), obstacle_radius=obs_r, num_sectors=num_sectors)
    w = World(sc, 1, "validation")
    w.seed(0, 0)
    w.reset([0])
    w.uav_pos_n2[0] = uav
    w.obs_pos_nm2[0] = obs_pos
    return w


@pytest.mark.parametrize("num_sectors", [16, 32, 64])
def test_rangefinder_matches_dense_ray_casting_at_16_32_64_sectors(num_sectors):
    rng = np.random.default_rng(num_sectors)
    rays = 2049
    dtheta = 2 * np.pi / (num_sectors * (rays - 1))
    checked = 0
    for trial in range(24):
        radius = (1.0, 4.0, 15.0)[trial % 3]
        uav = rng.uniform(4, 60, 2) if trial % 4 == 0 else rng.uniform(20, 480, 2)
        obs = np.clip(uav + rng.uniform(-110, 110, (8, 2)), radius, 500 - radius)
        w = _place_sectors(uav, obs, radius, num_sectors)
        ours = sensors.range_distances(w)[0]
        assert ours.shape == (num_sectors,)
        ref = ray_cast_reference(uav, obs, np.full(8, radius), num_sectors, rays=rays)
        c_max = 100.0 + radius
        tol = (dtheta / 2) ** 2 * (c_max ** 2 / (2 * radius) + c_max / 2) + 1e-9
        assert (ref >= ours - 1e-9).all(), (trial, ref - ours)              # the exact reading is the minimum
        assert (ref - ours <= tol).all(), (trial, (ref - ours).max(), tol)
        checked += int((ours < 100.0).sum())
    assert checked > 10 * num_sectors // 16                               # the sectors saw something


@pytest.mark.parametrize("num_sectors", [4, 7, 32])
def test_rangefinder_matches_dense_sampling_at_other_sector_counts(num_sectors):
    """The boundary-sampling reference of the 16-sector test, for other (odd, coarse) counts."""
    rng = np.random.default_rng(100 + num_sectors)
    centres = 2 * np.pi * np.arange(num_sectors) / num_sectors
    for trial in range(4):
        radius = (1.0, 15.0)[trial % 2]
        uav = rng.uniform(10, 490, 2)
        obs = np.clip(uav + rng.uniform(-110, 110, (8, 2)), radius, 500 - radius)
        ours = sensors.range_distances(_place_sectors(uav, obs, radius, num_sectors))[0]
        phi = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
        pts = [o + radius * np.stack([np.cos(phi), np.sin(phi)], 1) for o in obs]
        s = np.linspace(0, 500, 50001)
        z = np.zeros_like(s)
        pts += [np.stack([s, z], 1), np.stack([s, z + 500], 1), np.stack([z, s], 1), np.stack([z + 500, s], 1)]
        p = np.concatenate(pts) - uav
        d = np.hypot(p[:, 0], p[:, 1])
        diff = np.abs(np.angle(np.exp(1j * (np.arctan2(p[:, 1], p[:, 0])[:, None] - centres[None, :]))))
        inside = diff <= np.pi / num_sectors + 1e-12
        ref = np.array([min(d[inside[:, k]].min(initial=100.0), 100.0) for k in range(num_sectors)])
        if (np.hypot(*(obs - uav).T) <= radius).any():                     # the UAV inside a disc reads 0
            ref[:] = 0.0
        np.testing.assert_allclose(ours, ref, atol=0.02)


def test_sector_tables_at_16_are_the_module_constants():
    visible, scale = sensors.wall_tables(16)
    np.testing.assert_array_equal(visible, sensors._WALL_VISIBLE)
    np.testing.assert_array_equal(scale, sensors._WALL_SCALE)
    np.testing.assert_array_equal(sensors.sector_centres(16), HEADINGS)
    assert sensors.wall_tables(32)[1] is sensors.wall_tables(32)[1]         # cached per count
    assert sensors.wall_tables(32)[1].shape == (4, 32) and not sensors.wall_tables(32)[1].flags.writeable
    rng = np.random.default_rng(0)
    uav = rng.uniform(0, 500, (50, 2))
    obs = rng.uniform(0, 500, (50, 12, 2))
    r = np.ones(12)
    np.testing.assert_array_equal(sensors.obstacle_distances(uav, obs, r),
                                  sensors.obstacle_distances(uav, obs, r, 16))
    np.testing.assert_array_equal(sensors.wall_distances(uav, 500.0), sensors.wall_distances(uav, 500.0, 16))
    # every sector count sees the same nearest point overall (the sectors tile the circle)
    base = np.minimum(sensors.obstacle_distances(uav, obs, r), sensors.wall_distances(uav, 500.0)).min(1)
    for k in (4, 5, 32, 64):
        dk = np.minimum(sensors.obstacle_distances(uav, obs, r, k), sensors.wall_distances(uav, 500.0, k))
        assert dk.shape == (50, k)
        np.testing.assert_allclose(dk.min(1), base, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="num_sectors"):
        sensors.obstacle_distances(uav, obs, r, 3)


@pytest.mark.parametrize("num_sectors", [4, 32])
def test_observation_layout_with_num_sectors(num_sectors):
    sc = make_scenario("mixed", num_sectors=num_sectors, sensor_noise_std=0.05, sensor_dropout=0.1)
    w = World(sc, 2, "validation")
    w.seed(0, 3)
    w.seed(1, 4)
    w.reset([0, 1])
    obs = sensors.observe(w)
    assert obs.shape == (2, num_sectors + 2) and obs.dtype == np.float32
    assert sensors.obs_size(num_sectors) == num_sectors + 2 == obs.shape[1]
    assert sensors.num_sectors_of(obs) == num_sectors == sensors.num_sectors_of(obs.shape[1])
    np.testing.assert_array_equal(sensors.readings(obs), obs[:, sensors.readings_slice(num_sectors)])
    np.testing.assert_array_equal(sensors.target_features_of(obs), obs[:, sensors.target_slice(num_sectors)])
    np.testing.assert_array_equal(sensors.target_distance_of(obs), obs[:, num_sectors])
    np.testing.assert_array_equal(sensors.target_bearing_of(obs), obs[:, num_sectors + 1])
    delta = w.target_pos_n2 - w.uav_pos_n2
    np.testing.assert_allclose(obs[:, num_sectors], np.hypot(delta[:, 0], delta[:, 1]) / sc.diagonal, atol=1e-6)
    np.testing.assert_allclose(obs[:, num_sectors + 1], np.arctan2(delta[:, 1], delta[:, 0]) / np.pi, atol=1e-6)
    assert (sensors.readings(obs) >= 0).all() and (sensors.readings(obs) <= 1).all()
    for _ in range(100):
        w.step(np.array([0, 0]))
    np.testing.assert_array_equal(sensors.target_features_of(sensors.observe(w)), np.stack([sensors.COVERED] * 2))


def test_num_sectors_validation():
    for bad in (3, 0, -16, 4.5, "x", "16", True, None, float("nan")):
        with pytest.raises(ValueError, match="num_sectors"):
            make_scenario("mixed", num_sectors=bad)
    with pytest.raises(ValueError, match="num_sectors must be an integer >= 4"):
        make_scenario("mixed", num_sectors=3)
    from uavnav.sim.scenarios import Scenario

    for bad in (3, 4.5, "x", True):
        with pytest.raises(ValueError, match="num_sectors"):
            Scenario(num_sectors=bad)
    assert make_scenario("mixed").num_sectors == 16
    assert make_scenario("mixed", num_sectors=32.0).num_sectors == 32       # like the other integer fields
    assert type(make_scenario("mixed", num_sectors=np.int64(8)).num_sectors) is int
    assert make_scenario("mixed", num_sectors=4).to_dict()["num_sectors"] == 4


def test_num_sectors_from_toml(tmp_path):
    f = tmp_path / "fine.toml"
    f.write_text('base = "mixed"\nnum_sectors = 32\n')
    s = make_scenario(str(f))
    assert s.num_sectors == 32 and s.cover_target_from == 100
    f.write_text('base = "mixed"\nnum_sectors = "lots"\n')
    with pytest.raises(ValueError, match="num_sectors"):
        make_scenario(str(f))
