"""Periodic evaluations during training: when they run, what evals.csv holds, that they do not disturb training."""

import csv

import numpy as np

from uavnav.agents import train
from uavnav.cli import main

SMALL = {"hidden": [16], "frame_stack": 1, "learning_starts": 32, "batch_size": 8}


def test_evaluate_runs_every_k_episodes_and_at_the_end_without_changing_training(tmp_path):
    calls = []

    def evaluate(agent):
        calls.append(agent.episodes)
        return {"success_rate": 0.5}

    a = train.run(algo="dqn", scenario="convergence", episodes=24, seed=1, config=SMALL, num_envs=4,
                  out=tmp_path / "a", evaluate=evaluate, eval_every=8, progress=False)
    b = train.run(algo="dqn", scenario="convergence", episodes=24, seed=1, config=SMALL, num_envs=4,
                  out=tmp_path / "b", progress=False)
    assert len(calls) >= 3 and calls[-1] == 24 and all(x < y for x, y in zip(calls, calls[1:]))
    assert [c // 8 for c in calls[:-1]] == list(range(1, len(calls)))      # once per crossing of a multiple of 8
    rows = list(csv.DictReader(open(tmp_path / "a" / "evals.csv")))
    assert [int(r["episode"]) for r in rows] == calls
    assert all(float(r["train_wall_time"]) <= float(r["wall_time"]) for r in rows)
    # evaluating does not touch the training: same episodes as a run without it
    assert [r["return"] for r in a["rows"]] == [r["return"] for r in b["rows"]]


def test_cli_eval_every_writes_evals_csv(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--algo", "dqn", "--scenario", "convergence", "--episodes", "20", "--seed", "0",
                 "--out", str(out), "--no-progress", "--eval-every", "10", "--eval-episodes", "3",
                 "--num-envs", "4"]) == 0
    rows = list(csv.DictReader(open(out / "evals.csv")))
    assert [int(r["episode"]) for r in rows][-1] == 20
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)
    assert np.all(np.diff([int(r["env_steps"]) for r in rows]) > 0)
