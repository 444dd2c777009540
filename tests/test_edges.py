"""The edges a new user hits (issue 10): each is one clear line and an exit code, and no earlier result is lost."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavnav.agents import config as C
from uavnav.cli import build_parser, main
from uavnav.sim.scenarios import PRESETS, make_scenario, placement_fraction
from uavnav.sim.world import World

ROOT = Path(__file__).resolve().parents[1]
TD = {"avoid_critic": "td", "tracker_input": False, "tracker_veto": False, "fusion": "packed"}
"""Layered-RQN with the Avoid Network's TD updates (the paper's machinery, where the avoid_* update options act)."""
TINY = {"hidden": [16], "learning_starts": 50, "batch_size": 8, "buffer_size": 500, "frame_stack": 1}
"""A DQN that trains in a second."""


def _tiny_toml(tmp_path: Path) -> str:
    p = tmp_path / "tiny.toml"
    if not p.exists():
        p.write_text(C.to_toml("dqn", C.from_mapping("dqn", TINY)))
    return str(p)


def _train_argv(tmp_path: Path, out: Path, episodes: int = 3, *extra: str) -> list[str]:
    return ["train", "--algo", "dqn", "--scenario", "convergence", "--episodes", str(episodes), "--seed", "1",
            "--num-envs", "2", "--out", str(out), "--config", _tiny_toml(tmp_path), "--no-progress", *extra]


def _one_line_error(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("uavnav: error: ") and "Traceback" not in err
    return lines[0]


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------------------------- demo
def test_demo_with_a_model_given_that_does_not_exist_is_an_error(tmp_path, capsys):
    assert main(["demo", "--model", str(tmp_path / "missing"), "--episodes", "1",
                 "--out", str(tmp_path / "d.gif")]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "--model" in line and "missing" in line and "does not exist" in line
    assert not (tmp_path / "d.gif").exists()


# -------------------------------------------------------------------------------------------- pipe
def test_a_broken_pipe_exits_quietly():
    r, w = os.pipe()
    os.close(r)                                   # the reader (`| head`) has already gone
    try:
        p = subprocess.run([sys.executable, "-m", "uavnav.cli", "evaluate", "--policy", "greedy", "--scenario",
                            "convergence", "--episodes", "1", "--seed", "0"], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    finally:
        os.close(w)
    assert p.returncode == 1 and "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr


# ------------------------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("base, overrides, field", [
    ("mixed", {"size": 1e12}, "max_distance=1e+09 is shorter than the shortest corner-to-corner distance"),
    ("convergence", {"size": 1e12}, "min_distance=250 and max_distance=400 leave almost no room"),
    ("mixed", {"obstacle_radius": 1e6}, "obstacle_radius=1000000.0 leaves no room"),
    ("mixed", {"uav_radius": 1e6}, "uav_radius=1000000.0 leaves no room"),
    ("convergence", {"size": 1e16, "min_distance": 0.0, "max_distance": 1e17}, "size=1e+16 is too large"),
    ("convergence", {"min_distance": 600.0, "max_distance": 600.1}, "leave almost no room"),
])
def test_impossible_worlds_are_errors_naming_the_field(base, overrides, field):
    with pytest.raises(ValueError, match="must be|allowed|needs|leave|shorter|too large") as e:
        make_scenario(base, **overrides)
    assert field in str(e.value)


def test_the_shipped_scenarios_still_fit_and_the_placement_fraction_is_the_worlds():
    for name in PRESETS:
        assert placement_fraction(make_scenario(name)) > 0.3
    for f in sorted((ROOT / "configs" / "scenarios").glob("*.toml")):
        make_scenario(str(f))
    # a tight range just above the floor: the check's fraction matches the world's draw, and it places
    sc = make_scenario("convergence", min_distance=300.0, max_distance=301.0)
    rng = np.random.default_rng(0)
    a, b = rng.uniform(sc.margin, sc.size - sc.margin, (2, 400_000, 2))
    drawn = np.mean(np.abs(np.hypot(*(b - a).T) - 300.5) <= 0.5)
    assert placement_fraction(sc) == pytest.approx(drawn, rel=0.05)
    w = World(sc, 4)
    for i in range(4):
        w.seed(i, i)
    w.reset(range(4))
    d = np.hypot(*(w.target_pos_n2 - w.uav_pos_n2).T)
    assert np.all((d >= 300.0) & (d <= 301.0))
    # the largest radii the checks allow still make a world
    World(make_scenario("convergence", obstacle_radius=249.0, uav_radius=20.0), 1).reset([0])


# ---------------------------------------------------------------------------------------- TOML files
def test_a_binary_toml_file_and_a_directory_are_errors_naming_the_file(tmp_path, capsys):
    binary = tmp_path / "blob.toml"
    binary.write_bytes(b"\xff\xfe\x00\x81 = 1\n")
    for argv, what in ([["--scenario", str(binary)], "scenario file"],
                       [["--scenario", "convergence", "--config", str(binary)], "config file"]):
        assert main(["train", "--algo", "dqn", *argv, "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
        line = _one_line_error(capsys.readouterr().err)
        assert f"{what} {str(binary)!r} is not valid TOML: not UTF-8" in line
    assert main(["train", "--algo", "dqn", "--scenario", "convergence", "--config", str(tmp_path), "--episodes",
                 "1", "--out", str(tmp_path / "o")]) == 2
    assert f"config file {str(tmp_path)!r} is a directory, not a file" in capsys.readouterr().err
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(ValueError, match="scenario file .*dir.toml' is a directory, not a file"):
        make_scenario(str(tmp_path / "dir.toml"))
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------ CLI help
def _subparser(*names: str):
    import argparse

    p = build_parser()
    for name in names:
        action = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        p = action.choices[name]
    return p


def test_help_texts_are_plain_and_every_command_has_a_description():
    text = _subparser("evaluate").format_help()
    assert "``" not in text and ":func:" not in text and "--obstacles overrides num_obstacles" in text
    for names in (("render",), ("demo",), ("bench", "env"), ("train",), ("evaluate",), ("reproduce",)):
        assert _subparser(*names).description, names
    for names in (("bench", "train"), ("train",)):
        assert "`" not in _subparser(*names).format_help()


def test_bench_env_without_json_prints_a_summary_only(capsys):
    assert main(["bench", "env", "--num-envs", "2", "--steps", "2"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "env-steps/s" in out[0] and not out[0].startswith("{")


# ------------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("values, both", [
    (dict(TD, avoid_unroll=4, avoid_prioritized=True),
     ("avoid_prioritized", "avoid_unroll")),
    (dict(TD, avoid_unroll=4, avoid_n_step=3),
     ("avoid_n_step", "avoid_unroll")),
    ({"avoid_sequences": 32}, ("avoid_sequences", "avoid_unroll")),
    ({"avoid_bootstrap_at_target": False}, ("avoid_bootstrap_at_target", "avoid_continuing")),
    ({"batch_size": 64, "buffer_size": 32}, ("batch_size", "buffer_size")),
])
def test_layered_rqn_options_that_would_do_nothing_are_errors_naming_both(values, both):
    with pytest.raises(ValueError) as e:
        C.from_mapping("layered-rqn", values)
    assert all(k in str(e.value) for k in both), str(e.value)


def test_the_shipped_configs_and_models_still_validate():
    for f in sorted((ROOT / "configs" / "algos").glob("*.toml")):
        algo = f.stem.removesuffix("-paper")
        if algo in C.CONFIG_CLASSES:
            C.load_toml(algo, f)
    for algo in C.CONFIG_CLASSES:
        C.config_class(algo)()
    C.from_mapping("layered-rqn", {"avoid_unroll": 4, "avoid_sequences": 8})    # the sequences of an unroll
    C.from_mapping("layered-rqn", dict(TD, avoid_continuing=False, avoid_bootstrap_at_target=False))
    C.from_mapping("layered-rqn", dict(TD, avoid_prioritized=True, avoid_n_step=3))     # without an unroll
    for meta in sorted((ROOT / "models").glob("*/config.json")):
        d = json.loads(meta.read_text())
        C.saved_config(d["algo"], d["config"])
