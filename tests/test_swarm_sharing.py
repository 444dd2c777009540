"""Shared sensing (uavnav.swarm.sharing): shared_echoes against a brute-force loop over receivers, senders and
sectors (the wall and UAV filter by sampled rays), the share range, the one-frame delay of SwarmAirspace and the
ParallelEnv's per-agent info."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavnav.sim.scenarios import make_scenario
from uavnav.swarm import vector_swarm
from uavnav.swarm.sharing import SHARED_INFO_KEYS, echo_tolerance, shared_echoes
from uavnav.swarm.world import SwarmWorld

RAYS = 4001
"""Sampled directions per sector of the brute-force wall and disc distances."""


def _ray_wall(p: np.ndarray, th: np.ndarray, size: float) -> np.ndarray:
    """Distance from p along each direction th to the airspace's boundary."""
    c, s = np.cos(th), np.sin(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (size - p[0]) / c, np.where(c < 0, -p[0] / c, np.inf))
        ty = np.where(s > 0, (size - p[1]) / s, np.where(s < 0, -p[1] / s, np.inf))
    return np.minimum(tx, ty)


def _ray_disc(p: np.ndarray, th: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    """Distance from p along each direction th to the disc (c, r); inf where the ray misses it."""
    u = np.stack([np.cos(th), np.sin(th)], axis=-1)
    rel = c - p
    proj = u @ rel
    perp2 = rel @ rel - proj ** 2
    hit = (perp2 <= r * r) & (proj > 0)
    return np.where(hit, proj - np.sqrt(np.maximum(r * r - perp2, 0.0)), np.inf)


def reference(world: SwarmWorld, readings: np.ndarray, share_range: float | None) -> tuple:
    """(points, spread, valid) by loops: receiver u, sender v (in index order, u skipped), sector k."""
    s = world.scenario
    e, n, k = readings.shape
    half = math.pi / k
    tol = echo_tolerance(s)
    m = (n - 1) * k
    pts, spread, valid = np.full((e, n, m, 2), np.nan), np.full((e, n, m), np.nan), np.zeros((e, n, m), bool)
    for i in range(e):
        p, act = world.uav_pos_en2[i], world.active_en[i]
        for u in range(n):
            slot = -1
            for v in range(n):
                if v == u:
                    continue
                for j in range(k):
                    slot += 1
                    if share_range is None or not (act[u] and act[v]) or readings[i, v, j] >= 1.0:
                        continue
                    if math.dist(p[u], p[v]) > share_range:
                        continue
                    d = float(readings[i, v, j]) * s.sensor_range
                    th = np.linspace(2 * math.pi * j / k - half, 2 * math.pi * j / k + half, RAYS)
                    if abs(d - _ray_wall(p[v], th, s.size).min()) <= tol:
                        continue
                    if any(act[w] and w != v and abs(d - _ray_disc(p[v], th, p[w], s.uav_radius).min()) <= tol
                           for w in range(n)):
                        continue
                    ang = 2 * math.pi * j / k
                    pts[i, u, slot] = p[v] + d * np.array([math.cos(ang), math.sin(ang)]) - p[u]
                    spread[i, u, slot] = d * math.tan(half)
                    valid[i, u, slot] = True
    return pts, spread, valid


def _crowded(seed: int, e: int = 3, n: int = 4, **overrides) -> tuple[SwarmWorld, np.ndarray]:
    """A world whose UAVs are crowded into a corner square, close to each other, to walls and to obstacles (some
    UAVs not flying), and the readings they sense."""
    sc = make_scenario("mixed", **overrides)
    w = SwarmWorld(sc, e, n, "validation")
    for i in range(e):
        w.seed(i, seed + i)
    w.reset(range(e))
    rng = np.random.default_rng(seed)
    w.uav_pos_en2 = rng.uniform(6.0, 140.0, (e, n, 2))
    w.obs_pos_em2[:, : sc.num_obstacles // 2] = rng.uniform(2.0, 160.0, (e, sc.num_obstacles // 2, 2))
    w.active_en[0, n - 1] = False
    return w, w.observe()[..., : sc.num_sectors]


@pytest.mark.parametrize("share_range", [None, 0.0, 60.0, math.inf])
@pytest.mark.parametrize("overrides", [{}, {"sensor_noise_std": 0.01, "sensor_dropout": 0.1, "num_sectors": 12}])
def test_shared_echoes_equal_a_brute_force_loop(share_range, overrides):
    kinds = set()
    for seed in (0, 1):
        w, r = _crowded(seed, **overrides)
        got = shared_echoes(w, r, share_range)
        pts, spread, valid = reference(w, r, share_range)
        assert got.points.shape == pts.shape and got.points.dtype == np.float64
        np.testing.assert_array_equal(got.valid, valid)
        np.testing.assert_allclose(got.points, pts, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.spread, spread, rtol=0, atol=1e-9)
        assert not got.valid[0, -1].any()                       # a UAV that left hears nothing ...
        assert not got.valid[0, :-1].reshape(w.n - 1, w.n - 1, -1)[:, -1].any()   # ... and sends nothing
        kinds.add(int(valid.sum() > 0))
    if share_range not in (None, 0.0):
        assert kinds == {1}


def test_walls_and_uavs_are_filtered_and_obstacles_sent():
    w = SwarmWorld(make_scenario("mixed", num_obstacles=1), 1, 3, "validation")
    w.seed(0, 0)
    w.reset([0])
    w.uav_pos_en2[0] = [[30.0, 250.0], [60.0, 250.0], [30.0, 330.0]]     # UAV 1 east of 0, UAV 2 north of it
    w.obs_pos_em2[0, 0] = [30.0, 200.0]                                    # an obstacle south of UAV 0
    r = w.observe()[..., :16]
    assert r[0, 0, 0] * 100 == pytest.approx(27.0, abs=1e-4)               # UAV 1's surface, sector 0
    assert r[0, 0, 8] * 100 == pytest.approx(30.0, abs=1e-4)               # the wall x = 0, sector 8
    assert r[0, 0, 4] * 100 == pytest.approx(77.0, abs=1e-4)               # UAV 2, sector 4
    assert r[0, 0, 12] * 100 == pytest.approx(49.0, abs=1e-4)              # the obstacle, sector 12
    got = shared_echoes(w, r, math.inf)
    from_0 = got.valid[0, 2, :16]                                          # UAV 2 hears UAV 0 in slots 0..15
    assert list(np.flatnonzero(from_0)) == [12]
    np.testing.assert_allclose(got.points[0, 2, 12], [0.0, 200.0 + 1.0 - 330.0], atol=1e-4)
    assert got.spread[0, 2, 12] == pytest.approx(49.0 * math.tan(math.pi / 16), abs=1e-4)
    assert np.isnan(got.points[0, 2, :12]).all()
    w.active_en[0, 1] = False                                              # UAV 1 left: its echo is no UAV's now
    assert 0 in np.flatnonzero(shared_echoes(w, r, math.inf).valid[0, 2, :16])


def test_the_share_range_is_centre_to_centre():
    w = SwarmWorld(make_scenario("mixed", num_obstacles=1), 1, 2, "validation")
    w.seed(0, 0)
    w.reset([0])
    w.uav_pos_en2[0] = [[100.0, 250.0], [250.0, 250.0]]
    w.obs_pos_em2[0, 0] = [100.0, 200.0]
    r = w.observe()[..., :16]
    assert not shared_echoes(w, r, 149.9).valid.any()
    assert shared_echoes(w, r, 150.0).valid[0, 1].sum() >= 1
    assert not shared_echoes(w, r, None).valid.any()
    with pytest.raises(ValueError, match="readings_ens must have shape"):
        shared_echoes(w, r[0], 150.0)


def test_echoes_arrive_one_frame_late_relative_to_the_receiver_now():
    e, n = 3, 4
    swarm = vector_swarm(e, "mixed", num_uavs=n, mode="training", share_range=200.0, obstacle_speed=25)
    swarm.seed(5)
    obs = swarm.reset(range(e))
    sent = reference(swarm.world, obs[..., :16].astype(np.float64), 200.0)
    before = swarm.world.uav_pos_en2.copy()
    rng = np.random.default_rng(0)
    delivered = 0
    for t in range(60):
        if not swarm.active.any():
            break
        obs, _, term, trunc, info = swarm.step(rng.integers(0, 16, (e, n)))
        acted = info["acted"]
        now = swarm.world.uav_pos_en2.copy()
        want = np.where(acted[..., None, None], sent[0] + (before - now)[:, :, None, :], np.nan)
        np.testing.assert_array_equal(info["shared_valid"], sent[2] & acted[..., None])
        np.testing.assert_allclose(info["shared_points"], want, rtol=0, atol=1e-9)
        delivered += int(info["shared_valid"].sum())
        senders = acted.copy()                              # this frame's echoes: of the UAVs that flew it
        if t == 10:                                         # a partial reset: world 1 starts again
            obs[1] = swarm.reset([1])[0]
            senders[1] = True
            now = swarm.world.uav_pos_en2
        left = swarm.world.active_en.copy()
        swarm.world.active_en = senders
        sent = reference(swarm.world, obs[..., :16].astype(np.float64), 200.0)
        swarm.world.active_en = left
        before = now.copy()
    assert delivered > 0


def test_one_world_of_the_parallel_env_gets_its_own_arrays():
    pytest.importorskip("pettingzoo")
    from uavnav.swarm import parallel_env

    env = parallel_env("mixed", num_uavs=3, mode="validation", share_range=math.inf)
    _, infos = env.reset(seed=2)
    assert all(not info["shared_valid"].any() and info["shared_points"].shape == (32, 2) for info in infos.values())
    twin = vector_swarm(1, "mixed", num_uavs=3, mode="validation", share_range=math.inf)
    twin.seed(2)
    twin.reset([0])
    heard = 0
    for _ in range(40):
        _, _, _, _, infos = env.step({a: 3 for a in env.agents})
        _, _, _, _, info = twin.step(np.full((1, 3), 3))
        for a in infos:
            for k in SHARED_INFO_KEYS:
                np.testing.assert_array_equal(infos[a][k], info[k][0, int(a[4:])])
            heard += int(infos[a]["shared_valid"].sum())
    assert heard > 0
    plain = parallel_env("mixed", num_uavs=3)
    _, infos = plain.reset(seed=2)
    _, _, _, _, infos = plain.step({a: 3 for a in plain.agents})
    assert not any(k in info for info in infos.values() for k in SHARED_INFO_KEYS)
