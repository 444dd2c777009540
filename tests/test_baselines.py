"""The four baselines (DQN, DDQN, DPQN, DRQN): bearing encoding, learning reward, the double target, old
checkpoints, and that each learns the airspace without obstacles (fly straight at the target)."""

import json

import numpy as np
import pytest
import torch

from uavnav import agents
from uavnav.agents import config as C
from uavnav.agents import features as F
from uavnav.agents import train
from uavnav.agents.checkpoint import sha256

BASELINES = ("dqn", "ddqn", "dpqn", "drqn")


# ----------------------------------------------------------------------------------- bearing encoding
def _frame(bearing, dist=0.3):
    x = np.ones((len(bearing), 18), np.float32)
    x[:, 16] = dist
    x[:, 17] = np.asarray(bearing) / np.pi
    return x


def test_angle_encoding_is_the_sensor_frame_unchanged():
    x = _frame([0.3, -2.0])
    assert F.encode_bearing(x, "angle") is x
    assert F.input_width(18, "angle") == 18


def test_cos_sin_encoding_is_continuous_across_pi():
    b = np.array([np.pi - 1e-3, -np.pi + 1e-3, 0.0, np.pi / 2, -np.pi / 2])
    x = F.encode_bearing(_frame(b), "cos_sin")
    assert x.shape == (5, 19) and x.dtype == np.float32 and F.input_width(18, "cos_sin") == 19
    np.testing.assert_array_equal(x[:, :17], _frame(b)[:, :17])          # readings and distance untouched
    np.testing.assert_allclose(x[:, 17:], np.stack([np.cos(b), np.sin(b)], 1), atol=1e-6)
    assert np.abs(x[0, 17:] - x[1, 17:]).max() < 3e-3                   # the angle / pi input jumps by 2 here
    assert abs(_frame(b)[0, 17] - _frame(b)[1, 17]) > 1.99


def test_cos_sin_of_a_never_seen_target_is_zero():
    x = _frame([0.0, 1.0], dist=-1.0)                                    # covered before ever seen: (-1, 0)
    np.testing.assert_array_equal(F.encode_bearing(x, "cos_sin")[:, 17:], 0.0)


def test_unknown_encoding_and_proximity_are_errors_naming_the_field():
    with pytest.raises(ValueError, match="bearing_encoding"):
        C.from_mapping("dqn", {"bearing_encoding": "degrees"})
    with pytest.raises(ValueError, match="proximity"):
        C.from_mapping("drqn", {"proximity": "walls"})
    with pytest.raises(ValueError, match="bearing_encoding"):
        F.encode_bearing(_frame([0.0]), "degrees")


@pytest.mark.parametrize("algo", BASELINES)
def test_cos_sin_agents_see_the_bearing_as_cos_sin(algo):
    agent = agents.make_agent(algo, "mixed", {"bearing_encoding": "cos_sin", "tracker_input": False,
                                              "tracker_veto": False})
    obs = _frame([np.pi - 1e-3, -np.pi + 1e-3])
    x, _ = agent.preprocess(obs, agent.initial_state(2))
    assert x.shape == (2, 19)
    ours = agents.make_agent(algo, "mixed", {"bearing_encoding": "cos_sin"})     # + the front end's 16 clearances
    x_ours, _ = ours.preprocess(obs, ours.initial_state(2))
    assert x_ours.shape == (2, 19 + 16)
    np.testing.assert_array_equal(x_ours[:, :19], x)
    a, _ = agent.act(obs, agent.initial_state(2))                       # the network takes it
    assert a.shape == (2,)


# ------------------------------------------------------------------------------------ learning reward
def test_obstacle_proximity_replaces_the_wall_closeness_only():
    spec = F.EnvSpec()
    info = {"d_min": np.array([30.0, 100.0, 50.0]), "d_obstacle": np.array([100.0, 100.0, 20.0])}
    reward = np.array([-1.0, 0.5, -3.0])
    np.testing.assert_array_equal(F.learning_reward(reward, info, spec, "sensors"), reward)
    got = F.learning_reward(reward, info, spec, "obstacles")
    # alpha (1 - d / range)^beta, alpha = 4, beta = 2: a wall at 30 m costs 1.96; an obstacle at 20 m 2.56
    np.testing.assert_allclose(got, [-1.0 + 1.96, 0.5, -3.0 + 1.0 - 2.56])


def test_obstacle_proximity_reward_matches_the_env_without_walls_in_range():
    env = train.make_env("mixed", 4)
    obs, _ = env.reset(seed=3)
    spec = F.EnvSpec.from_scenario("mixed")
    for _ in range(30):
        obs, reward, term, trunc, info = env.step(np.full(4, 3))
        r = F.learning_reward(reward, info, spec, "obstacles")
        same = info["d_min"] >= info["d_obstacle"] - 1e-9             # the nearest reading is an obstacle
        np.testing.assert_allclose(r[same], reward[same], atol=1e-9)


# --------------------------------------------------------------------------------- the double target
def test_dqn_honours_double_and_matches_ddqn():
    spec = F.EnvSpec.from_scenario("convergence")
    dqn = agents.make_agent("dqn", spec, {"double": True}, seed=1)
    ddqn = agents.make_agent("ddqn", spec, {}, seed=1)
    ddqn.q.load_state_dict(dqn.q.state_dict())
    torch.manual_seed(0)
    for net in (dqn.q_target, ddqn.q_target):
        with torch.no_grad():
            for p in net.parameters():
                p.mul_(0.5)                                             # a target unlike the eval network
    x2 = torch.randn(32, dqn.in_dim)
    r, done = torch.randn(32), (torch.rand(32) < 0.3).float()
    y_double = dqn.td_target(r, x2, done)
    torch.testing.assert_close(y_double, ddqn.td_target(r, x2, done))
    plain = agents.make_agent("dqn", spec, {}, seed=1)
    plain.q.load_state_dict(dqn.q.state_dict())
    plain.q_target.load_state_dict(dqn.q_target.state_dict())
    assert not torch.allclose(plain.td_target(r, x2, done), y_double)   # max_a Q_target differs


# ------------------------------------------------------------------------------- old checkpoints load
@pytest.mark.parametrize("algo", BASELINES)
def test_a_checkpoint_saved_before_the_new_fields_loads_as_trained(algo, tmp_path):
    cfg = dict(C.to_dict(C.load_toml(algo, f"configs/algos/{algo}-paper.toml")))
    agent = agents.make_agent(algo, "mixed", cfg, seed=2)
    agent.save(tmp_path / "m", weights_only=True)
    cj = tmp_path / "m" / "config.json"
    data = json.loads(cj.read_text())
    for k in C.SAVED_BEFORE[algo]:
        data["config"].pop(k)                                           # as written before these fields existed
    cj.write_text(json.dumps(data))
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    meta["files"]["config.json"] = sha256(cj)
    (tmp_path / "m" / "meta.json").write_text(json.dumps(meta))
    loaded = agents.load(tmp_path / "m")
    assert loaded.config.bearing_encoding == "angle" and loaded.config.proximity == "sensors"
    obs = np.random.default_rng(0).random((3, 18)).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs, loaded.initial_state(3))[0],
                                  agent.act(obs, agent.initial_state(3))[0])


@pytest.mark.parametrize("algo", BASELINES)
def test_the_paper_variant_is_the_paper(algo):
    paper = C.load_toml(algo, f"configs/algos/{algo}-paper.toml")
    assert (paper.gamma, paper.eps_start, paper.eps_decay, paper.soft_update_keep, paper.buffer_size,
            paper.lr, paper.reward_scale) == (0.99, 0.3, 1e-3, 0.95, 8100, 1e-3, 1.0)
    assert (paper.bearing_encoding, paper.proximity) == ("angle", "sensors")


# ------------------------------------------------------------------- learning the no-obstacle airspace
EMPTY = dict(num_obstacles=0)
SMALL = {"dqn": {"hidden": [64, 64]}, "ddqn": {"hidden": [64, 64]}, "dpqn": {"hidden": [64, 64]},
         "drqn": {"hidden": 32, "seq_len": 20}}
"""Our defaults with smaller networks (the task is easy) and a faster schedule: a test, not a benchmark."""
FAST = dict(learning_starts=500, eps_decay=0.01, eps_final=0.05)


def _sr(policy, episodes=40):
    from uavnav.eval.runner import run_episodes

    rs = run_episodes(policy, scenario="convergence", mode="validation", episodes=episodes, seed=3,
                      max_frames_validation=200, **EMPTY)
    return float(np.mean([r["success"] for r in rs]))


class _Random:
    name = "random"
    uses_ground_truth = False

    def __init__(self):
        self.rng = np.random.default_rng(0)

    def initial_state(self, n):
        return {"n": np.zeros(n)}

    def reset_state(self, state, mask):
        return state

    def act(self, obs, state, explore=False, world=None):
        return self.rng.integers(0, 16, size=len(obs)), state


@pytest.mark.parametrize("algo", BASELINES)
def test_each_baseline_learns_to_fly_straight_to_the_target_without_obstacles(algo):
    from uavnav.sim.scenarios import make_scenario

    scen = make_scenario("convergence", **EMPTY)
    agent = agents.make_agent(algo, scen, dict(SMALL[algo], **FAST), seed=0)
    train.run(agent, scenario=scen, episodes=300, seed=0, log=lambda m: None)
    learned, random = _sr(agent), _sr(_Random())
    assert random < 0.1, random                       # a random walk does not find a 5 m target in 200 frames
    # the optimum (greedy flight) reaches every one; ours reach 0.975-1.0 on training seeds 0 and 1, the paper's
    # settings (configs/algos/<algo>-paper.toml, same budget) 0.0-0.8
    assert learned >= 0.9, learned
