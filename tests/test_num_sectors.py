"""The scenario field ``num_sectors`` end to end: envs, planners, render, agents and checkpoints.

The rangefinder itself is checked against brute-force references in ``test_sim_sensors.py``.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavnav  # noqa: F401
from uavnav.eval import run_episodes
from uavnav.planners import make_planner
from uavnav.sim import sensors
from uavnav.sim.scenarios import make_scenario

ID = "uavnav/Airspace-v0"


@pytest.mark.parametrize("num_sectors", [4, 32, 64])
def test_obs_shape_through_make_and_make_vec(num_sectors):
    env = gym.make(ID, scenario="mixed", num_sectors=num_sectors)
    assert env.observation_space.shape == (num_sectors + 2,)
    assert env.action_space.n == 16                                           # the actions do not change
    obs, _ = env.reset(seed=0)
    assert obs.shape == (num_sectors + 2,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs, *_ = env.step(3)
    assert obs.shape == (num_sectors + 2,)
    venv = gym.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", scenario="fast",
                        num_sectors=num_sectors)
    assert venv.single_observation_space.shape == (num_sectors + 2,)
    assert venv.observation_space.shape == (3, num_sectors + 2) and venv.single_action_space.n == 16
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, num_sectors + 2)
    obs, *_ = venv.step(np.array([0, 5, 9]))
    assert obs.shape == (3, num_sectors + 2) and venv.observation_space.contains(obs)


def test_default_is_the_papers_18():
    assert gym.make(ID, scenario="mixed").observation_space.shape == (18,)
    assert sensors.OBS_SIZE == 18 == sensors.obs_size()


@pytest.mark.parametrize("bad", [3, 4.5, "x", True])
def test_bad_num_sectors_is_a_value_error_through_gym(bad):
    with pytest.raises(ValueError, match="num_sectors"):
        gym.make(ID, scenario="mixed", num_sectors=bad)
    with pytest.raises(ValueError, match="num_sectors"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", num_sectors=bad)


def test_check_env_passes_at_32_sectors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ID, scenario="mixed", mode="validation", render_mode="rgb_array", num_sectors=32)
        check_env(env.unwrapped, skip_render_check=False)


def test_the_world_does_not_depend_on_num_sectors():
    """Without noise the sensor count changes only what the UAV sees: same seed, same actions, same world."""
    rng = np.random.default_rng(2)
    acts = rng.integers(0, 16, (60, 4))
    out = {}
    for k in (16, 32):
        venv = gym.make_vec(ID, num_envs=4, vectorization_mode="vector_entry_point", scenario="mixed",
                            mode="validation", num_sectors=k)
        obs, _ = venv.reset(seed=11)
        rows = [sensors.target_features_of(obs)]
        for a in acts:
            obs, r, te, tr, info = venv.step(a)
            rows += [sensors.target_features_of(obs), r[:, None], info["d_min"][:, None]]
        out[k] = np.concatenate(rows, axis=1)
    np.testing.assert_allclose(out[16], out[32], rtol=0, atol=1e-9)


def test_noise_and_dropout_tapes_have_num_sectors_columns():
    env = gym.make(ID, scenario="convergence", num_sectors=32, sensor_noise_std=0.05, sensor_dropout=0.2)
    obs, _ = env.reset(seed=4)
    w = env.unwrapped.core.world
    assert w.sensor_noise_nt16.shape[-1] == 32 and w.sensor_drop_nt16.shape[-1] == 32
    r = sensors.readings(obs)
    assert r.shape == (32,) and (r >= 0).all() and (r <= 1).all() and (r == 1.0).any()


@pytest.mark.parametrize("policy", ["greedy", "apf"])
def test_greedy_and_apf_end_to_end_at_32_sectors(policy):
    s32 = make_scenario("mixed", num_sectors=32)
    eps = run_episodes(make_planner(policy, s32), "mixed", episodes=6, seed=0, num_sectors=32)
    assert len(eps) == 6 and all(e["frames"] > 0 for e in eps)
    assert sum(e["reached"] for e in eps) >= 4              # both fly to the target (covered from frame 100)
    if policy == "greedy":          # greedy reads only the target features: the 16-sector episodes exactly
        ref = run_episodes(make_planner("greedy", "mixed"), "mixed", episodes=6, seed=0)
        assert [(e["frames"], e["path_length"], e["collisions"]) for e in eps] == \
               [(e["frames"], e["path_length"], e["collisions"]) for e in ref]


def test_apf_reads_all_sectors_and_keeps_its_gains_per_ring():
    from uavnav.planners.apf import APFPlanner

    p = APFPlanner()
    off = np.array([[100.0, 0.0]])
    tgt = np.array([100.0 / p.diagonal, 0.0], dtype=np.float32)
    forces = {}
    for k in (16, 32, 64):
        obs = np.ones((1, k + 2), dtype=np.float32)
        obs[0, -2:] = tgt
        obs[0, 0] = 0.05                     # an echo 5 m ahead (sector 0 is centred on heading 0)
        forces[k] = p.force(obs, off)
        assert forces[k][0, 0] < 0           # the repulsion beats the attraction
        obs[0, 0] = 1.0
        obs[0, k // 4] = 0.05                # the echo on the left (+y): pushed right
        assert p.force(obs, off)[0, 1] < 0
    # one echoing sector of a finer ring pushes proportionally less (the gains are per 22.5 degrees)
    np.testing.assert_allclose(forces[32][0, 0] - 1.0, (forces[16][0, 0] - 1.0) / 2)


def test_render_draws_one_ray_per_sector():
    env = gym.make(ID, scenario="mixed", render_mode="rgb_array", num_sectors=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (500, 500, 3)
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array",
                        show_rays=True, num_sectors=8)
    venv.reset(seed=0)
    assert all(f.shape == (500, 500, 3) for f in venv.render())


# ---------------------------------------------------------------------------------- agents
torch = pytest.importorskip("torch")


@pytest.mark.parametrize("algo", ["layered-rqn", "dqn", "drqn"])
def test_agents_build_their_input_from_the_scenario_and_check_it_on_load(algo, tmp_path):
    from uavnav.agents import load, make_agent

    s32 = make_scenario("mixed", num_sectors=32)
    agent = make_agent(algo, s32, seed=0)
    assert agent.spec.obs_dim == 34 and agent.spec.num_sectors == 32
    env = gym.make(ID, scenario=s32)
    assert make_agent(algo, env).spec.obs_dim == 34                     # or from the env itself
    obs, _ = env.reset(seed=0)
    a, _ = agent.act(obs, agent.initial_state(1))
    assert 0 <= a < 16
    with pytest.raises(ValueError, match="num_sectors=32.*num_sectors=16"):
        agent.act(np.zeros(18, dtype=np.float32), agent.initial_state(1))
    agent.save(tmp_path / "m")
    back = load(tmp_path / "m", scenario=s32)
    assert back.spec.obs_dim == 34
    with pytest.raises(ValueError, match="num_sectors"):
        load(tmp_path / "m", scenario="mixed")
    with pytest.raises(ValueError, match="num_sectors=32"):
        run_episodes(back, "mixed", episodes=1, seed=0)
    eps = run_episodes(back, "mixed", episodes=2, seed=0, num_sectors=32)
    assert len(eps) == 2


def test_layered_rqn_input_and_heading_head_follow_num_sectors():
    from uavnav.agents import make_agent

    # heading head, sensor delta (one per sector) and the tracker's clearances (one per heading)
    ours = make_agent("layered-rqn", make_scenario("mixed", num_sectors=32))
    assert ours.in_dim == 34 + 32 + 16 and ours.nets["avoid"].ns == 32
    paper = make_agent("layered-rqn", make_scenario("mixed", num_sectors=32),
                       config="configs/algos/layered-rqn-paper.toml")
    assert paper.in_dim == 34
    odd = make_agent("layered-rqn", make_scenario("mixed", num_sectors=20))
    assert odd.in_dim == 22 + 20 + 16
    s = odd.initial_state(2)
    a, s = odd.act(np.random.default_rng(0).random((2, 22)).astype(np.float32), s)
    assert s["prev_range"].shape == (2, 20)


def test_heading_head_at_32_sectors_is_rotation_equivariant():
    """Rolling the 32-sector ring by 2k sectors and the bearing by k headings rolls Q by k headings."""
    from uavnav.agents.nets import HeadingLSTMQ

    torch.manual_seed(0)
    net = HeadingLSTMQ(34, 8, 1, 16, num_sectors=32)
    with torch.no_grad():
        net.head.weight.zero_()
    rng = np.random.default_rng(3)
    x = rng.random((4, 34)).astype(np.float32)
    x[:, 33] = rng.uniform(-1, 1, 4)
    s = net.zero_state(4)
    q = net.step(torch.from_numpy(x), s)[0]
    for k in (1, 6):
        xr = x.copy()
        xr[:, :32] = np.roll(x[:, :32], 2 * k, axis=1)
        xr[:, 33] = ((x[:, 33] * np.pi + 2 * np.pi * k / 16 + np.pi) % (2 * np.pi) - np.pi) / np.pi
        qr = net.step(torch.from_numpy(xr), s)[0]
        torch.testing.assert_close(qr, torch.roll(q, k, dims=1), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="num_sectors=32"):
        HeadingLSTMQ(18, 8, 1, 16, num_sectors=32)


@pytest.mark.parametrize("algo", ["dqn", "layered-rqn"])
def test_a_32_sector_agent_trains_on_its_own_scenario(algo):
    from uavnav.agents import make_agent

    agent = make_agent(algo, make_scenario("convergence", num_sectors=32),
                       config={"learning_starts": 20, "batch_size": 8, "buffer_size": 4000}, seed=0)
    summary = agent.learn(2, num_envs=2)             # the default scenario keeps the agent's 32 sectors
    assert agent.episodes >= 2 and summary["episodes"] == agent.episodes and agent.updates > 0
