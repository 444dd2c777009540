"""A checkpoint's replay in chunks (uavnav.agents.checkpoint): it loads back exactly; a save rewrites only the chunks
that changed since the last one (the rest are hard links to the previous files); a corrupted chunk is refused."""

import os

import numpy as np
import pytest

from uavnav import agents
from uavnav.agents import checkpoint as ckpt

CFG = {"hidden": [16, 16], "learning_starts": 16, "batch_size": 8, "buffer_size": 3 * ckpt.CHUNK_ROWS + 100}


def _filled(n: int, seed: int = 0):
    agent = agents.make_agent("dqn", "convergence", CFG, seed=0)
    rng = np.random.default_rng(seed)
    d = agent.in_dim
    agent.replay.add({"x": rng.random((n, d), dtype=np.float32), "a": rng.integers(0, 16, n),
                      "r": rng.random(n, dtype=np.float32), "x2": rng.random((n, d), dtype=np.float32),
                      "done": np.zeros(n, np.float32)})
    return agent


def _inodes(d):
    return {f.name: os.stat(f).st_ino for f in d.iterdir() if f.name.startswith("replay-")}


def test_the_replay_loads_back_exactly_and_unchanged_chunks_are_not_written_again(tmp_path):
    n = 2 * ckpt.CHUNK_ROWS + 50
    agent = _filled(n)
    model = tmp_path / "model"
    agent.save(model)
    first = _inodes(model)
    assert sorted(first) == ["replay-000.safetensors", "replay-001.safetensors", "replay-002.safetensors"]
    agent.replay.data["x"][ckpt.CHUNK_ROWS + 3] += 1.0          # a row of the second chunk changes
    agent.save(model)
    second = _inodes(model)
    assert second["replay-000.safetensors"] == first["replay-000.safetensors"]      # linked, not written
    assert second["replay-002.safetensors"] == first["replay-002.safetensors"]
    assert second["replay-001.safetensors"] != first["replay-001.safetensors"]      # written
    _, _, files = ckpt.read_model_dir(model, ("replay.safetensors",))
    back = files["replay.safetensors"]
    for k, v in agent.replay.data.items():
        np.testing.assert_array_equal(back[f"replay.{k}"], v[:n])
    other = agents.make_agent("dqn", "convergence", CFG, seed=0)
    _, _, files = ckpt.read_model_dir(model, ("training.json", "replay.safetensors"))
    other.load_replay_state(files["replay.safetensors"], files["training.json"]["replay"])
    assert all(np.array_equal(other.replay.data[k][:n], agent.replay.data[k][:n]) for k in agent.replay.data)


def test_a_corrupted_or_missing_chunk_is_refused_naming_the_file(tmp_path):
    agent = _filled(ckpt.CHUNK_ROWS + 10)
    model = tmp_path / "model"
    agent.save(model)
    chunk = model / "replay-001.safetensors"
    raw = bytearray(chunk.read_bytes())
    raw[-1] ^= 0xFF
    chunk.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="replay-001.safetensors' is corrupted"):
        ckpt.read_model_dir(model, ("replay.safetensors",))
    chunk.unlink()
    with pytest.raises(ValueError, match="replay-001.safetensors' is missing"):
        ckpt.read_model_dir(model, ("replay.safetensors",))


def test_an_empty_or_small_replay_is_one_file():
    head, parts = ckpt.split_replay({"replay.x": np.zeros((0, 3)), "replay.a": np.zeros(0)})
    assert parts == [] and set(head) == {"replay.x", "replay.a"}
    head, parts = ckpt.split_replay({"replay.x": np.zeros((5, 3)), "replay.a": np.zeros(5), "stage.x": np.ones((2, 3))})
    assert set(head) == {"replay.a", "stage.x"} and len(parts) == 1 and parts[0]["replay.x"].shape == (5, 3)
