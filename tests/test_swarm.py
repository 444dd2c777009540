"""The multi-UAV airspace (uavnav.swarm): PettingZoo's API, determinism, one UAV = the single env bit for bit, the
batched swarm = one world at a time, swept UAV-UAV contacts against sub-stepping, UAVs as bodies to the sensors,
agents leaving, placement, bad input and `uavnav bench swarm`."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test  # noqa: E402

from uavnav.envs import ENV_ID  # noqa: E402
from uavnav.envs.core import METRIC_KEYS, STEP_INFO_KEYS  # noqa: E402
from uavnav.sim.scenarios import make_scenario  # noqa: E402
from uavnav.swarm import parallel_env, separation, vector_swarm  # noqa: E402
from uavnav.swarm.world import SwarmWorld  # noqa: E402


def _toward_target(obs: np.ndarray, rng: np.random.Generator) -> int:
    """A heading near the observed bearing to the target (random while it is covered): episodes that reach, collide
    and leave the airspace."""
    if obs[-2] < 0:
        return int(rng.integers(16))
    k = int(round(float(obs[-1]) * 8)) % 16
    return (k + int(rng.integers(-2, 3))) % 16


# ---------------------------------------------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize("num_uavs, mode", [(4, "training"), (3, "validation"), (1, "training")])
def test_parallel_api_test_passes(num_uavs, mode):
    env = parallel_env("mixed", num_uavs=num_uavs, mode=mode, max_frames_validation=150)
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # PettingZoo's test warns where the dicts' keys are wrong
        parallel_api_test(env, num_cycles=200)
    assert env.possible_agents == [f"uav_{u}" for u in range(num_uavs)]


def _fly(env, seed: int, frames: int, action_seed: int) -> list:
    """Every step's (obs, rewards, terminations, truncations, infos) of ``frames`` steps (or until no agent is left)."""
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(frames):
        if not env.agents:
            break
        step = env.step({a: _toward_target(obs[a], rng) for a in env.agents})
        obs = step[0]
        out.append(step)
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_two_envs_on_one_seed_fly_the_same_many_steps():
    kw = dict(num_uavs=4, mode="validation", sensor_noise_std=0.02, sensor_dropout=0.05)
    a = _fly(parallel_env("mixed", **kw), seed=11, frames=150, action_seed=5)
    b = _fly(parallel_env("mixed", **kw), seed=11, frames=150, action_seed=5)
    assert len(a) > 100 and _same(a, b)
    c = _fly(parallel_env("mixed", **kw), seed=12, frames=150, action_seed=5)
    assert not np.array_equal(a[0][0]["uav_0"], c[0][0]["uav_0"])


def test_a_reset_without_a_seed_goes_on_with_the_generator():
    a, b = parallel_env(num_uavs=2), parallel_env(num_uavs=2)
    a.reset(seed=3)
    b.reset(seed=3)
    assert _same(a.reset(), b.reset()) and not _same(a.reset()[0], parallel_env(num_uavs=2).reset(seed=3)[0])


# ------------------------------------------------------------------------------------- one UAV = the single env
@pytest.mark.parametrize("scenario, mode, overrides", [
    ("mixed", "training", {}),
    ("mixed", "validation", {"max_frames_validation": 300, "cover_target_from": 200}),
    ("fast", "training", {"sensor_noise_std": 0.05, "sensor_dropout": 0.1, "num_sectors": 12}),
    ("convergence", "validation", {"motion": "constant_velocity", "max_frames_validation": 150}),
])
def test_one_uav_flies_bit_for_bit_like_the_single_env(scenario, mode, overrides):
    single = gym.make(ENV_ID, scenario=scenario, mode=mode, **overrides)
    swarm = parallel_env(scenario, num_uavs=1, mode=mode, **overrides)
    ends = set()
    for seed in (0, 1, 2, 3):
        rng = np.random.default_rng(seed)
        o1, i1 = single.reset(seed=seed)
        o2, i2 = swarm.reset(seed=seed)
        assert np.array_equal(o1, o2["uav_0"]) and o1.dtype == o2["uav_0"].dtype
        assert all(i1[k] == i2["uav_0"][k] for k in i1)
        done = False
        while not done:
            a = _toward_target(o1, rng)
            o1, r1, t1, tr1, i1 = single.step(a)
            o2, r2, t2, tr2, i2 = swarm.step({"uav_0": a})
            assert np.array_equal(o1, o2["uav_0"])
            assert (r1, t1, tr1) == (r2["uav_0"], t2["uav_0"], tr2["uav_0"])
            assert {k: i1[k] for k in STEP_INFO_KEYS} == {k: i2["uav_0"][k] for k in STEP_INFO_KEYS}
            done = t1 or tr1
        m1, m2 = i1["episode_metrics"], i2["uav_0"]["episode_metrics"]
        assert {k: m1[k] for k in METRIC_KEYS} == {k: m2[k] for k in METRIC_KEYS} and m2["uav_collisions"] == 0
        assert swarm.agents == []
        ends.add(("reached" if m1["reached"] else "out" if i1["out_of_bounds"] else "timeout", m1["collisions"] > 0))
    assert len(ends) >= 2                       # the episodes go in more than one way


def test_the_batched_swarm_is_each_world_flown_alone():
    e, n = 3, 3
    swarm = vector_swarm(e, "mixed", num_uavs=n, mode="validation", max_frames_validation=120)
    swarm.seed(40)
    obs = swarm.reset(range(e))
    envs = [parallel_env("mixed", num_uavs=n, mode="validation", max_frames_validation=120) for _ in range(e)]
    alone = [env.reset(seed=40 + i)[0] for i, env in enumerate(envs)]
    rng = np.random.default_rng(0)
    for _ in range(130):
        for i, env in enumerate(envs):
            assert [f"uav_{u}" for u in np.flatnonzero(swarm.active[i])] == env.agents
            for a in env.agents:
                assert np.array_equal(obs[i, int(a[4:])], alone[i][a])
        if not swarm.active.any():
            break
        actions = rng.integers(0, 16, (e, n))
        obs, reward, term, trunc, _ = swarm.step(actions)
        for i, env in enumerate(envs):
            if env.agents:
                o, r, t, tr, _ = env.step({a: int(actions[i, int(a[4:])]) for a in env.agents})
                alone[i] = o
                assert all(r[a] == reward[i, int(a[4:])] and t[a] == term[i, int(a[4:])] for a in r)
    assert not swarm.active.any()


# -------------------------------------------------------------------------------------------- UAV-UAV contacts
def _substep_min(d0: np.ndarray, dv: np.ndarray, k: int = 4000) -> np.ndarray:
    t = np.linspace(0.0, 1.0, k + 1)
    d = d0[:, None, :] + t[None, :, None] * dv[:, None, :]
    return np.hypot(d[..., 0], d[..., 1]).min(axis=1)


@pytest.mark.parametrize("speed", [5.0, 40.0])
def test_uav_contacts_are_swept_like_a_sub_stepped_reference(speed):
    sc = make_scenario("convergence", num_obstacles=0, uav_speed=speed)
    e = 3000
    w = SwarmWorld(sc, e, 2, "validation")
    w.reset(range(e))
    rng = np.random.default_rng(int(speed))
    p0 = rng.uniform(150.0, 350.0, (e, 2))
    reach = 2 * sc.uav_radius
    actions = rng.integers(0, 16, (e, 2))
    steps = speed * np.stack([np.cos(2 * np.pi * actions / 16), np.sin(2 * np.pi * actions / 16)], axis=-1)
    rel = steps[:, 0] - steps[:, 1]
    side = np.stack([-rel[:, 1], rel[:, 0]], axis=1) / np.maximum(np.hypot(*rel.T), 1e-12)[:, None]
    aimed = rel * rng.uniform(-0.3, 1.3, (e, 1)) + side * rng.uniform(-1.5, 1.5, (e, 1)) * reach
    offset = np.where(rng.random((e, 1)) < 0.5, aimed, rng.uniform(-1.0, 1.0, (e, 2)) * (reach + 2 * speed))
    w.uav_pos_en2 = np.stack([p0, p0 + offset], axis=1)
    ev = w.step(actions)
    assert np.allclose(w.uav_pos_en2, np.stack([p0, p0 + offset], axis=1) + steps)
    assert np.array_equal(ev.uav_collisions[:, 0], ev.uav_collisions[:, 1])     # a contact counts for both
    hit = ev.uav_collisions[:, 0] > 0
    d0, dv = -offset, steps[:, 0] - steps[:, 1]
    ref = _substep_min(d0, dv)
    touching = np.hypot(*d0.T) <= reach
    tol = np.hypot(*dv.T) / 4000 + 1e-9          # the sub-steps' own resolution
    assert not (hit & touching).any()            # in contact at the start: no new event
    assert not (~hit & ~touching & (ref <= reach - 1e-9)).any()                 # no miss
    assert not (hit & (ref > reach + tol)).any()                                # no false hit
    assert hit.sum() > 0.05 * e and touching.sum() > 0.01 * e
    assert (np.abs(ref - reach) < 0.5).sum() > 0.01 * e      # many near the contact distance, either side
    assert w.uav_collisions_en.sum() == 2 * hit.sum() and w.collisions_en.sum() == 0


def _put(env, positions, targets=None) -> None:
    """Move the UAVs of a freshly reset env (and their targets) to chosen places."""
    env.world.uav_pos_en2[0] = np.asarray(positions, dtype=float)
    if targets is not None:
        env.world.target_pos_en2[0] = np.asarray(targets, dtype=float)


@pytest.mark.parametrize("mode", ["training", "validation"])
def test_a_uav_contact_is_a_collision_for_both(mode):
    env = parallel_env("convergence", num_uavs=3, mode=mode, num_obstacles=0)
    env.reset(seed=0)
    _put(env, [(200, 250), (212, 250), (100, 100)], [(450, 450), (450, 50), (450, 300)])
    _, rew, term, _, info = env.step({"uav_0": 0, "uav_1": 8, "uav_2": 2})       # head-on: 12 m -> 2 m apart
    for a in ("uav_0", "uav_1"):
        assert info[a]["uav_collision"] and info[a]["collision"] and info[a]["uav_collisions_in_frame"] == 1
        assert info[a]["collisions_in_frame"] == 0 and rew[a] < -env.scenario.collision_penalty + 1
        assert term[a] == (mode == "training")
    assert not info["uav_2"]["collision"] and not term["uav_2"]
    if mode == "training":
        assert env.agents == ["uav_2"]
        assert info["uav_0"]["episode_metrics"]["uav_collisions"] == 1
        assert info["uav_0"]["episode_metrics"]["collisions"] == 0
    else:                                        # validation flies on; staying in contact is no new event
        assert env.agents == ["uav_0", "uav_1", "uav_2"]
        _, _, _, _, info = env.step({"uav_0": 4, "uav_1": 4, "uav_2": 2})
        assert not info["uav_0"]["uav_collision"]


def test_other_uavs_are_bodies_to_the_rangefinder():
    env = parallel_env("convergence", num_uavs=3, mode="validation", num_obstacles=0)
    env.reset(seed=1)
    _put(env, [(200, 250), (230, 250), (200, 330)])
    d = env.world.range_distances()[0]
    r = env.scenario.uav_radius
    assert d[0, 0] == pytest.approx(30 - r) and d[1, 8] == pytest.approx(30 - r)
    assert d[0, 4] == pytest.approx(80 - r) and d[2, 12] == pytest.approx(80 - r)
    d_obstacle, d_uav = env.world.clearances()
    assert d_uav[0, 0] == pytest.approx(30 - r) and d_obstacle[0, 2] == pytest.approx(80 - r)
    env.world.active_en[0, 1] = False           # a UAV that left is no longer seen
    assert env.world.range_distances()[0, 0, 0] == pytest.approx(env.scenario.sensor_range)


def test_uavs_leave_at_the_target_and_the_wall():
    env = parallel_env("convergence", num_uavs=3, mode="training", num_obstacles=0)
    env.reset(seed=2)
    _put(env, [(200, 250), (4.5, 300), (300, 300)], [(206, 250), (450, 50), (50, 50)])
    _, rew, term, trunc, info = env.step({"uav_0": 0, "uav_1": 8, "uav_2": 10})
    assert term["uav_0"] and info["uav_0"]["reached"] and info["uav_0"]["episode_metrics"]["success"]
    assert term["uav_1"] and info["uav_1"]["out_of_bounds"] and not info["uav_1"]["episode_metrics"]["success"]
    assert env.agents == ["uav_2"] and not (term["uav_2"] or trunc["uav_2"])
    with pytest.raises(ValueError, match="uav_0, which has left the episode"):
        env.step({"uav_0": 0, "uav_2": 0})
    _, _, _, _, info = env.step({"uav_2": 10})
    assert set(info) == {"uav_2"} and env.world.frames_en[0].tolist() == [1, 1, 2]


# ---------------------------------------------------------------------------------------------------- placement
@pytest.mark.parametrize("scenario", ["mixed", "convergence"])
def test_starts_and_targets_are_apart_and_obstacles_clear_of_all(scenario):
    sc = make_scenario(scenario)
    w = SwarmWorld(sc, 20, 8, "training")
    for i in range(20):
        w.seed(i, 100 + i)
    w.reset(range(20))
    sep = separation(sc)
    for pts in (w.uav_pos_en2, w.target_pos_en2):
        d = np.hypot(*(pts[:, :, None] - pts[:, None]).transpose(3, 0, 1, 2))
        d[:, np.arange(8), np.arange(8)] = np.inf
        assert d.min() >= sep
    for pts, clear in ((w.uav_pos_en2, sc.spawn_clear_start), (w.target_pos_en2, sc.spawn_clear_target)):
        d = np.hypot(*(w.obs_pos_em2[:, :, None] - pts[:, None]).transpose(3, 0, 1, 2))
        assert d.min() >= clear
    dist = np.hypot(*(w.target_pos_en2 - w.uav_pos_en2).transpose(2, 0, 1))
    assert dist.min() >= sc.min_distance and dist.max() <= sc.max_distance


# --------------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("num_uavs", [0, -2, 1.5, True, "4"])
def test_num_uavs_must_be_a_positive_integer(num_uavs):
    with pytest.raises(ValueError, match="num_uavs must be an integer >= 1"):
        parallel_env(num_uavs=num_uavs)


def test_too_many_uavs_to_place_is_an_error_naming_num_uavs():
    with pytest.raises(ValueError, match="num_uavs=500 is too many to place in scenario 'mixed'"):
        parallel_env("mixed", num_uavs=500)
    with pytest.raises(ValueError, match="num_uavs=10000 is too many"):
        vector_swarm(2, "convergence", num_uavs=10_000)


@pytest.mark.parametrize("share_range", [-1.0, -math.inf, math.nan, "far", True])
def test_share_range_must_be_none_or_non_negative(share_range):
    with pytest.raises(ValueError, match="share_range must be None, a number of metres >= 0 or inf"):
        parallel_env(num_uavs=2, share_range=share_range)


@pytest.mark.parametrize("share_range", [None, 0, 200, 150.5, math.inf])
def test_share_range_is_kept(share_range):
    env = parallel_env(num_uavs=2, share_range=share_range)
    assert env.share_range == (None if share_range is None else float(share_range))


def test_bad_actions_name_the_agent():
    env = parallel_env(num_uavs=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    for actions, match in [({"uav_0": 1, "uav_1": 2}, "no action for uav_2"),
                           ({"uav_0": 1, "uav_1": 2, "uav_2": 16}, "action for uav_2: action must be an integer"),
                           ({"uav_0": 1, "uav_1": 2, "uav_2": 3, "uav_3": 0}, "unknown agent 'uav_3'"),
                           ([1, 2, 3], "actions must be a dict")]:
        with pytest.raises(ValueError, match=match):
            env.step(actions)
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("drone")


def test_bad_mode_and_scenario_keys_are_errors():
    with pytest.raises(ValueError, match="mode='fly' is not allowed"):
        parallel_env(mode="fly")
    with pytest.raises(ValueError, match="unknown scenario key 'nope'"):
        parallel_env(nope=1)


# ------------------------------------------------------------------------------------------------------ bench
def test_bench_swarm_through_the_command_line(capsys):
    from uavnav.cli.main import main

    assert main(["bench", "swarm", "--num-envs", "3", "--uavs", "2", "--steps", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"ours_uav_steps_per_s", "loop_uav_steps_per_s", "ratio", "num_envs", "uavs"} <= set(out)
    assert out["ours_uav_steps_per_s"] > 0 and out["loop_uav_steps_per_s"] > 0
    assert (out["num_envs"], out["uavs"]) == (3, 2)
    assert main(["bench", "swarm", "--num-envs", "2", "--uavs", "3", "--steps", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "UAV-steps/s" in lines[0] and not lines[0].startswith("{")
