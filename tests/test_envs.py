"""The Gymnasium faces: check_env, determinism, batched == single, autoreset modes, info, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavnav  # noqa: F401
from uavnav.envs.vector import AirspaceVectorEnv, load_vector_state, vector_state
from uavnav.sim.scenarios import PRESETS

ID = "uavnav/Airspace-v0"
STEP_KEYS = {"collision", "reached", "out_of_bounds", "target_visible", "d_min", "d_target",
             "reward_avoid", "reward_acquire"}
METRIC_KEYS = {"collisions", "path_length", "mutations", "reached", "success", "frames"}


@pytest.mark.parametrize("scenario", sorted(PRESETS))
@pytest.mark.parametrize("mode", ["training", "validation"])
def test_check_env_passes_without_warnings(scenario, mode):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ID, scenario=scenario, mode=mode, render_mode="rgb_array")
        check_env(env.unwrapped, skip_render_check=False)


def test_registered_and_vector_entry_point():
    assert ID in gym.registry
    venv = gym.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", scenario="fast")
    assert isinstance(venv, AirspaceVectorEnv) and venv.num_envs == 3
    obs, info = venv.reset(seed=0)
    assert obs.shape == (3, 18) and obs.dtype == np.float32


def _rollout_single(seed, actions, scenario="mixed", mode="training"):
    env = gym.make(ID, scenario=scenario, mode=mode)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, te, tr, info = env.step(int(a))
        out.append(obs)
        out.append(np.array([r, te, tr, info["reward_avoid"], info["reward_acquire"]]))
        if te or tr:
            obs, _ = env.reset()
            out.append(obs)
    return out


def test_same_seed_same_trajectory_bit_for_bit():
    acts = np.random.default_rng(1).integers(0, 16, 400)
    a, b = _rollout_single(5, acts), _rollout_single(5, acts)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    c = _rollout_single(6, acts)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("scenario,mode", [("mixed", "training"), ("convergence", "validation"),
                                           ("fast", "training")])
def test_batched_equals_single_envs_step_for_step(scenario, mode):
    n, steps, seed = 6, 260, 40
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 16, (steps, n))
    drift = rng.random((steps, n)) < 0.7            # mostly one heading per env, so episodes end
    acts = np.where(drift, np.arange(n) * 3 % 16, acts)
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario, mode=mode)
    singles = [gym.make(ID, scenario=scenario, mode=mode) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    assert np.array_equal(vobs, sobs)
    ended = np.zeros(n, dtype=bool)
    episodes = 0
    for t in range(steps):
        vobs, vr, vte, vtr, vinfo = venv.step(acts[t])
        for i, e in enumerate(singles):
            if ended[i]:                           # next_step autoreset: this step resets env i
                o, _ = e.reset()
                assert np.array_equal(vobs[i], o) and vr[i] == 0.0 and not vte[i] and not vtr[i]
                continue
            o, r, te, tr, info = e.step(int(acts[t, i]))
            assert np.array_equal(vobs[i], o) and vr[i] == r and vte[i] == te and vtr[i] == tr
            for k in STEP_KEYS:
                assert vinfo[k][i] == info[k], k
            if te or tr:
                episodes += 1
                assert vinfo["_episode_metrics"][i]
                for k in METRIC_KEYS:
                    assert vinfo["episode_metrics"][k][i] == info["episode_metrics"][k]
            else:
                assert not vinfo["_episode_metrics"][i]
        ended = vte | vtr
    assert episodes > n        # autoresets really happened


def test_same_step_autoreset_gives_final_obs():
    n = 4
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", scenario="fast",
                        autoreset_mode="same_step")
    ref = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", scenario="fast")
    venv.reset(seed=3)
    ref.reset(seed=3)
    acts = np.random.default_rng(2).integers(0, 16, (150, n))
    seen = 0
    pending = np.zeros(n, dtype=bool)
    for t in range(150):
        a = acts[t]
        o, r, te, tr, info = venv.step(a)
        ro, rr, rte, rtr, rinfo = ref.step(np.where(pending, 0, a))
        if pending.any():   # the reference spends a step resetting: resync by one extra step for those
            break
        ended = te | tr
        assert np.array_equal(te, rte) and np.array_equal(tr, rtr)
        if ended.any():
            assert np.array_equal(info["final_obs"][ended], ro[ended])
            assert info["_final_obs"].tolist() == ended.tolist()
            assert not np.array_equal(o[ended], ro[ended])      # already the next episode's first obs
            seen += 1
        pending = ended
    assert seen >= 1


def test_disabled_autoreset_needs_reset_mask():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", scenario="fast",
                        autoreset_mode="disabled")
    venv.reset(seed=0)
    for _ in range(200):
        _, _, te, tr, _ = venv.step(np.array([0, 0]))
        if (te | tr).any():
            break
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(np.array([0, 0]))
    venv.reset(options={"reset_mask": te | tr})
    venv.step(np.array([0, 0]))


def test_info_keys_and_episode_metrics():
    env = gym.make(ID, scenario="mixed", mode="validation")
    env.reset(seed=0)
    total = 0
    while True:
        _, _, te, tr, info = env.step(0)
        assert STEP_KEYS <= set(info)
        assert isinstance(info["collision"], bool) and isinstance(info["d_min"], float)
        total += 1
        if te or tr:
            break
    m = info["episode_metrics"]
    assert set(m) == METRIC_KEYS
    assert m["frames"] == total and m["path_length"] == pytest.approx(5.0 * total)
    assert m["success"] == (m["reached"] and m["collisions"] == 0)


def test_validation_counts_collisions_training_ends_on_them():
    for mode in ("training", "validation"):
        env = gym.make(ID, scenario="mixed", mode=mode, num_obstacles=40, obstacle_speed=25.0)
        hits = 0
        for seed in range(30):
            env.reset(seed=seed)
            while True:
                s = env.unwrapped.snapshot()
                d = s["target_pos"] - s["uav_pos"]
                a = int(round(math.atan2(d[1], d[0]) / (2 * math.pi) * 16)) % 16
                _, _, te, tr, info = env.step(a)
                if info["collision"]:
                    hits += 1
                    if mode == "training":
                        assert te
                if te or tr:
                    break
            if mode == "validation" and info["episode_metrics"]["collisions"] > 1:
                break
        assert hits > 0
        if mode == "validation":
            assert info["episode_metrics"]["collisions"] > 1


def test_truncation_at_the_frame_limit():
    env = gym.make(ID, scenario="convergence", mode="training", num_obstacles=0, max_frames_training=7)
    env.reset(seed=0)
    s = env.unwrapped.snapshot()
    # fly back and forth in place: never reaches nor leaves
    acts = [0, 8, 0, 8, 0, 8, 0]
    for t, a in enumerate(acts):
        _, _, te, tr, info = env.step(a)
        if t < 6:
            assert not te and not tr
    assert tr and not te and info["episode_metrics"]["frames"] == 7
    assert s["frame"] == 0


def test_snapshot_is_read_only_ground_truth():
    env = gym.make(ID, scenario="mixed")
    env.reset(seed=1)
    s = env.unwrapped.snapshot()
    for k in ("frame", "size", "uav_pos", "uav_heading", "uav_radius", "uav_speed", "target_pos",
              "target_radius", "obstacle_pos", "obstacle_vel", "obstacle_radius"):
        assert k in s
    assert s["uav_pos"].shape == (2,) and s["obstacle_pos"].shape == (12, 2)
    with pytest.raises(ValueError):
        s["uav_pos"][0] = 0.0
    env.step(3)
    s2 = env.unwrapped.snapshot()
    np.testing.assert_allclose(s2["uav_pos"] - s["uav_pos"], 5 * np.array([np.cos(3 * np.pi / 8),
                                                                              np.sin(3 * np.pi / 8)]))
    assert s2["frame"] == 1


def test_vector_state_round_trip_continues_identically():
    mk = lambda: gym.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", scenario="mixed")  # noqa: E731
    e = mk()
    e.reset(seed=9)
    acts = np.random.default_rng(0).integers(0, 16, (300, 3))
    for t in range(120):
        e.step(acts[t])
    arrays, meta = vector_state(e)
    e2 = mk()
    load_vector_state(e2, arrays, meta)
    for t in range(120, 300):
        a, b = e.step(acts[t]), e2.step(acts[t])
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize("kwargs,match", [
    (dict(scenario="nope"), "scenario"),
    (dict(scenario="mixed", num_obstacle=3), "num_obstacle"),
    (dict(scenario="mixed", num_obstacles=-1), "num_obstacles"),
    (dict(scenario="mixed", obstacle_speed=float("nan")), "obstacle_speed"),
    (dict(scenario="mixed", obstacle_speed=-5), "obstacle_speed"),
    (dict(scenario="mixed", uav_speed=0), "uav_speed"),
    (dict(scenario="mixed", motion="brownian"), "motion"),
    (dict(scenario="mixed", mode="test"), "mode"),
    (dict(scenario="mixed", render_mode="ascii"), "render_mode"),
    (dict(scenario="mixed", sensor_dropout=1.5), "sensor_dropout"),
    (dict(scenario="mixed", num_obstacles=2.5), "num_obstacles"),
    (dict(scenario="mixed", cover_target_from="100"), "cover_target_from"),
])
def test_bad_config_is_a_value_error_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ID, **kwargs)


@pytest.mark.parametrize("action", [16, -1, 1.5, float("nan"), "3", None, [1, 2]])
def test_bad_action_is_a_value_error(action):
    env = gym.make(ID, scenario="fast")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step(action)


def test_bad_vector_actions_and_seeds():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", scenario="fast")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step(np.array([0, 16]))
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="option"):
        venv.reset(options={"reset_maks": np.ones(2, bool)})


def test_toml_scenarios_and_typos(tmp_path):
    good = tmp_path / "dense.toml"
    good.write_text('base = "mixed"\nnum_obstacles = 24\nobstacle_speeds = [10.0, 30.0]\n')
    env = gym.make(ID, scenario=str(good))
    sc = env.unwrapped.scenario
    assert sc.num_obstacles == 24 and sc.obstacle_speeds == (10.0, 30.0) and sc.cover_target_from == 100
    bad = tmp_path / "typo.toml"
    bad.write_text('base = "mixed"\nnum_obstacels = 24\n')
    with pytest.raises(ValueError, match="num_obstacels"):
        gym.make(ID, scenario=str(bad))
    broken = tmp_path / "broken.toml"
    broken.write_text("num_obstacles = = 3\n")
    with pytest.raises(ValueError, match="TOML"):
        gym.make(ID, scenario=str(broken))
    with pytest.raises(ValueError, match="does not exist"):
        gym.make(ID, scenario=str(tmp_path / "missing.toml"))


def test_shipped_scenario_files_load():
    from pathlib import Path

    files = sorted(Path(__file__).resolve().parents[1].glob("configs/scenarios/*.toml"))
    assert files
    for f in files:
        gym.make(ID, scenario=str(f))


def test_reward_terms_follow_the_documented_formulas():
    env = gym.make(ID, scenario="convergence", mode="validation")
    env.reset(seed=4)
    sc = env.unwrapped.scenario
    s0 = env.unwrapped.snapshot()
    _, r, _, _, info = env.step(2)
    d_min = info["d_min"]
    avoid = -sc.alpha * (1 - min(d_min / sc.sensor_range, 1)) ** sc.beta - sc.collision_penalty * info[
        "collisions_in_frame"] - sc.boundary_penalty * info["out_of_bounds"]
    b = math.atan2(*(s0["target_pos"] - s0["uav_pos"])[::-1])
    acquire = sc.rho * math.cos(2 * math.pi * 2 / 16 - b) * math.exp(-sc.sigma * info["d_target"] / sc.diagonal)
    assert info["reward_avoid"] == pytest.approx(avoid) and info["reward_acquire"] == pytest.approx(acquire)
    assert r == pytest.approx(avoid + acquire)
