"""Pictures and the platform commands (bench env, render)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import uavnav  # noqa: F401
from uavnav.cli import main
from uavnav.sim.render import speed_colour


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_rgb_frame_shows_speed_classes_and_covering():
    env = gym.make("uavnav/Airspace-v0", scenario="mixed", mode="validation", render_mode="rgb_array")
    env.reset(seed=2)
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    for speed in (5, 15, 25):
        assert (frame == np.array(speed_colour(speed), dtype=np.uint8)).all(-1).any(), speed
    green = (frame == np.array([20, 160, 60], dtype=np.uint8)).all(-1).sum()
    assert green > 20                      # the visible target
    w = env.unwrapped.world
    w.frame_n[0] = 100                     # GPS lost: drawn as a grey ring instead
    covered = env.render()
    assert (covered == np.array([20, 160, 60], dtype=np.uint8)).all(-1).sum() == 0
    assert (covered == np.array([150, 150, 150], dtype=np.uint8)).all(-1).any()


def test_speed_colours_order():
    assert speed_colour(25) == (220, 40, 40) and speed_colour(15) != speed_colour(5)


def test_vector_env_renders_each_env():
    venv = gym.make_vec("uavnav/Airspace-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.array([0, 1]))
    frames = venv.render()
    assert len(frames) == 2 and frames[0].shape == (500, 500, 3) and not np.array_equal(frames[0], frames[1])


def test_bench_env_prints_the_contract_keys(capsys):
    assert main(["bench", "env", "--num-envs", "8", "--steps", "5", "--json"]) == 0
    out = _last_json(capsys)
    for k in ("batched_steps_per_s", "sync_vector_steps_per_s", "ratio", "num_envs"):
        assert k in out
    assert out["num_envs"] == 8 and out["ratio"] == pytest.approx(
        out["batched_steps_per_s"] / out["sync_vector_steps_per_s"], rel=0.02)


def test_bench_eval_times_the_episodes_evaluate_flies(capsys):
    from uavnav.eval.evaluation import evaluate

    assert main(["bench", "eval", "--policy", "track", "--episodes", "6", "--seed", "3", "--json"]) == 0
    out = _last_json(capsys)
    summary, eps = evaluate(None, "track", "mixed", mode="validation", episodes=6, seed=3)
    assert out["episodes"] == 6 and out["frames"] == sum(e["frames"] for e in eps)
    assert out["success_rate"] == summary["success_rate"] and out["policy"] == "track"
    assert out["frames_per_s"] == pytest.approx(out["frames"] / out["wall_s"], rel=0.02)
    assert out["episodes_per_s"] == pytest.approx(6 / out["wall_s"], rel=0.02)
    with pytest.raises(SystemExit):
        main(["bench", "eval", "--policy", "track", "--episodes", "0"])


def test_render_command_writes_an_animation(tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["render", "--scenario", "fast", "--policy", "greedy", "--seed", "0", "--out", str(out),
                 "--json"]) == 0
    m = _last_json(capsys)
    import imageio.v2 as imageio

    frames = imageio.mimread(out)
    assert len(frames) == m["frames"] + 1 and frames[0].shape[:2] == (500, 500)
    assert {"collisions", "path_length", "mutations", "reached", "success", "frames"} <= set(m)


@pytest.mark.parametrize("argv", [["render", "--scenario", "nope"], ["bench", "env", "--scenario", "nope",
                                                                      "--num-envs", "2", "--steps", "1"]])
def test_bad_scenario_on_the_command_line(argv, capsys):
    assert main(argv) == 2
    assert "scenario" in capsys.readouterr().err


def test_bad_flag_values_are_rejected():
    with pytest.raises(SystemExit):
        main(["bench", "env", "--num-envs", "0"])


def test_human_mode_opens_a_window_and_closes_it():
    env = gym.make("uavnav/Airspace-v0", scenario="fast", render_mode="human")   # SDL dummy driver in tests
    env.reset(seed=0)
    env.step(0)
    win = env.unwrapped._window
    assert win is not None and win.screen.get_size() == (500, 500)
    env.close()
    assert env.unwrapped._window is None
