"""Resume is exact for every algorithm with its shipped default config (configs/algos/<algo>.toml) on `mixed`:
train N episodes through the entry point of ``uavnav train`` (``uavnav.api.train``), resume the run to 2N, and
its metrics.csv equals an uninterrupted 2N run's in every column but the clock (and so do the weights).

The shipped configs are used with only sizes shrunk (warm-up and batch, so that gradient steps start within the
first frames; layer widths, to keep the file fast). Each N is one where another env's episode ended in the same
vector step as the N-th: a run to N stops with that episode beyond N, which an uninterrupted run records as
episode N + 1 and a resume must record too (the checkpoint keeps it); and gradient steps were taken before the cut.
"""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from uavnav import api
from uavnav.agents import config as C
from uavnav.agents import make_config

CONFIGS = Path(__file__).resolve().parent.parent / "configs" / "algos"
SHRINK = {"dqn": {"learning_starts": 64, "batch_size": 16, "hidden": (64, 64)},
          "ddqn": {"learning_starts": 64, "batch_size": 16, "hidden": (64, 64)},
          "dpqn": {"learning_starts": 64, "batch_size": 16, "hidden": (64, 64)},
          "drqn": {"learning_starts": 32, "batch_size": 4},
          "layered-rqn": {"learning_starts": 64, "batch_size": 16, "hidden": 32, "packed_hidden": 16}}
"""Config overrides: sizes only (warm-up, batch, layer widths), every other field is the shipped default."""
CASES = {"dqn": (1, 3, 2), "ddqn": (1, 3, 2), "dpqn": (3, 3, 2), "drqn": (9, 16, 5), "layered-rqn": (3, 3, 2)}
"""(seed, num_envs, N) per algorithm: N is an episode whose vector step also ended another env's episode (two envs
truncated at frame 200 of `mixed`, or for drqn two collisions in one step; see the module docstring)."""
CLOCKS = ("wall_time",)


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    keep = [i for i, name in enumerate(lines[0]) if name not in CLOCKS]
    return [lines[0][i] for i in keep], [[line[i] for i in keep] for line in lines[1:]]


def _weights(run_dir: Path) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    return load_file(str(run_dir / "model" / "weights.safetensors"))


@pytest.mark.parametrize("algo", list(SHRINK))
def test_resume_to_2n_equals_an_uninterrupted_2n_run(algo, tmp_path):
    shipped = C.load_toml(algo, CONFIGS / f"{algo}.toml")
    assert C.to_dict(shipped) == C.to_dict(make_config(algo))         # the file is what `uavnav train` defaults to
    cfg = tmp_path / f"{algo}.toml"
    cfg.write_text(C.to_toml(algo, C.merged(shipped, **SHRINK[algo])))
    seed, num_envs, n = CASES[algo]
    kw = dict(seed=seed, config=str(cfg), num_envs=num_envs, progress=False)

    api.train(algo, "mixed", n, tmp_path / "cut", **kw)
    model = tmp_path / "cut" / "model"
    assert json.loads((model / "training.json").read_text())["updates"] > 0, "cut before any gradient step"
    assert json.loads((model / "run.json").read_text())["pending_rows"], \
        f"no episode beyond {n} ended in the step that reached it: choose another N for {algo}"
    resumed = api.train(algo, "mixed", 2 * n, tmp_path / "cut", resume=True, **kw)
    full = api.train(algo, "mixed", 2 * n, tmp_path / "full", **kw)

    assert resumed["episodes"] == full["episodes"] == 2 * n
    head, a = _rows(tmp_path / "full" / "metrics.csv")
    head_b, b = _rows(tmp_path / "cut" / "metrics.csv")
    assert head == head_b and len(a) == len(b) == 2 * n
    for row_a, row_b in zip(a, b):
        assert row_a == row_b, {k: (x, y) for k, x, y in zip(head, row_a, row_b) if x != y}
    wa, wb = _weights(tmp_path / "full"), _weights(tmp_path / "cut")
    assert wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)
