"""The learner (uavnav.agents.learner): a run whose gradient steps run in a learner process is the run whose gradient
steps run inline, bit for bit (weights, targets, optimizer state, every metrics.csv column but the clock), for
every algorithm family and for the plans that carry priorities and sequences; failures in the learner process
surface as errors naming it; a bad mode is refused before anything is written."""

import csv

import numpy as np
import pytest
import torch
from lrqn_configs import TD_MACHINERY

from uavnav import agents
from uavnav.agents import checkpoint as ckpt
from uavnav.agents import learner as L
from uavnav.agents import train
from uavnav.agents.dqn import DQNAgent

pytestmark = pytest.mark.skipif(not L.process_usable(), reason="needs fork and 2 CPUs")

CASES = {
    "dqn": ("dqn", {"hidden": [32, 32], "learning_starts": 48, "batch_size": 16}),
    "ddqn": ("ddqn", {"hidden": [32, 32], "learning_starts": 48, "batch_size": 16}),
    "dpqn": ("dpqn", {"hidden": [32, 32], "learning_starts": 48, "batch_size": 16}),
    "drqn": ("drqn", {"hidden": 16, "learning_starts": 48, "batch_size": 4, "seq_len": 8}),
    "layered-rqn": ("layered-rqn", {"hidden": 16, "packed_hidden": 8, "learning_starts": 48, "batch_size": 16}),
    "layered-rqn-td-prioritized-nstep": ("layered-rqn", dict(TD_MACHINERY, hidden=16, packed_hidden=8,
                                                             learning_starts=48, batch_size=16,
                                                             avoid_prioritized=True, avoid_n_step=3)),
    "layered-rqn-unroll": ("layered-rqn", {"hidden": 16, "packed_hidden": 8, "learning_starts": 48,
                                           "batch_size": 16, "avoid_unroll": 4, "avoid_sequences": 8}),
}


def _state(agent) -> dict[str, np.ndarray]:
    out = dict(agent.weights_arrays())
    files, js = agent.training_files()
    for name in ("target.safetensors", "optimizer.safetensors", "replay.safetensors"):
        out.update({f"{name}:{k}": v for k, v in files[name].items()})
    out["updates"] = np.array(js["updates"])
    return out


def _rows(path):
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    keep = [i for i, k in enumerate(lines[0]) if k != "wall_time"]
    return [[row[i] for i in keep] for row in lines]


@pytest.mark.parametrize("case", list(CASES))
def test_a_learner_process_trains_the_inline_run_bit_for_bit(case, tmp_path):
    algo, cfg = CASES[case]
    runs = {}
    for mode in ("inline", "process"):
        agent = agents.make_agent(algo, "convergence", cfg, seed=2)
        env = train.make_env("convergence", 4, max_frames_training=40)
        train.run(agent, episodes=12, env=env, seed=2, out=tmp_path / mode, learner=mode, checkpoint_every=5)
        runs[mode] = agent
    a, b = _state(runs["inline"]), _state(runs["process"])
    assert int(a["updates"]) > 3, "too short to take gradient steps"
    assert a.keys() == b.keys()
    diff = [k for k in a if not np.array_equal(a[k], b[k])]
    assert not diff, diff[:5]
    assert _rows(tmp_path / "inline" / "metrics.csv") == _rows(tmp_path / "process" / "metrics.csv")
    # the checkpoint on disk holds the learner process's targets and optimizer state, not stale copies
    _, _, files = ckpt.read_model_dir(tmp_path / "process" / "model", ("optimizer.safetensors",))
    opt = files["optimizer.safetensors"]
    assert opt and all(np.array_equal(np.ravel(v), np.ravel(b[f"optimizer.safetensors:{k}"])) for k, v in opt.items())


def test_the_process_learner_hands_weights_back_after_every_update():
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    lrn = L.make_learner(agent, "process")
    assert lrn.mode == "process"
    agent.replay.add({"x": np.random.default_rng(0).random((64, agent.in_dim), dtype=np.float32),
                      "a": np.zeros(64, np.int64), "r": np.ones(64, np.float32),
                      "x2": np.zeros((64, agent.in_dim), np.float32), "done": np.zeros(64, np.float32)})
    before = [p.detach().clone() for p in agent.q.parameters()]
    try:
        plan = agent.plan_update(np.zeros(4, bool))
        lrn.submit(plan)
        assert all(np.array_equal(p.detach(), q) for p, q in zip(agent.q.parameters(), before))  # not yet
        stats = lrn.collect()
        assert stats is not None and np.isfinite(stats["q/loss"]) and agent.updates == 1
        assert any(not np.array_equal(p.detach(), q) for p, q in zip(agent.q.parameters(), before))
        assert lrn.collect() is None                      # nothing in flight
    finally:
        lrn.close()
    assert int(agent.opt.state[next(agent.q.parameters())]["step"]) == 1    # the optimizer state came back


def test_a_failure_in_the_learner_process_is_raised_here_with_its_traceback():
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    lrn = L.make_learner(agent, "process")
    try:
        x = np.zeros((2, agent.in_dim), np.float32)
        lrn.submit([agents.base.Step("learn_batch", {"b": {"x": x, "x2": x}})])     # no "a": fails there
        with pytest.raises(RuntimeError, match="(?s)learner process failed.*KeyError"):
            lrn.collect()
    finally:
        lrn.close()
    lrn = L.make_learner(agent, "process")
    lrn.submit([agents.base.Step("learn_batch", {"b": {"x": x, "x2": x}})])
    lrn.proc.kill()
    lrn.proc.join()
    with pytest.raises(RuntimeError, match="learner process ended unexpectedly"):
        lrn.collect()
    lrn.close()


def test_the_target_values_computed_here_reach_the_learner_and_a_failure_there_stops_the_step():
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    agent.ensure_training()
    rng = np.random.default_rng(0)
    b = {"x": rng.random((8, agent.in_dim), dtype=np.float32), "x2": rng.random((8, agent.in_dim), dtype=np.float32),
         "a": rng.integers(0, 16, 8), "r": rng.random(8, dtype=np.float32), "done": np.zeros(8, np.float32)}
    twin = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    twin.ensure_training()
    want, _ = twin.learn_batch(b)                  # the same step, everything computed in one process
    lrn = L.make_learner(agent, "process")
    try:
        lrn.submit([agents.base.Step("learn_batch", {"b": b})])
        assert lrn.collect() == want
        for p, q in zip(agent.q_target.parameters(), twin.q_target.parameters()):
            assert torch.equal(p, q)               # the target soft-updated here as in the learner
        agent.target_values = lambda plan: 1 / 0
        with pytest.raises(ZeroDivisionError):     # the target values fail here: this error, nothing left in flight
            lrn.submit([agents.base.Step("learn_batch", {"b": b})])
        assert lrn.plan is None and lrn.collect() is None and lrn.proc.is_alive()
        del agent.target_values
        no_a = {k: v for k, v in b.items() if k != "a"}
        lrn.submit([agents.base.Step("learn_batch", {"b": no_a})])     # fails before it asks for the values
        with pytest.raises(RuntimeError, match="(?s)learner process failed.*KeyError"):
            lrn.collect()
        lrn.submit([agents.base.Step("learn_batch", {"b": b})])     # the learner serves on
        assert lrn.collect() == twin.learn_batch(b)[0]
    finally:
        lrn.close()


class _OwnTargets(DQNAgent):
    """A DQN whose learner computes its target values itself: the loop sends None for every plan."""

    def target_values(self, plan):
        return None

    def follow_update(self, plan):
        pass


def test_an_agent_that_sends_no_target_values_trains_bit_for_bit_and_a_plan_of_two_steps_is_refused(tmp_path):
    runs = {}
    for mode in ("inline", "process"):
        agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=2)
        agent.__class__ = _OwnTargets
        train.run(agent, episodes=8, env=train.make_env("convergence", 4, max_frames_training=40), seed=2,
                  learner=mode)
        runs[mode] = agent
    assert runs["inline"].updates > 3
    for name, arr in runs["inline"].weights_arrays().items():
        assert np.array_equal(arr, runs["process"].weights_arrays()[name]), name
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=2)
    step = agents.base.Step("learn_batch", {"b": {"x2": np.zeros((2, agent.in_dim), np.float32)}})
    with pytest.raises(ValueError, match="plans of one gradient step, got 2"):
        agent.target_values([step, step])


def test_a_bad_learner_mode_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="learner must be one of auto, inline, process, got 'gpu'"):
        train.run(algo="dqn", episodes=1, out=tmp_path / "run", learner="gpu")
    assert not (tmp_path / "run").exists()
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    assert L.make_learner(agent, "inline").mode == "inline"
    assert L.make_learner(agent, "auto").mode == "process"      # this test process has a spare core


def test_the_arena_carries_nested_plans_and_refuses_what_does_not_fit():
    step = agents.base.Step("m", {"b": {"x": np.arange(12, dtype=np.float32).reshape(3, 4), "k": 3},
                                  "l": [np.ones(5, bool), "s"]}, slots=np.array([4, 2]))
    arena = L._Arena(1 << 12)
    packed = arena.pack([step])
    back = arena.unpack(packed)[0]
    assert isinstance(back, agents.base.Step) and back.method == "m" and back.args["b"]["k"] == 3
    np.testing.assert_array_equal(back.args["b"]["x"], step.args["b"]["x"])
    assert back.args["l"][0].dtype == bool and back.args["l"][1] == "s"
    np.testing.assert_array_equal(back.slots, [4, 2])
    assert L._Arena(64).pack([step]) is None                    # too big: the learner gets it pickled


def test_a_plan_too_big_for_the_arena_goes_pickled_and_gives_the_same_update():
    runs = []
    for small in (False, True):
        agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
        agent.replay.add({"x": np.random.default_rng(0).random((64, agent.in_dim), dtype=np.float32),
                          "a": np.zeros(64, np.int64), "r": np.ones(64, np.float32),
                          "x2": np.zeros((64, agent.in_dim), np.float32), "done": np.zeros(64, np.float32)})
        lrn = L.make_learner(agent, "process")
        try:
            lrn.submit(agent.plan_update(np.zeros(4, bool)))
            lrn.collect()
            if small:
                lrn.arena = L._Arena(64)
            lrn.submit(agent.plan_update(np.zeros(4, bool)))
            stats = lrn.collect()
        finally:
            lrn.close()
        runs.append((stats, [p.detach().clone() for p in agent.q.parameters()]))
    assert runs[0][0] == runs[1][0]
    assert all(np.array_equal(a, b) for a, b in zip(runs[0][1], runs[1][1]))


def test_closing_with_a_plan_in_flight_takes_its_answer_first():
    agent = agents.make_agent("dqn", "convergence", CASES["dqn"][1], seed=0)
    agent.replay.add({"x": np.random.default_rng(0).random((64, agent.in_dim), dtype=np.float32),
                      "a": np.zeros(64, np.int64), "r": np.ones(64, np.float32),
                      "x2": np.zeros((64, agent.in_dim), np.float32), "done": np.zeros(64, np.float32)})
    lrn = L.make_learner(agent, "process")
    lrn.submit(agent.plan_update(np.zeros(4, bool)))
    lrn.close()                                  # as after an error in the loop before collect
    assert lrn.proc is None and agent.updates == 1
    assert int(agent.opt.state[next(agent.q.parameters())]["step"]) == 1
