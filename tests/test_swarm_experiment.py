"""`uavnav reproduce swarm` (uavnav.experiments.swarm): the [swarm] table's checks, the jobs planned (sharing only for
the policies that read shared echoes), and a small experiment end to end: its results equal the runner's, its
figure, CSV and RESULTS.md section."""

from __future__ import annotations

import csv
import math

import pytest

from uavnav import api
from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm
from uavnav.experiments import spec
from uavnav.experiments.jobs import plan
from uavnav.planners import PLANNERS, make_planner

SMALL = '''name = "swarm"
title = "Swarm"

[swarm]
episodes = 2
seed = 3
uavs = [1, 2]
share_ranges = ["none", 150.0, "inf"]
policies = {policies}

[[swarm.scenarios]]
name = "fast 40"
scenario = "fast"
overrides = {{obstacle_speed = 40.0}}
{models}
'''


def _write(tmp_path, policies='["greedy", "vo"]', models=""):
    p = tmp_path / "swarm.toml"
    p.write_text(SMALL.format(policies=policies, models=models))
    return p


def test_the_shipped_experiment_plans_every_cell(tmp_path):
    exp = spec.load("swarm")
    _, jobs = plan(exp, tmp_path)
    cells = {(j["setting"], j["method"], j["uavs"], j["share_range"]) for j in jobs}
    assert len(cells) == len(jobs)
    for setting in ("mixed", "fast at 40 m/frame"):
        for method in ("track", "vo", "greedy", "layered-rqn"):
            assert {(setting, method, n, None) for n in (1, 2, 4, 8)} <= cells
            assert not any(c[1] == method and c[3] is not None for c in cells)
        if "track-shared" in PLANNERS:
            assert {(setting, "track-shared", n, r) for n in (2, 4, 8) for r in (None, 200.0, "inf")} <= cells
            assert (setting, "track-shared", 1, "inf") not in cells
    quick = spec.load("swarm", quick=True)
    assert quick.swarm.episodes < exp.swarm.episodes


@pytest.mark.parametrize("change, message", [
    ({"share_ranges": ["far"]}, "share_ranges"),
    ({"share_ranges": [-1.0]}, "share_ranges"),
    ({"policies": ["astar"]}, "unknown planner"),
    ({"uavs": [0]}, "num_uavs"),
    ({"mode": "test"}, "mode"),
    ({"scenarios": [{"name": "x", "scenario": "mixed", "speed": 3}]}, "unknown key"),
    ({"scenarios": [{"name": "x", "scenario": "mixed", "models": {"m": "models/none"}}]}, "not a model directory"),
    ({"color": 1}, "unknown key"),
])
def test_bad_swarm_tables_are_errors_naming_the_field(change, message):
    table = {"episodes": 1, "uavs": [1], "policies": ["greedy"], "scenarios": [{"name": "m", "scenario": "mixed"}],
             **change}
    with pytest.raises(ValueError, match=message):
        spec.parse({"name": "swarm", "swarm": table})


def test_a_small_swarm_experiment_end_to_end(tmp_path):
    exp = _write(tmp_path, models='models = {layered-rqn = "models/layered-rqn-fast"}')
    kw = dict(runs=tmp_path / "runs", out=tmp_path / "out", results=tmp_path / "RESULTS.md", workers=1,
              progress=False)
    s = api.reproduce(str(exp), **kw)
    assert s["jobs"] == 6                                   # greedy, vo, layered-rqn x N = 1, 2
    text = (tmp_path / "RESULTS.md").read_text()
    assert "<!-- BEGIN swarm -->" in text and "<!-- END swarm -->" in text and s["section"] in text
    assert (tmp_path / "out" / "swarm.png").stat().st_size > 10_000
    rows = list(csv.DictReader((tmp_path / "out" / "swarm.csv").open()))
    assert len(rows) == 6
    want = summarize_swarm(run_swarm_episodes(make_planner("vo", "fast"), "fast", 2, episodes=2, seed=3,
                                              obstacle_speed=40.0), 2)
    row = next(r for r in rows if r["method"] == "vo" and r["uavs"] == "2")
    assert math.isclose(float(row["success_rate"]), want["success_rate"])
    assert math.isclose(float(row["uav_collisions_mean"]), want["uav_collisions_mean"])
    assert "| vo | " in s["section"] and "| layered-rqn | " in s["section"]
    assert api.reproduce(str(exp), **kw)["jobs_reused"] == 6
