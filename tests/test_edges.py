"""The edges a new user hits: each is one clear line and an exit code, and no earlier result is lost."""

from __future__ import annotations

import csv
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavnav.agents import config as C
from uavnav.agents import train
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


# ------------------------------------------------------------------------------------- I/O failures
def test_a_full_disk_at_the_first_checkpoint_is_one_line_and_a_retry_works(tmp_path, capsys, monkeypatch):
    import safetensors.numpy
    from safetensors import SafetensorError

    def full(*a, **k):
        raise SafetensorError("Error while serializing: I/O error: No space left on device (os error 28)")

    monkeypatch.setattr(safetensors.numpy, "save_file", full)
    out = tmp_path / "run"
    assert main(_train_argv(tmp_path, out)) == 1
    line = _one_line_error(capsys.readouterr().err)
    assert "No space left on device" in line and "weights.safetensors" in line and str(out) in line
    assert not out.exists()                   # the failed start left nothing that blocks a retry
    monkeypatch.undo()
    assert main(_train_argv(tmp_path, out)) == 0
    assert len(_csv_rows(out / "metrics.csv")) == 3 and (out / "model" / "meta.json").is_file()


def test_a_failed_start_in_an_existing_empty_folder_keeps_the_folder_empty(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()

    def denied(out_dir, *a, **k):         # metrics.csv and config.toml are written by then
        raise PermissionError(errno.EACCES, "Permission denied", str(out_dir / "model"))

    monkeypatch.setattr(train, "_save_run", denied)
    assert main(_train_argv(tmp_path, out)) == 1
    line = _one_line_error(capsys.readouterr().err)
    assert line == f"uavnav: error: {out / 'model'}: Permission denied"
    assert out.is_dir() and list(out.iterdir()) == []


def test_a_failure_after_a_checkpoint_keeps_the_run_resumable(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert main(_train_argv(tmp_path, out)) == 0
    before = _csv_rows(out / "metrics.csv")
    real = train._save_run

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(out / "model"))

    monkeypatch.setattr(train, "_save_run", full)
    assert main(_train_argv(tmp_path, out, 6, "--resume")) == 1
    assert "No space left on device" in _one_line_error(capsys.readouterr().err)
    assert (out / "model" / "meta.json").is_file()            # the earlier checkpoint is still there
    monkeypatch.setattr(train, "_save_run", real)
    assert main(_train_argv(tmp_path, out, 6, "--resume")) == 0
    rows = _csv_rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4, 5, 6] and rows[:3] == before


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_training_into_a_read_only_folder_is_one_line(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(_train_argv(tmp_path, ro / "run")) == 1
        line = _one_line_error(capsys.readouterr().err)
        assert str(ro / "run") in line and "Permission denied" in line
        assert main(_train_argv(tmp_path, ro)) == 1
        assert str(ro) in _one_line_error(capsys.readouterr().err)
    finally:
        ro.chmod(0o755)


def test_a_second_training_into_one_folder_fails_at_once(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from uavnav.agents.train import RunLock\n"
                               f"with RunLock({str(out)!r}):\n    print('locked', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main(_train_argv(tmp_path, out)) == 2
        line = _one_line_error(capsys.readouterr().err)
        assert str(out) in line and "in use by another training" in line and f"pid {holder.pid}" in line
        assert [p.name for p in out.iterdir()] == [train.LOCK_NAME]     # nothing of the other run touched
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    assert list(out.iterdir()) == []            # the holder removed its lock file
    assert main(_train_argv(tmp_path, out)) == 0
    assert not (out / train.LOCK_NAME).exists()


def test_a_stale_lock_file_of_a_killed_run_does_not_block(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / train.LOCK_NAME).write_text("999999\n")     # what a SIGKILLed run leaves: the file, not the lock
    assert main(_train_argv(tmp_path, out)) == 0
    assert not (out / train.LOCK_NAME).exists() and len(_csv_rows(out / "metrics.csv")) == 3


def test_the_folder_of_a_run_killed_before_its_first_episode_is_reused(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()       # what SIGKILL leaves: config.toml, a header-only metrics.csv, the lock file, a temp model
    (out / "config.toml").write_text("algo = 'dqn'\n")
    (out / "metrics.csv").write_text(",".join(train.BASE_COLUMNS) + ",wall_time\n")
    (out / train.LOCK_NAME).write_text("999999\n")
    (out / ".model.tmp-999999").mkdir()
    assert main(_train_argv(tmp_path, out)) == 0
    assert "reusing" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "metrics.csv", "model"]
    # a killed run's finished episodes are kept: its folder is refused, not reused
    (out / "model").rename(tmp_path / "elsewhere")
    assert main(_train_argv(tmp_path, out)) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "holds a run that ended without a checkpoint (3 episodes in metrics.csv)" in line
    assert len(_csv_rows(out / "metrics.csv")) == 3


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


# --------------------------------------------------------------------------------------------- resume
def test_resume_summary_counts_the_whole_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_argv(tmp_path, out, 3)) == 0
    capsys.readouterr()
    assert main(_train_argv(tmp_path, out, 6, "--resume", "--json")) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = _csv_rows(out / "metrics.csv")
    assert len(rows) == 6
    assert summary["return_last_100"] == pytest.approx(np.mean([float(r["return"]) for r in rows]))
    assert summary["success_last_100"] == pytest.approx(np.mean([int(r["success"]) for r in rows]))


@pytest.mark.parametrize("damage", ["missing", "short"])
def test_resume_refuses_a_missing_or_short_metrics_csv(damage, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_argv(tmp_path, out, 3)) == 0
    path = out / "metrics.csv"
    if damage == "missing":
        path.unlink()
    else:
        path.write_text("".join(path.read_text().splitlines(keepends=True)[:-1]))    # drop episode 3
    snap = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(_train_argv(tmp_path, out, 6, "--resume")) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert str(path) in line and "3 episodes" in line
    assert ("missing" in line) if damage == "missing" else ("has 2 episode rows" in line)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == snap      # nothing changed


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
    # the largest radii the checks allow still make a world, on every seed: where a start or target drawn first
    # leaves the obstacles' 2 m square no room (within the spawn clearances), the world draws another pair
    sc = make_scenario("convergence", obstacle_radius=249.0, uav_radius=20.0)
    w, redrawn = World(sc, 1), 0
    for seed in range(100):
        rng = np.random.default_rng(seed)
        start, target = w._draw_start_target(rng)
        redrawn += w._draw_obstacles(rng, start, target) is None
        w.seed(0, seed)
        w.reset([0])
        c = w.obs_pos_nm2[0]
        assert np.all(np.hypot(*(c - w.uav_pos_n2[0]).T) >= sc.spawn_clear_start)
        assert np.all(np.hypot(*(c - w.target_pos_n2[0]).T) >= sc.spawn_clear_target)
        assert np.all((c >= 249.0) & (c <= 251.0))
    assert redrawn > 0          # some of these seeds did need a second pair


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


# ------------------------------------------------------------------------------------------ budget
@pytest.mark.parametrize("values, match", [
    ({"learning_starts": 600, "buffer_size": 500}, "'learning_starts' \\(600\\) is beyond buffer_size \\(500\\)"),
    ({"learning_starts": 450, "buffer_size": 1000}, "'learning_starts' \\(450\\) is beyond the most frames "
                                                    "--episodes 2 can take with 2 envs of at most 100 frames"),
])
def test_a_run_that_could_never_learn_is_refused_before_anything_is_written(values, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        train.run(algo="dqn", scenario="convergence", episodes=2, num_envs=2, out=tmp_path / "run",
                  config=dict(TINY, **values))
    assert not (tmp_path / "run").exists()
