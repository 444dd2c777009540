"""The multi-UAV command line: `uavnav evaluate --uavs N [--share-range R]` (DESIGN.md's keys, per UAV-episode, the
flag errors), the per-UAV CSV and `uavnav render --uavs N` (every UAV in its own colour)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from uavnav.cli import main
from uavnav.eval.swarm import run_swarm_episodes, summarize_swarm
from uavnav.planners import PLANNERS, make_planner
from uavnav.sim.render import SWARM_COLOURS, draw_swarm, to_array
from uavnav.swarm.world import SwarmWorld

BASE = ["evaluate", "--policy", "greedy", "--scenario", "fast", "--speed", "40", "--episodes", "3", "--seed", "1"]
KEYS = ("episodes", "success_rate", "collisions_total", "collisions_mean", "mutations_mean", "path_length_mean",
        "timeouts", "uavs", "uav_collisions_total", "uav_collisions_mean")


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.parametrize("share, label", [([], None), (["--share-range", "inf"], "inf"),
                                          (["--share-range", "150"], 150.0)])
def test_evaluate_uavs_prints_the_contract_keys_per_uav_episode(capsys, share, label):
    assert main([*BASE, "--uavs", "4", *share, "--json"]) == 0
    s = _last_json(capsys)
    assert all(k in s for k in KEYS) and s["uavs"] == 4 and s["episodes"] == 12 and s["share_range"] == label
    want = summarize_swarm(run_swarm_episodes(make_planner("greedy", "fast"), "fast", 4, episodes=3, seed=1,
                                              obstacle_speed=40), 4)
    assert {k: s[k] for k in KEYS if k != "uavs"} == {k: want[k] for k in KEYS if k != "uavs"}


@pytest.mark.parametrize("args, flag", [
    (["--share-range", "100"], "--share-range needs --uavs"),
    (["--uavs", "2", "--share-range", "-1"], "argument --share-range"),
    (["--uavs", "2", "--share-range", "far"], "argument --share-range"),
    (["--uavs", "2", "--share-range", "nan"], "argument --share-range"),
    (["--uavs", "0"], "argument --uavs"),
    (["--uavs", "2", "--fuse-echoes"], "--fuse-echoes needs --uavs N and --share-range"),
    (["--uavs", "2", "--share-range", "inf", "--fuse-echoes"], "--fuse-echoes needs a model with the track front"),
])
def test_bad_swarm_flags_are_errors_naming_the_flag(capsys, args, flag):
    try:
        rc = main([*BASE, *args, "--json"])
    except SystemExit as e:                       # argparse's own errors
        rc = e.code
    assert rc == 2 and flag in capsys.readouterr().err


def test_the_csv_has_a_row_per_uav_episode(tmp_path, capsys):
    out = tmp_path / "eps.csv"
    assert main([*BASE, "--uavs", "2", "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 6 and [r["uav"] for r in rows] == ["0", "1"] * 3 and "uav_collisions" in rows[0]
    assert "2 UAVs" in capsys.readouterr().out


def test_every_uav_is_drawn_in_its_own_colour():
    from uavnav.sim.scenarios import make_scenario

    w = SwarmWorld(make_scenario("mixed", num_obstacles=0), 1, 3, "validation")
    w.seed(0, 0)
    w.reset([0])
    w.active_en[0, 2] = False
    snap = w.snapshot(0)
    img = to_array(draw_swarm(snap, [np.array([p, p + 20]) for p in snap["uav_pos"]]))
    for u, p in enumerate(snap["uav_pos"]):
        x, y = int(round(p[0])), int(round(500 - p[1]))
        near = img[y - 4:y + 5, x - 4:x + 5].reshape(-1, 3)
        assert (near == np.array(SWARM_COLOURS[u], dtype=np.uint8)).all(-1).any(), u
        if u == 2:                                   # a UAV that left: a ring, its centre not filled
            assert not (img[y, x] == np.array(SWARM_COLOURS[u], dtype=np.uint8)).all()


def test_render_uavs_writes_an_animation(tmp_path, capsys):
    out = tmp_path / "swarm.gif"
    assert main(["render", "--policy", "vo", "--scenario", "fast", "--uavs", "3", "--seed", "4", "--out", str(out),
                 "--json"]) == 0
    m = _last_json(capsys)
    assert out.stat().st_size > 1000 and m["uavs"] == 3 and len(m["uav_metrics"]) == 3
    assert m["frames"] == max(u["frames"] for u in m["uav_metrics"])
    assert main(["render", "--policy", "vo", "--share-range", "50", "--out", str(out)]) == 2


def test_the_shared_track_planner_is_a_policy_of_evaluate(capsys):
    assert "track-shared" in PLANNERS
    assert main([*BASE[:2], "track-shared", *BASE[3:], "--uavs", "2", "--share-range", "inf", "--json"]) == 0
    assert _last_json(capsys)["uavs"] == 2


def test_a_model_trained_alone_fuses_the_echoes_when_told(capsys):
    args = ["evaluate", "--model", "models/layered-rqn-fast", "--scenario", "fast", "--speed", "40", "--episodes", "3",
            "--seed", "1", "--uavs", "4", "--share-range", "inf", "--json"]
    assert main(args) == 0
    alone = _last_json(capsys)
    assert main([*args, "--fuse-echoes"]) == 0
    fused = _last_json(capsys)
    assert not alone["uses_shared"] and fused["uses_shared"]
    # the same airspaces; the echoes change what the front end sees, so the flights differ
    assert (alone["collisions_total"], alone["path_length_mean"]) != (fused["collisions_total"],
                                                                       fused["path_length_mean"])
