"""`uavnav train` and `uavnav bench train` from the command line."""

import csv
import json

import pytest

from uavnav import agents
from uavnav.agents import config as C
from uavnav.agents.train import BASE_COLUMNS
from uavnav.cli import main

TINY = {"dqn": {"hidden": [16], "learning_starts": 50, "batch_size": 8, "buffer_size": 500},
        "layered-rqn": {"hidden": 8, "packed_hidden": 8, "learning_starts": 50, "batch_size": 8, "buffer_size": 500}}


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _cfg(tmp_path, algo, **changes):
    p = tmp_path / f"{algo}.toml"
    p.write_text(C.to_toml(algo, C.from_mapping(algo, dict(TINY[algo], **changes))))
    return str(p)


@pytest.mark.parametrize("algo", ["dqn", "layered-rqn"])
def test_train_writes_metrics_config_and_model(algo, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train", "--algo", algo, "--scenario", "convergence", "--episodes", "6", "--seed", "3", "--out",
               str(out), "--config", _cfg(tmp_path, algo), "--num-envs", "2", "--checkpoint-every", "2",
               "--tensorboard", "--no-progress", "--json"])
    assert rc == 0
    d = _last_json(capsys)
    assert d["episodes"] == 6 and d["algo"] == algo and d["out"] == str(out)
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    cols = list(rows[0])
    assert cols[: len(BASE_COLUMNS)] == list(BASE_COLUMNS) and cols[-1] == "wall_time"
    if algo == "layered-rqn":
        assert {"chose_avoid", "chose_acquire"} <= set(cols) and rows[0]["reward_packed"] != ""
        for r in rows:
            assert abs(float(r["chose_avoid"]) + float(r["chose_acquire"]) - 1) < 1e-9
    for r in rows:
        assert int(r["success"]) == (int(r["reached"]) and int(r["collisions"]) == 0)
        assert abs(float(r["return"]) - float(r["reward_avoid"]) - float(r["reward_acquire"])) < 1e-6
    # config.toml is the full config and can be fed back with --config
    assert C.load_toml(algo, out / "config.toml") == C.from_mapping(algo, TINY[algo])
    assert (out / "tb").is_dir() and any((out / "tb").iterdir())
    a = agents.load(out)                                          # a run dir loads too
    assert a.metadata["episodes"] == 6 and a.metadata["seed"] == 3


@pytest.mark.parametrize("change, match", [
    ({"--algo": "ppo"}, "unknown algorithm 'ppo'"),
    ({"--scenario": "moon"}, "scenario='moon' is not allowed"),
    ({"--config": "BAD"}, "unknown config key(s) for dqn: bogus"),
    ({"--config": "MISSING"}, "does not exist"),
    ({"--resume": None}, "nothing to resume"),
    ({"--algo": "sb3-ppo", "--learner": "process"}, "'sb3-ppo' is a peer"),
])
def test_bad_input_is_a_clear_error_and_writes_nothing(change, match, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("bogus = 1\n")
    files = {"BAD": str(bad), "MISSING": str(tmp_path / "none.toml")}
    args = {"--algo": "dqn", "--scenario": "convergence", "--episodes": "2", "--out": str(tmp_path / "out")}
    args.update({k: files.get(v, v) for k, v in change.items()})
    argv = [x for k, v in args.items() for x in ([k] if v is None else [k, v])]
    assert main(["train", *argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "uavnav: error:" in err and match in err
    assert not (tmp_path / "out").exists()


def test_an_unknown_learner_is_refused_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--algo", "dqn", "--scenario", "convergence", "--episodes", "2", "--out", str(tmp_path / "o"),
              "--learner", "gpu"])
    assert e.value.code == 2 and "argument --learner: invalid choice: 'gpu'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_existing_run_dir_is_refused_without_resume(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc = main(["train", "--algo", "dqn", "--scenario", "convergence", "--episodes", "2", "--out", str(out),
               "--no-progress"])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_bench_train_json(capsys):
    assert main(["bench", "train", "--algo", "dqn", "--steps", "400", "--num-envs", "4", "--json"]) == 0
    d = _last_json(capsys)
    assert d["ours_steps_per_s"] > 0 and d["sb3_steps_per_s"] is None and d["ratio"] is None
    assert d["learner"] in ("inline", "process")                      # what auto resolved to
    assert main(["bench", "train", "--algo", "dqn", "--steps", "400", "--num-envs", "4", "--learner", "inline",
                 "--json"]) == 0
    assert _last_json(capsys)["learner"] == "inline"
    pytest.importorskip("stable_baselines3")
    assert main(["bench", "train", "--algo", "dqn", "--steps", "300", "--num-envs", "4", "--vs-sb3", "--json"]) == 0
    d = _last_json(capsys)
    assert d["sb3_steps_per_s"] > 0 and d["ratio"] == pytest.approx(d["ours_steps_per_s"] / d["sb3_steps_per_s"],
                                                                     rel=0.01)
    assert main(["bench", "train", "--algo", "layered-rqn", "--steps", "200", "--num-envs", "4", "--vs-sb3",
                 "--json"]) == 0
    d = _last_json(capsys)
    assert d["algo"] == "layered-rqn" and d["sb3"]["learning_rate"] == 1e-3
