"""Checkpoints: save -> load gives the same greedy actions, safetensors + JSON only, bad files are
errors, and an interrupted run resumed from its checkpoint finishes exactly as an uninterrupted one."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from uavnav import agents
from uavnav.agents import checkpoint as ckpt
from uavnav.agents import train

TINY = {"dqn": {"hidden": [24, 24], "learning_starts": 100, "batch_size": 16, "buffer_size": 600},
        "ddqn": {"hidden": [24, 24], "learning_starts": 100, "batch_size": 16, "buffer_size": 600},
        "dpqn": {"hidden": [24, 24], "learning_starts": 100, "batch_size": 16, "buffer_size": 600},
        "drqn": {"hidden": 12, "learning_starts": 100, "batch_size": 4, "seq_len": 10, "buffer_size": 600},
        "layered-rqn": {"hidden": 12, "packed_hidden": 8, "learning_starts": 100, "batch_size": 16,
                        "buffer_size": 600}}


def _rollout(agent, steps=25, n=5, seed=11):
    env = train.make_env("mixed", n, cover_target_from=8)
    obs, _ = env.reset(seed=seed)
    state = agent.reset_state(agent.initial_state(n), np.ones(n, bool))
    out = []
    for _ in range(steps):
        a, state = agent.act(obs, state)
        out.append(a)
        obs, _, term, trunc, _ = env.step(a)
        state = agent.reset_state(state, term | trunc)
    return np.stack(out)


@pytest.mark.parametrize("algo", agents.ALGOS)
def test_save_load_gives_identical_greedy_actions_and_metadata(algo, tmp_path):
    agent = agents.make_agent(algo, "mixed", dict(TINY[algo], target_memory=algo != "dqn"), seed=5)
    agent.learn(6, num_envs=4)                        # some learning, so weights are not the init
    agent.save(tmp_path / "m")
    loaded = agents.load(tmp_path / "m")
    assert type(loaded) is type(agent) and loaded.config == agent.config
    assert loaded.config.target_memory == (algo != "dqn")
    np.testing.assert_array_equal(_rollout(agent), _rollout(loaded))
    m = loaded.metadata
    assert m["algo"] == algo and m["scenario"] == "mixed" and m["seed"] == 5 and m["episodes"] == 6
    json.dumps(m)                                     # evaluation prints it
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    assert meta["versions"]["torch"] == torch.__version__ and "git_commit" in meta and meta["format"]
    assert set(os.listdir(tmp_path / "m")) >= {"weights.safetensors", "config.json", "meta.json"}
    single, _ = loaded.act(np.zeros(18, np.float32), loaded.initial_state(1))
    assert isinstance(single, int)


def test_loading_never_unpickles(tmp_path, monkeypatch):
    agent = agents.make_agent("layered-rqn", "convergence", TINY["layered-rqn"])
    agent.save(tmp_path / "m")

    def boom(*a, **k):
        raise AssertionError("unpickling during load")

    for mod, name in ((pickle, "load"), (pickle, "loads"), (torch, "load")):
        monkeypatch.setattr(mod, name, boom)
    monkeypatch.setattr(pickle, "Unpickler", boom)
    loaded = agents.load(tmp_path / "m")
    obs = np.random.default_rng(0).random((3, 18)).astype(np.float32)
    a_loaded, _ = loaded.act(obs, loaded.initial_state(3))
    np.testing.assert_array_equal(a_loaded, agent.act(obs, agent.initial_state(3))[0])
    for f in (tmp_path / "m").iterdir():              # nothing in the checkpoint is a pickle
        assert f.suffix in (".json", ".safetensors")
        assert not f.read_bytes().startswith(b"\x80")


def test_bad_checkpoints_are_value_errors(tmp_path):
    agent = agents.make_agent("drqn", "convergence", TINY["drqn"])
    agent.save(tmp_path / "m", weights_only=True)
    assert agents.load(tmp_path / "m").metadata["algo"] == "drqn"
    with pytest.raises(ValueError, match="holds a 'drqn' model, not 'layered-rqn'"):
        agents.load(tmp_path / "m", algo="layered-rqn")
    with pytest.raises(ValueError, match="does not exist"):
        agents.load(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="not a model directory"):
        agents.load(tmp_path)
    for name, damage in (("weights.safetensors", "flip"), ("weights.safetensors", "truncate"),
                         ("config.json", "truncate"), ("weights.safetensors", "delete"), ("meta.json", "garble")):
        d = tmp_path / f"{name}-{damage}"
        agent.save(d, weights_only=True)
        f = d / name
        b = bytearray(f.read_bytes())
        if damage == "flip":
            b[len(b) // 2] ^= 0xFF
            f.write_bytes(bytes(b))
        elif damage == "truncate":
            f.write_bytes(bytes(b[: len(b) // 2]))
        elif damage == "garble":
            f.write_text("{not json")
        else:
            f.unlink()
        with pytest.raises(ValueError, match="corrupted|missing|not a uavnav"):
            agents.load(d)


def test_shipped_layered_rqn_is_small_and_atomic_saves_keep_the_old_one_on_failure(tmp_path, monkeypatch):
    agent = agents.make_agent("layered-rqn", "mixed")
    agent.save(tmp_path / "ship", weights_only=True)
    size = sum(f.stat().st_size for f in (tmp_path / "ship").iterdir())
    assert size < 2.0e6, size
    before = {f.name: f.read_bytes() for f in (tmp_path / "ship").iterdir()}

    def fail(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(ckpt, "write_json", fail)
    with pytest.raises(OSError):
        agent.save(tmp_path / "ship", weights_only=True)
    assert {f.name: f.read_bytes() for f in (tmp_path / "ship").iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ship")]


def _rows(path):
    lines = Path(path).read_text().splitlines()
    head = lines[0].split(",")
    w = head.index("wall_time")
    return head, [",".join(x for i, x in enumerate(line.split(",")) if i != w) for line in lines[1:]]


def _weights(path):
    from safetensors.numpy import load_file

    return load_file(str(Path(path) / "model" / "weights.safetensors"))


@pytest.mark.parametrize("algo", agents.ALGOS)
def test_resume_after_interruption_is_identical_episode_for_episode(algo, tmp_path):
    kw = dict(algo=algo, scenario="convergence", episodes=14, seed=2, config=TINY[algo], num_envs=3,
              checkpoint_every=4)
    full = train.run(out=tmp_path / "full", **kw)
    part = train.run(out=tmp_path / "cut", stop=lambda p: p["env_steps"] >= 330, **kw)
    assert part["interrupted"] and 0 < part["episodes"] < 14
    rest = train.run(out=tmp_path / "cut", resume=True, **kw)
    assert rest["episodes"] == full["episodes"] == 14
    head, a = _rows(tmp_path / "full" / "metrics.csv")
    _, b = _rows(tmp_path / "cut" / "metrics.csv")
    assert len(a) == 14 and a == b
    wa, wb = _weights(tmp_path / "full"), _weights(tmp_path / "cut")
    assert wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)
    if algo == "layered-rqn":
        assert "chose_avoid" in head and "reward_packed" in head


def test_resume_refuses_a_different_run_and_changes_nothing(tmp_path):
    kw = dict(scenario="convergence", episodes=3, seed=1, num_envs=2)
    train.run(algo="dqn", out=tmp_path / "r", config=TINY["dqn"], **kw)
    snap = {p: p.read_bytes() for p in (tmp_path / "r").rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="already exists"):
        train.run(algo="dqn", out=tmp_path / "r", config=TINY["dqn"], **kw)
    with pytest.raises(ValueError, match="holds a 'dqn' run, not 'drqn'"):
        train.run(algo="drqn", out=tmp_path / "r", resume=True, **kw)
    with pytest.raises(ValueError, match="seed=1"):
        train.run(algo="dqn", out=tmp_path / "r", resume=True, **dict(kw, seed=2))
    with pytest.raises(ValueError, match="config differs"):
        train.run(algo="dqn", out=tmp_path / "r", resume=True, config=dict(TINY["dqn"], lr=0.5), **kw)
    with pytest.raises(ValueError, match="nothing to resume"):
        train.run(algo="dqn", out=tmp_path / "empty", resume=True, **kw)
    assert {p: p.read_bytes() for p in (tmp_path / "r").rglob("*") if p.is_file()} == snap
    # a larger --episodes continues the same run
    more = train.run(algo="dqn", out=tmp_path / "r", resume=True, **dict(kw, episodes=5))
    assert more["episodes"] == 5 and len(_rows(tmp_path / "r" / "metrics.csv")[1]) == 5


def test_ctrl_c_saves_and_resume_finishes_like_an_uninterrupted_run(tmp_path):
    cfg = tmp_path / "tiny.toml"
    from uavnav.agents import config as C

    cfg.write_text(C.to_toml("layered-rqn", C.from_mapping("layered-rqn", TINY["layered-rqn"])))
    args = ["--algo", "layered-rqn", "--scenario", "convergence", "--episodes", "400", "--seed", "4",
            "--config", str(cfg), "--num-envs", "3", "--checkpoint-every", "1000"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "uavnav.cli", "train", *args, "--out", str(tmp_path / "cut"),
                             "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / "cut" / "metrics.csv"
    deadline = time.time() + 300          # a loaded machine can take long to start the interpreter
    while time.time() < deadline and (not metrics.exists() or len(metrics.read_text().splitlines()) < 2):
        time.sleep(0.1)
    assert metrics.exists(), "the training run never started"
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "checkpoint saved" in err
    meta = json.loads((tmp_path / "cut" / "model" / "meta.json").read_text())
    done = meta["episodes"]
    assert 0 < done < 400
    from uavnav.cli import main

    target = done + 5
    assert main(["train", *args[:5], str(target), *args[6:], "--out", str(tmp_path / "cut"), "--resume",
                 "--no-progress"]) == 0
    assert main(["train", *args[:5], str(target), *args[6:], "--out", str(tmp_path / "full"), "--no-progress"]) == 0
    _, a = _rows(tmp_path / "full" / "metrics.csv")
    _, b = _rows(tmp_path / "cut" / "metrics.csv")
    assert len(a) == target and a == b


def test_a_model_saved_before_the_avoid_options_loads_as_it_was_trained(tmp_path):
    """config.json files written before a field existed mean the value they were trained with, not today's."""
    from uavnav.agents import config as C
    from uavnav.agents.checkpoint import sha256

    paper = C.load_toml("layered-rqn", "configs/algos/layered-rqn-paper.toml")
    old = agents.make_agent("layered-rqn", "mixed", C.merged(paper, hidden=16, packed_hidden=8), seed=2)
    d = old.save(tmp_path / "old")
    cj = json.loads((d / "config.json").read_text())
    for k in C.SAVED_BEFORE["layered-rqn"]:
        del cj["config"][k]                                   # what an older uavnav wrote
    (d / "config.json").write_text(json.dumps(cj))
    meta = json.loads((d / "meta.json").read_text())
    meta["files"]["config.json"] = sha256(d / "config.json")
    (d / "meta.json").write_text(json.dumps(meta))
    back = agents.load(d)
    assert not (back.config.heading_head or back.config.sensor_delta or back.config.avoid_continuing)
    assert back.config.avoid_proximity == "sensors" and back.in_dim == 18
    c = back.config
    assert (c.avoid_critic, c.tracker_input, c.tracker_veto, c.fusion) == ("td", False, False, "packed")
    obs = np.random.default_rng(0).random((5, 18)).astype(np.float32)
    np.testing.assert_array_equal(back.act(obs, back.initial_state(5))[0], old.act(obs, old.initial_state(5))[0])
