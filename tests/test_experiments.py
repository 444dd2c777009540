"""Experiments as data: spec validation, the job grid, caching, executors (local and Ray), reports."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uavnav.experiments import executors, jobs, report, spec

ROOT = Path(__file__).resolve().parents[1]


def _planner_exp(name="table3", **ev):
    d = {"name": name, "title": "t", "evaluate": {"scenario": "mixed", "episodes": 3, "seed": 0,
                                                 "policies": ["greedy", "apf"], **ev}}
    return spec.parse(d)


@pytest.mark.parametrize("name", spec.REPORTS)
def test_every_shipped_experiment_file_parses_full_and_quick(name):
    full, quick = spec.load(name), spec.load(name, quick=True)
    assert full.name == quick.name == name
    if full.train is not None:
        assert quick.train.episodes <= full.train.episodes
    if full.evaluate is not None:
        assert quick.evaluate.episodes <= full.evaluate.episodes


@pytest.mark.parametrize("data,match", [
    ({"name": "table3", "evaluate": {"episodez": 3}}, "episodez"),
    ({"name": "table3", "evaluate": {"policies": ["teleport"]}}, "teleport"),
    ({"name": "table3", "train": {"algos": ["ppo"]}}, "ppo"),
    ({"name": "table9"}, "table9"),
    ({"name": "fig8", "evaluate": {"settings": [{"obstacle_sped": 3}]}}, "obstacle_sped"),
    ({"name": "fig8", "evaluate": {"episodes": -2}}, "episodes"),
    ({"name": "fig8", "colour": "red"}, "colour"),
    ({"name": "table3", "train": {"algos": ["dqn"], "variants": {"dqn": "configs/algos/dqn.toml"}}}, "algorithm's"),
    ({"name": "table3", "train": {"variants": {"x": "configs/algos/none.toml"}}}, "cannot read"),
    ({"name": "table3", "train": {"variants": {"x": 3}}}, "path"),
    ({"name": "table3", "train": {"peers": ["sb3-a2c"]}}, "train.peers.*sb3-a2c.*sb3-ppo"),
    ({"name": "table3", "train": {"peers": ["dqn"]}}, "train.peers.*'dqn'"),
    ({"name": "table3", "train": {"eval_every": 10, "eval_episodes": 0}}, "eval_episodes"),
])
def test_bad_experiment_specs_name_the_field(data, match):
    with pytest.raises(ValueError, match=match):
        spec.parse(data)


def test_unknown_experiment_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="fig5"):
        spec.load("fig99")


def test_plan_covers_the_grid(tmp_path):
    exp = spec.load("table3")
    trains, evals = jobs.plan(exp, tmp_path)
    t = exp.train
    assert len(trains) == (len(t.algos) * len(t.seeds) + len(t.variants) * len(t.variant_seeds or t.seeds)
                           + len(t.peers) * len(t.peer_seeds or t.seeds))
    assert len(evals) == len(exp.evaluate.policies) + len(trains)
    assert len({j["result"] for j in evals}) == len(evals)          # distinct cache entries
    peers = [j for j in trains if j["algo"] in t.peers]
    assert peers and all("eval_every" not in j for j in peers)       # SB3 trains in one go, unevaluated
    ours = [j for j in trains if j["algo"] not in t.peers]
    assert all(j["eval_every"] == t.eval_every > 0 for j in ours)
    fig8 = spec.load("fig8")
    _, e8 = jobs.plan(fig8, tmp_path)
    f = fig8.train
    assert len(e8) == len(fig8.evaluate.settings) * (len(fig8.evaluate.policies) + len(f.algos) * len(f.seeds)
                                                     + len(f.peers) * len(f.peer_seeds or f.seeds))
    # the same training run is shared by experiments that need it
    t6, _ = jobs.plan(spec.load("fig7"), tmp_path)
    assert {j["dir"] for j in t6} <= {j["dir"] for j in trains}


def test_a_variant_trains_its_config_file_beside_the_plain_algorithms(tmp_path):
    from uavnav import agents

    exp = spec.parse({"name": "smoke", "train": {"algos": ["layered-rqn"], "scenario": "convergence", "seeds": [0],
                                                 "episodes": 2,
                                                 "variants": {"lrqn-paper": "configs/algos/layered-rqn-paper.toml"}}})
    trains, _ = jobs.plan(exp, tmp_path)
    plain, variant = trains
    assert "config" not in plain and "base_algo" not in plain     # plain jobs keep their cache keys
    assert (variant["algo"], variant["base_algo"]) == ("lrqn-paper", "layered-rqn")
    for job in trains:
        jobs.run_job(job)
    ours, paper = (agents.load(Path(j["dir"]) / "model") for j in trains)
    assert ours.in_dim == 50 and paper.in_dim == 18 and not paper.config.heading_head


def test_job_key_is_stable_and_sensitive():
    a = {"kind": "eval", "policy": "greedy", "episodes": 3, "overrides": {"num_obstacles": 6}}
    assert jobs.job_key(a) == jobs.job_key(dict(reversed(list(a.items()))))
    assert jobs.job_key(a) != jobs.job_key({**a, "episodes": 4})


def test_local_and_ray_executors_agree_and_finished_jobs_are_not_redone(tmp_path):
    exp = _planner_exp()
    _, evals_a = jobs.plan(exp, tmp_path / "a")
    _, evals_b = jobs.plan(exp, tmp_path / "b")
    local = {j["algo"]: r["summary"] for j, r in executors.run(evals_a, "local", workers=2)}
    ray = {j["algo"]: r["summary"] for j, r in executors.run(evals_b, "ray", workers=2)}
    assert local == ray and set(local) == {"greedy", "apf"}
    stamps = {j["result"]: Path(j["result"]).stat().st_mtime_ns for j in evals_a}
    again = list(executors.run(evals_a, "local", workers=2))
    assert len(again) == 2
    assert all(Path(j["result"]).stat().st_mtime_ns == stamps[j["result"]] for j in evals_a)


def test_batches_of_jobs_share_one_pool_of_workers(tmp_path):
    exp = _planner_exp()
    _, first = jobs.plan(exp, tmp_path / "a")
    _, second = jobs.plan(exp, tmp_path / "b")
    broken = dict(first[0], policy="no-such-planner")
    with pytest.raises(executors.JobsFailed, match="1 job"):
        list(executors.run([broken, first[1]], "local", workers=2))
    pool = executors._POOLS[2]
    assert len(list(executors.run(second, "local", workers=2))) == 2 and executors._POOLS[2] is pool
    executors.shutdown_pools()
    assert not executors._POOLS


def test_a_killed_run_keeps_finished_results(tmp_path):
    exp = _planner_exp()
    _, evals = jobs.plan(exp, tmp_path)
    it = executors.run(evals, "local", workers=1)
    next(it)                                       # one job finishes, then the "run" dies
    it.close()
    assert sum(jobs.is_done(j) for j in evals) == 1
    done = [j for j in evals if jobs.is_done(j)]
    assert json.loads(Path(done[0]["result"]).read_text())["summary"]["episodes"] == 3


def test_unknown_executor_is_rejected():
    with pytest.raises(ValueError, match="executor"):
        executors.run([], "slurm")


def test_results_md_sections_are_replaced_in_place(tmp_path):
    md = tmp_path / "RESULTS.md"
    report.update_results_md(md, "fig7", "Fig 7", "first body\n", "uavnav reproduce fig7")
    report.update_results_md(md, "table3", "Table 3", "table body\n", "uavnav reproduce table3")
    report.update_results_md(md, "fig7", "Fig 7", "second body\n", "uavnav reproduce fig7")
    text = md.read_text()
    assert "second body" in text and "first body" not in text and "table body" in text
    assert text.index("BEGIN fig7") < text.index("BEGIN table3")
    assert text.count("BEGIN fig7") == 1


def test_table3_and_fig7_renderers_on_planners(tmp_path):
    for name in ("table3", "fig7"):
        exp = _planner_exp(name)
        _, evals = jobs.plan(exp, tmp_path / "runs")
        res = list(executors.run(evals, "local", workers=1))
        body = report.RENDERERS[name](exp, [], res, tmp_path)
        assert "greedy" in body and "apf" in body
    assert (tmp_path / "fig7.png").stat().st_size > 10_000
    rows = (tmp_path / "table3.csv").read_text().splitlines()
    assert rows[0].startswith("method") and len(rows) == 3


def test_convergence_episode_on_a_known_curve():
    import numpy as np

    ret = np.concatenate([np.zeros(100), np.linspace(0, 10, 100), np.full(300, 10.0)])
    k = report.convergence_episode(ret, window=1)
    assert 190 <= k <= 200


def test_a_failing_job_does_not_stop_the_others(tmp_path):
    exp = _planner_exp()
    _, evals = jobs.plan(exp, tmp_path)
    evals[0]["scenario"] = "no-such-scenario"          # this one raises inside the worker
    got = []
    with pytest.raises(executors.JobsFailed, match="1 job"):
        for j, _ in executors.run(evals, "local", workers=2):
            got.append(j["algo"])
    assert got == [evals[1]["algo"]] and jobs.is_done(evals[1]) and not jobs.is_done(evals[0])


def test_reproduce_smoke_on_a_local_ray_instance_and_rerun_reuses_everything(tmp_path, capsys):
    from uavnav.cli import main

    args = ["reproduce", "smoke", "--executor", "ray", "--runs", str(tmp_path / "runs"), "--out",
            str(tmp_path / "out"), "--results", str(tmp_path / "RESULTS.md"), "--json"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["jobs"] == 4 + 5 and first["jobs_reused"] == 0
    text = (tmp_path / "RESULTS.md").read_text()
    assert "BEGIN smoke" in text and "train layered-rqn s1" in text
    assert main(args[:3] + ["local"] + args[4:]) == 0            # same grid on the process pool: all cached
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["jobs_reused"] == again["jobs"]


def test_shipping_models_keeps_only_what_evaluation_needs(tmp_path, capsys):
    from uavnav.agents import load
    from uavnav.cli import main

    assert main(["reproduce", "models", "--quick", "--runs", str(tmp_path / "runs"), "--out",
                 str(tmp_path / "models"), "--json"]) == 0
    shipped = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["models"]
    names = sorted(Path(p).name for p in shipped)
    assert names == sorted([f"{a}-{s}" for a in ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn")
                            for s in ("mixed", "fast")] + ["layered-rqn-paper-mixed"])   # Table 3's variant
    d = Path(shipped[0])
    assert not any("replay" in p.name or "optim" in p.name for p in d.iterdir())
    agent = load(str(d))
    assert agent.metadata["algo"] in d.name
    assert load(str(tmp_path / "models" / "layered-rqn-paper-mixed")).in_dim == 18


def test_shipped_seed_follows_the_tuning_choice_only_where_the_grid_trained_it():
    from uavnav.experiments.reproduce import SHIP_SEEDS, shipped_seed

    assert SHIP_SEEDS[("table3", "layered-rqn")] == 1             # the choice on tuning seeds (docs/findings.md)
    assert shipped_seed("table3", "layered-rqn", (0, 1, 2)) == 1
    assert shipped_seed("table3", "layered-rqn", (0,)) == 0       # --quick trains seed 0 only
    assert shipped_seed("table3", "dqn", (0, 1, 2)) == 0          # everything else ships seed 0
    assert shipped_seed("fig8", "layered-rqn", (0, 1, 2)) == 0
