"""Typed configs: the paper's defaults, TOML files, errors that name the key."""

import dataclasses

import pytest

from uavnav import agents
from uavnav.agents import config as C
from uavnav.agents.nets import num_params


@pytest.mark.parametrize("algo", agents.ALGOS)
def test_every_field_has_a_docstring_and_the_shipped_toml_is_the_default(algo):
    cls = C.config_class(algo)
    docs = C.field_docs(cls)
    for f in dataclasses.fields(cls):
        assert docs.get(f.name, "").strip(), f"{algo}.{f.name} has no docstring"
    cfg = C.load_toml(algo, f"configs/algos/{algo}.toml")
    assert C.to_dict(cfg) == C.to_dict(cls())


def test_paper_hyper_parameters_are_the_paper_configs():
    # every algorithm's paper settings are its -paper.toml (docs/findings.md)
    paper = C.load_toml("layered-rqn", "configs/algos/layered-rqn-paper.toml")
    default = C.LayeredRQNConfig()
    for lay in (paper, default):      # our defaults keep the paper's sizes, rates and schedule
        assert (lay.hidden, lay.layers, lay.lr_avoid, lay.lr_acquire, lay.lr_packed) == (120, 2, 1e-3, 1e-3, 1e-4)
        assert (lay.gamma, lay.eps_start, lay.soft_update_keep, lay.tau, lay.zeta) == (0.99, 0.3, 0.95, 3, 0.5)
    for algo in agents.ALGOS:
        c = C.load_toml(algo, f"configs/algos/{algo}-paper.toml")
        assert (c.gamma, c.eps_start, c.eps_decay, c.soft_update_keep, c.buffer_size) == (0.99, 0.3, 1e-3, 0.95, 8100)
    # the paper's Avoid TD updates and Packed Network choosing (exploring its choice); ours are docs/findings.md's
    section9 = ("avoid_critic", "tracker_input", "tracker_veto", "fusion", "explore_choice")
    assert [getattr(paper, k) for k in section9] == ["td", False, False, "packed", True]
    assert [getattr(default, k) for k in section9] == ["truth", True, True, "verdict", False]
    assert default.buffer_size == 100_000
    drqn = C.load_toml("drqn", "configs/algos/drqn-paper.toml")
    assert (drqn.hidden, drqn.layers, drqn.seq_len, drqn.lr) == (120, 2, 40, 1e-3)
    # MLP baselines have about the parameters of one 2 x 120 LSTM Q-network
    lstm = agents.make_agent("drqn", "convergence", drqn)
    mlp = agents.make_agent("dqn", "convergence", C.load_toml("dqn", "configs/algos/dqn-paper.toml"))
    ratio = num_params(mlp.q) / num_params(lstm.q)
    assert 0.8 < ratio < 1.25, ratio
    # the paper's Layered-RQN (configs/algos/layered-rqn-paper.toml): 18 inputs, plain heads, DRQN's size
    layered = agents.make_agent("layered-rqn", "convergence", paper)
    assert num_params(layered.nets["avoid"]) == num_params(lstm.q)
    assert [net.lstm.input_size for net in layered.nets.values()] == [18, 18, 18]
    assert [net.head.out_features for net in layered.nets.values()] == [16, 16, 2]
    assert not (paper.heading_head or paper.sensor_delta or paper.avoid_continuing)
    assert (paper.avoid_gamma, paper.avoid_proximity, paper.avoid_reward_offset) == (0.99, "sensors", 4.0)
    # our defaults: the readings' change and track's clearance of each heading as 16 + 16 more inputs,
    # heading-shared heads on Avoid and Acquire
    ours = agents.make_agent("layered-rqn", "convergence")
    assert ours.in_dim == 18 + 16 + 16
    assert [net.lstm.input_size for net in ours.nets.values()] == [50, 50, 50]
    assert [type(net).__name__ for net in ours.nets.values()] == ["HeadingLSTMQ", "HeadingLSTMQ", "LSTMQ"]


def test_unknown_keys_are_named(tmp_path):
    with pytest.raises(ValueError, match="unknown config key.*learning_rate.*zzz"):
        C.from_mapping("dqn", {"learning_rate": 1e-3, "zzz": 1})
    p = tmp_path / "c.toml"
    p.write_text('algo = "dqn"\nlr = 0.01\nbogus_key = 3\n')
    with pytest.raises(ValueError, match="bogus_key"):
        C.load_toml("dqn", p)
    with pytest.raises(ValueError, match="unknown config key.*packed_hidden"):
        C.from_mapping("dqn", {"packed_hidden": 3})     # a layered-rqn key is unknown to dqn


@pytest.mark.parametrize("values, match", [
    ({"batch_size": 2.5}, "batch_size.*integer"),
    ({"batch_size": 0}, "batch_size.*>= 1"),
    ({"gamma": 1.5}, "gamma.*\\[0, 1\\]"),
    ({"lr": 0}, "lr.*> 0"),
    ({"lr": "fast"}, "lr.*number"),
    ({"target_memory": 1}, "target_memory.*true or false"),
    ({"hidden": [64, 0]}, "hidden.*positive"),
    ({"hidden": 64}, "hidden.*list"),
    ({"eps_start": 0.1, "eps_final": 0.2}, "eps_final"),
    ({"lr": float("nan")}, "lr.*finite"),
])
def test_bad_values_are_rejected_naming_the_field(values, match):
    with pytest.raises(ValueError, match=match):
        C.from_mapping("dqn", values)


def test_file_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        C.load_toml("dqn", tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("lr = = 1\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        C.load_toml("dqn", bad)
    other = tmp_path / "other.toml"
    other.write_text('algo = "drqn"\n')
    with pytest.raises(ValueError, match="for algo 'drqn', not 'dqn'"):
        C.load_toml("dqn", other)
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'"):
        agents.make_agent("ppo", "convergence")


def test_toml_roundtrip_of_a_changed_config(tmp_path):
    cfg = C.from_mapping("layered-rqn", {"hidden": 32, "target_memory": False, "zeta": 0.25})
    p = tmp_path / "x.toml"
    p.write_text(C.to_toml("layered-rqn", cfg))
    assert C.load_toml("layered-rqn", p) == cfg
