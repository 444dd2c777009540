"""Peers from the ecosystem (SB3 PPO, sb3-contrib RecurrentPPO and QR-DQN): train, save, evaluate, per-env state."""

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sb3_contrib")

from uavnav import agents  # noqa: E402
from uavnav.agents import peers  # noqa: E402
from uavnav.agents.train import BASE_COLUMNS, make_env  # noqa: E402
from uavnav.cli import main  # noqa: E402
from uavnav.eval.runner import run_episodes  # noqa: E402

TINY = {
    "sb3-ppo": "num_envs = 2\nn_steps = 32\nbatch_size = 32\nn_epochs = 2\nnet_arch = [32, 32]\n",
    "sb3-recurrent-ppo": "num_envs = 2\nn_steps = 32\nbatch_size = 32\nn_epochs = 2\nlstm_hidden_size = 16\n"
                         "net_arch = [16]\n",
    "sb3-qrdqn": "num_envs = 2\nlearning_starts = 50\nn_quantiles = 10\nnet_arch = [32]\n",
}
EPISODES = 20
ROOT = Path(__file__).resolve().parent.parent


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scen") / "tiny.toml"
    p.write_text('base = "convergence"\nnum_obstacles = 2\nmax_frames_training = 40\n')
    return str(p)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, scenario_file):
    """Each peer trained for EPISODES episodes through the CLI, once for the module: algo -> (run dir, summary)."""
    runs = {}
    for algo, text in TINY.items():
        d = tmp_path_factory.mktemp(algo)
        cfg = d / "cfg.toml"
        cfg.write_text(text)
        out = d / "run"
        argv = ["train", "--algo", algo, "--scenario", scenario_file, "--episodes", str(EPISODES), "--seed", "1",
                "--out", str(out), "--config", str(cfg), "--no-progress", "--json"]
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = main(argv)
        assert rc == 0
        runs[algo] = (out, json.loads(buf.getvalue().strip().splitlines()[-1]))
    return runs


@pytest.mark.parametrize("algo", peers.PEER_ALGOS)
def test_train_writes_run_dir_and_evaluates(algo, trained, scenario_file, capsys):
    out, summary = trained[algo]
    assert summary["algo"] == algo and summary["episodes"] == EPISODES and not summary["interrupted"]
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == list(range(1, EPISODES + 1))
    assert list(rows[0]) == list(BASE_COLUMNS) + ["env_steps", "wall_time"]
    assert sum(int(r["frames"]) for r in rows) <= summary["env_steps"]
    assert peers.make_config(algo, out / "config.toml") == peers.make_config(algo, {
        k: v for k, v in __import__("tomllib").loads(TINY[algo]).items()})
    meta = json.loads((out / "model" / "meta.json").read_text())
    assert meta["format"] == peers.PEER_FORMAT and meta["algo"] == algo and meta["obs_dim"] == 18
    assert meta["frame_stack"] == (1 if algo == "sb3-recurrent-ppo" else 4) and meta["episodes"] == EPISODES
    assert (out / "model" / "model.zip").is_file()

    rc = main(["evaluate", "--model", str(out), "--scenario", scenario_file, "--mode", "validation",
               "--episodes", "4", "--seed", "0", "--json"])
    assert rc == 0
    ev = _last_json(capsys)
    assert ev["episodes"] == 4 and ev["policy"] == f"model:{algo}" and ev["model_metadata"]["algo"] == algo

    pol = agents.load(out)                                  # the runner drives it like any agent
    assert isinstance(pol, peers.PeerPolicy) and pol.uses_ground_truth is False
    eps = run_episodes(pol, scenario_file, mode="validation", episodes=3, seed=0, num_envs=2)
    assert [e["episode"] for e in eps] == [0, 1, 2]
    assert eps == run_episodes(agents.load(out), scenario_file, mode="validation", episodes=3, seed=0, num_envs=3)


@pytest.mark.parametrize("algo", ["sb3-ppo", "sb3-recurrent-ppo"])
def test_reset_state_zeroes_only_the_masked_env(algo, trained):
    pol = agents.load(trained[algo][0])
    rng = np.random.default_rng(0)
    state = pol.reset_state(pol.initial_state(2), np.ones(2, dtype=bool))
    for _ in range(5):
        _, state = pol.act(rng.random((2, 18), dtype=np.float32), state)
    keys = ["frames"] + (["lstm_h", "lstm_c"] if algo == "sb3-recurrent-ppo" else [])
    for k in keys:
        assert np.abs(state[k]).sum() > 0
    before = {k: v.copy() for k, v in state.items()}
    after = pol.reset_state(state, np.array([True, False]))
    assert after["fresh"].tolist() == [True, False]
    for k in keys:
        env_axis = 1 if k.startswith("lstm") else 0
        zeroed = np.take(after[k], 0, axis=env_axis)
        kept = np.take(after[k], 1, axis=env_axis)
        assert not zeroed.any(), k
        np.testing.assert_array_equal(kept, np.take(before[k], 1, axis=env_axis))
        np.testing.assert_array_equal(state[k], before[k])          # the input state is not changed
    # the reset env now acts exactly like a fresh single-env policy on the same observations
    obs = rng.random((3, 2, 18), dtype=np.float32)
    fresh = pol.initial_state(1)
    for t in range(3):
        a2, after = pol.act(obs[t], after)
        a1, fresh = pol.act(obs[t, :1], fresh)
        assert a2[0] == a1[0]
    np.testing.assert_array_equal(after["frames"][0], fresh["frames"][0])
    if algo == "sb3-recurrent-ppo":
        np.testing.assert_allclose(after["lstm_h"][:, 0], fresh["lstm_h"][:, 0], rtol=1e-5, atol=1e-6)


class _Recorder:
    """A stand-in SB3 model: records the inputs predict() gets."""

    def __init__(self):
        self.inputs = []

    def predict(self, x, deterministic=True):
        self.inputs.append(np.array(x))
        return np.zeros(len(x), dtype=np.int64), None


def test_eval_frame_stack_equals_the_training_adapter():
    """What PeerPolicy builds from raw observations (the runner's view) is what SB3 trained on."""
    stack, n = 4, 3
    vec = peers.make_vec_env(make_env("convergence", n, num_obstacles=2, max_frames_training=7), stack, seed=5)
    pol = peers.PeerPolicy(_Recorder(), "sb3-ppo", 18, stack)
    rng = np.random.default_rng(1)
    obs = vec.reset()
    state = pol.reset_state(pol.initial_state(n), np.ones(n, dtype=bool))
    ends = 0
    for _ in range(25):
        _, state = pol.act(obs[:, -18:], state)
        np.testing.assert_array_equal(pol.model.inputs[-1], obs)
        vec.step_async(rng.integers(0, 16, n))
        obs, rew, dones, infos = vec.step_wait()
        assert obs.shape == (n, 72) and rew.dtype == np.float32
        for i in np.flatnonzero(dones):
            assert infos[i]["terminal_observation"].shape == (72,)
            np.testing.assert_array_equal(infos[i]["terminal_observation"][:54], pol.model.inputs[-1][i, 18:])
        state = pol.reset_state(state, dones)
        ends += int(dones.sum())
    assert ends >= n                      # episode boundaries were crossed
    vec.close()


def test_bad_configs_are_value_errors_naming_the_fields(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown config key.*learning_rat\\b"):
        peers.make_config("sb3-ppo", {"learning_rat": 1e-3})
    with pytest.raises(ValueError, match="batch_size.*buffer_size"):
        peers.make_config("sb3-qrdqn", {"batch_size": 64, "buffer_size": 32})
    with pytest.raises(ValueError, match="batch_size.*n_steps \\* num_envs"):
        peers.make_config("sb3-ppo", {"n_steps": 4, "num_envs": 2, "batch_size": 64})
    with pytest.raises(ValueError, match="'net_arch'"):
        peers.make_config("sb3-recurrent-ppo", {"net_arch": [0]})
    with pytest.raises(ValueError, match="learning_starts.*--episodes 5"):
        peers.check_budget(peers.make_config("sb3-qrdqn", {"learning_starts": 10_000}), 5, 100)
    with pytest.raises(ValueError, match="n_steps \\* num_envs.*--episodes 5"):
        peers.check_budget(peers.make_config("sb3-ppo"), 5, 100)

    bad = tmp_path / "bad.toml"
    bad.write_text("n_step = 64\n")
    out = tmp_path / "run"
    rc = main(["train", "--algo", "sb3-ppo", "--scenario", "convergence", "--episodes", "3", "--out", str(out),
               "--config", str(bad), "--no-progress"])
    assert rc == 2 and "n_step" in capsys.readouterr().err and not out.exists()
    rc = main(["train", "--algo", "sb3-ppo", "--scenario", "convergence", "--episodes", "3", "--out", str(out),
               "--no-progress"])                  # SB3's default rollout (2048 x 8 frames) cannot fit 3 episodes
    assert rc == 2 and "n_steps * num_envs" in capsys.readouterr().err and not out.exists()


def test_shipped_configs_are_the_defaults():
    for algo in peers.PEER_ALGOS:
        assert peers.make_config(algo, ROOT / "configs" / "algos" / f"{algo}.toml") == peers.make_config(algo)


def test_missing_extra_and_corrupted_zip(trained, monkeypatch):
    out = trained["sb3-qrdqn"][0]
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)
    with pytest.raises(ValueError, match=r"install uavnav\[peers\]"):
        agents.load(out)
    monkeypatch.undo()
    z = out / "model" / "model.zip"
    data = z.read_bytes()
    try:
        z.write_bytes(data[:-10] + b"0123456789")
        with pytest.raises(ValueError, match="corrupted"):
            agents.load(out)
    finally:
        z.write_bytes(data)
    with pytest.raises(ValueError, match="holds a 'sb3-qrdqn' model, not 'sb3-ppo'"):
        agents.load(out, algo="sb3-ppo")
    assert peers.load(out, scenario="convergence").obs_dim == 18
    from uavnav.sim.scenarios import Scenario, make_scenario

    if "num_sectors" in Scenario.__dataclass_fields__:       # a scenario of another observation width
        with pytest.raises(ValueError, match="num_sectors=16"):
            peers.load(out, scenario=make_scenario("convergence", num_sectors=8))
    pol = peers.load(out)
    with pytest.raises(ValueError, match="18 numbers"):
        pol.act(np.zeros((2, 10), dtype=np.float32), pol.initial_state(2))


def _fly(pol, onnx_pol, scenario_file, envs: int = 3, frames: int = 60):
    """The peer flying ``envs`` validation envs for ``frames`` frames and the ONNX policy fed the same
    observations, each with its own state: (frames compared, the largest head difference, actions that differ
    where the peer's two most probable actions are more than 1e-6 apart)."""
    import gymnasium as gym

    from uavnav.deploy.peer_export import heads, peer_head
    from uavnav.envs import ENV_ID

    key = heads(pol)[1]
    env = gym.make_vec(ENV_ID, num_envs=envs, vectorization_mode="vector_entry_point", scenario=scenario_file,
                       mode="validation")
    obs, _ = env.reset(seed=[7, 8, 9][:envs])
    st_p, st_o = pol.initial_state(envs), onnx_pol.initial_state(envs)
    worst, differ = 0.0, 0
    for _ in range(frames):
        ref = peer_head(pol, obs, st_p)
        a_p, st_p = pol.act(obs, st_p)
        a_o, st_o = onnx_pol.act(obs, st_o)
        worst = max(worst, float(np.abs(ref["head"] - onnx_pol.last[key]).max()))
        differ += int(((a_p != a_o) & (ref["margin"] > 1e-6)).sum())
        obs, _, term, trunc, _ = env.step(a_p)
        done = np.asarray(term) | np.asarray(trunc)
        st_p, st_o = pol.reset_state(st_p, done), onnx_pol.reset_state(st_o, done)
    env.close()
    return frames * envs, worst, differ


@pytest.mark.parametrize("algo", peers.PEER_ALGOS)
def test_export_flies_like_the_peer(algo, trained, scenario_file, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    from uavnav.deploy import FORMAT
    from uavnav.deploy.policy import OnnxPolicy

    out = trained[algo][0]
    f = tmp_path / "peer.onnx"
    assert main(["export", "--model", str(out), "--out", str(f), "--json"]) == 0
    summary = _last_json(capsys)
    head = "q" if algo == "sb3-qrdqn" else "logits"
    assert summary["algorithm"] == algo and summary["outputs"][:2] == ["action", head]
    assert summary["check"][f"max_abs_{head}_diff"] <= 1e-4
    onnx_pol = OnnxPolicy(f)
    assert onnx_pol.algo == algo and onnx_pol.metadata["format"] == FORMAT and onnx_pol.width == 18
    want = ["frames", "fresh"] + (["lstm_h", "lstm_c"] if algo == "sb3-recurrent-ppo" else [])
    assert onnx_pol.state_names == want
    pol = agents.load(out)
    n, worst, differ = _fly(pol, onnx_pol, scenario_file)
    assert n == 180 and worst <= 1e-4 and differ == 0, (worst, differ)
    # the runner flies the file as it flies the peer: the same episodes, frame for frame
    eps = run_episodes(pol, scenario_file, mode="validation", episodes=3, seed=0, num_envs=2)
    assert run_episodes(OnnxPolicy(f), scenario_file, mode="validation", episodes=3, seed=0, num_envs=2) == eps
    # fresh = True alone starts an episode (a caller need not zero the state): stale frames and LSTM state are
    # dropped in the graph, as the peer drops them, so both act as from the initial state
    from uavnav.deploy.peer_export import graph_state, peer_head

    rng = np.random.default_rng(3)
    stale = {k: (v if k == "fresh" else rng.random(v.shape, dtype=np.float32)) for k, v in pol.initial_state(4).items()}
    obs = rng.random((4, 18), dtype=np.float32)
    ref = peer_head(pol, obs, pol.initial_state(4))["head"]
    np.testing.assert_array_equal(peer_head(pol, obs, stale)["head"], ref)
    a_o, nxt = onnx_pol.act(obs, {k: np.array(v) for k, v in graph_state(pol, stale).items()})
    assert np.abs(onnx_pol.last[head] - ref).max() <= 1e-4 and a_o.tolist() == pol.act(obs, stale)[0].tolist()
    assert not nxt["fresh"].any() and not nxt["frames"][:, :-1].any()
    # a single observation, as a flight stack passes it: an int, the same as the batch's first
    a1, _ = pol.act(np.full(18, 0.5, dtype=np.float32), pol.initial_state(1))
    ab, _ = pol.act(np.full((2, 18), 0.5, dtype=np.float32), pol.initial_state(2))
    assert isinstance(a1, int) and a1 == int(ab[0])


def test_bench_act_times_a_peer_beside_its_export(trained):
    pytest.importorskip("onnxruntime")
    from uavnav.deploy.bench import bench_act

    res = bench_act(trained["sb3-recurrent-ppo"][0], steps=40, batch=4, batch_steps=2, rounds=2, warmup=5)
    assert res["algo"] == "sb3-recurrent-ppo" and res["torch_us_p50"] > 0 and res["onnx_us_p50"] > 0
    assert res["ratio"] == round(res["onnx_us_p50"] / res["torch_us_p50"], 3) and len(res["round_ratios"]) == 2
