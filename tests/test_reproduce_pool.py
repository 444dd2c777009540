"""How `uavnav reproduce` runs an experiment's jobs: one batch in which each job starts once the jobs it reads have
finished (the longest chain first), pool workers forked with PyTorch loaded, and the failure gallery flown in a
worker while the other jobs run, drawn exactly as the report draws it itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uavnav.experiments import executors, jobs, report, spec
from uavnav.experiments.results import first_seed, group_evals, showcase


def _planners(tmp_path: Path, policies=("greedy", "apf", "vo"), episodes: int = 3) -> list[dict]:
    exp = spec.parse({"name": "table3", "title": "t", "evaluate": {"scenario": "mixed", "episodes": episodes,
                                                                  "seed": 0, "policies": list(policies)}})
    return jobs.plan(exp, tmp_path)[1]


def test_the_longest_chain_starts_first_and_a_job_waits_for_what_it_needs(tmp_path):
    x, y, z = _planners(tmp_path)
    ran = [j["algo"] for j, _ in executors.run([x, y, z], "local", workers=1, needs={2: [1]})]
    assert ran == ["apf", "greedy", "vo"]           # y heads the chain y -> z; then the order given
    assert executors._order([x, y, z], {2: [1]}) == [1, 2, 1]
    assert executors._order([x, y, z], {2: [1], 1: [0]}) == [3, 2, 1]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_job_whose_need_failed_does_not_run(tmp_path, workers):
    x, y, z = _planners(tmp_path)
    y["policy"] = "no-such-planner"                 # this one raises; z reads it
    got = []
    with pytest.raises(executors.JobsFailed, match="2 job") as e:
        for j, _ in executors.run([x, y, z], "local", workers=workers, needs={2: [1]}):
            got.append(j["algo"])
    assert got == ["greedy"] and jobs.is_done(x) and not jobs.is_done(z)
    assert any(j is z and "needs eval apf" in err for j, err in e.value.failures)


def test_needs_naming_a_missing_job_or_a_cycle_is_refused(tmp_path):
    x, y, _ = _planners(tmp_path)
    with pytest.raises(ValueError, match="outside"):
        list(executors.run([x, y], "local", workers=1, needs={1: [5]}))
    with pytest.raises(ValueError, match="itself"):
        list(executors.run([x, y], "local", workers=1, needs={1: [0], 0: [1]}))


def test_rounds_run_every_job_after_the_jobs_it_needs():
    seen: list[list[str]] = []

    def run_part(part):
        seen.append([j["label"] for j in part])
        return iter([(j, {}) for j in part])

    js = [{"label": c} for c in "abcd"]
    out = list(executors._rounds(js, {0: [2], 2: [3]}, run_part))
    assert seen == [["b", "d"], ["c"], ["a"]] and len(out) == 4


def test_each_evaluation_needs_the_training_of_the_model_it_flies(tmp_path):
    trains, evals = jobs.plan(spec.load("table3"), tmp_path)
    after = jobs.needs(trains, evals)
    for k, e in enumerate(evals):
        if e["model"] is None:                      # a planner needs nothing
            assert len(trains) + k not in after
        else:
            (i,), = [after[len(trains) + k]]
            assert e["model"] == str(Path(trains[i]["dir"]) / "model") and e["algo"] == trains[i]["algo"]


def test_the_figure_job_reads_the_evaluation_the_gallery_reflies(tmp_path):
    trains, evals = jobs.plan(spec.load("table3"), tmp_path)
    (job, (i,)), = report.figure_jobs(spec.load("table3"), evals, tmp_path)
    fake = [(e, {"job": e}) for e in evals]         # results as render_table3 groups them
    (_, methods), = group_evals(fake).items()
    chosen = first_seed(methods[showcase(methods)])["job"]
    assert evals[i] is chosen and job["eval"] == chosen["result"] and job["method"] == "layered-rqn"
    assert chosen["train_seed"] == 0 and not jobs.is_done(job)
    assert report.figure_jobs(spec.load("fig7"), evals, tmp_path) == []


def test_pool_workers_start_with_pytorch_loaded():
    pytest.importorskip("torch")
    from uavnav.experiments import worker

    executors.warm_pool(2)
    if "forkserver" in executors.mp.get_all_start_methods():
        assert executors._context().get_start_method() == "forkserver"
    loaded = executors._pool(2).submit(worker.ready).result()
    assert {"torch", "torch._dynamo", "uavnav.experiments.jobs"} <= set(loaded)


def test_only_the_fork_server_leaves_without_unloading():
    """The preload makes the fork server leave through os._exit (it holds the command's stdout, so a reader waits
    for it); any other process that imports it exits as usual, with its own exit status."""
    import subprocess
    import sys

    as_server = ("import sys\nfrom multiprocessing import forkserver\nsys.modules['__main__'].main = forkserver.main\n"
                 "from uavnav.experiments import worker\nprint(worker.in_fork_server())\nsys.exit(3)\n")
    elsewhere = "import sys\nfrom uavnav.experiments import worker\nprint(worker.in_fork_server())\nsys.exit(3)\n"
    server = subprocess.run([sys.executable, "-c", as_server], capture_output=True, text=True, timeout=120)
    other = subprocess.run([sys.executable, "-c", elsewhere], capture_output=True, text=True, timeout=120)
    assert server.stdout.strip() == "True" and server.returncode == 0       # left at once, by os._exit(0)
    assert other.stdout.strip() == "False" and other.returncode == 3


def test_the_gallery_drawn_in_the_pool_is_the_one_drawn_here(tmp_path):
    """The pool's batch (figure job in a worker, its picture drawn by the report's process) writes the files and the
    section that the renderer writes drawing the gallery itself."""
    from uavnav import api

    exp = tmp_path / "table3.toml"
    exp.write_text('name = "table3"\ntitle = "T"\n\n[evaluate]\nscenario = "mixed"\nmode = "validation"\n'
                   'episodes = 4\nseed = 0\npolicies = ["greedy", "apf"]\n')
    pool = api.reproduce(str(exp), runs=tmp_path / "runs", out=tmp_path / "pool", results=tmp_path / "a.md",
                         workers=2, progress=False)
    assert "Failure gallery" in pool["section"]    # the planners fail some of these episodes
    evals = [json.loads(p.read_text()) for p in sorted((tmp_path / "runs" / "eval").glob("*.json"))]
    here = report.render_table3(spec.load(str(exp)), [], [(r["job"], r) for r in evals], tmp_path / "here")
    for name in ("table3_failures.png", "table3_worst.gif", "table3.csv"):
        assert (tmp_path / "pool" / name).read_bytes() == (tmp_path / "here" / name).read_bytes(), name
    assert pool["section"] == here.replace("(results/", "(pool/")


def test_the_gallery_flown_from_the_kept_headings_is_the_one_its_policy_flies(tmp_path):
    """An evaluation result keeps the headings of its first episode and of its worst failures: the gallery re-flies
    those without the policy, frame for frame what the policy flies (a result without them)."""
    job = {"kind": "eval", "scenario": "mixed", "mode": "validation", "episodes": 5, "seed": 1,
           "overrides": {"num_obstacles": 20}, "record": False, "policy": "greedy", "model": None, "planner_args": {},
           "algo": "greedy", "train_seed": None, "label": "eval greedy", "result": str(tmp_path / "r.json")}
    res = jobs.run_job(job)
    worst = sorted((e for e in res["episodes"] if not e["success"]), key=lambda e: (-e["collisions"], e["episode"]))
    assert [f["episode"] for f in res["flown"]] == list(dict.fromkeys([0] + [e["episode"] for e in worst[:3]]))
    assert len(worst) >= 2                           # greedy flies into some of these obstacles
    kept = report.fly_failures("greedy", res, tmp_path / "kept")
    policy = report.fly_failures("greedy", {k: v for k, v in res.items() if k != "flown"}, tmp_path / "policy")
    assert [name for _, name in kept[0][0]] == [name for _, name in policy[0][0]]
    for row_k, row_p in zip(kept[0], policy[0]):
        for (a, _), (b, _) in zip(row_k, row_p):
            assert np.array_equal(a, b)
    assert (tmp_path / "kept" / "table3_worst.gif").read_bytes() == (tmp_path / "policy" /
                                                                      "table3_worst.gif").read_bytes()


def test_a_sketch_draws_the_frame_it_was_taken_at():
    from uavnav.eval.runner import fly_rendered, rendered_env
    from uavnav.planners import make_planner

    env = rendered_env("mixed", "validation")
    g = make_planner("greedy", env.unwrapped.scenario)
    drawn, sketches = [], []
    for t, step in enumerate(fly_rendered(env, g, 3)):
        drawn.append(step.image)
        sketches.append(env.unwrapped.sketch())
        if t == 30:
            break
    assert len(drawn) == 31                         # the episode lasts longer than that
    for t in (0, 12, 30):                           # drawn long after the env moved on
        assert np.array_equal(sketches[t](), drawn[t])
    assert not np.array_equal(sketches[12](), drawn[30])


def test_the_gallery_grid_holds_each_picture_scaled_under_its_title(tmp_path):
    from PIL import Image

    from uavnav.experiments import figures

    rng = np.random.default_rng(0)
    rows = [[(rng.integers(0, 256, (20, 20, 3), dtype=np.uint8), f"r{r} c{c}") for c in range(3)] for r in range(2)]
    figures.draw_tiles(tmp_path / "g.png", rows, "a title")
    got = np.asarray(Image.open(tmp_path / "g.png").convert("RGB"))
    s = figures.TILE_SCALE
    found = 0
    for row in rows:
        for image, _ in row:
            big = np.repeat(np.repeat(image, s, 0), s, 1)
            hits = np.argwhere((got[:-big.shape[0] + 1, :-big.shape[1] + 1] == big[0, 0]).all(axis=2))
            found += any(np.array_equal(got[y:y + big.shape[0], x:x + big.shape[1]], big) for y, x in hits)
    assert found == 6                                  # every picture, pixel for pixel, at its scale
    assert (got[:30] != 255).any()                     # the title drawn above them
