"""Independent jobs of an experiment grid, and the one function that runs any of them.

A job is a JSON-able dict; ``run_job(job)`` is a pure top-level function (so a process pool or
Ray can ship it) that writes its result atomically and returns it. A job whose result already
exists is not redone: a killed run loses at most the jobs that were in flight, and a training
job that was cut off resumes from its last checkpoint (like ``uavnav train --resume``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

from uavnav.experiments.spec import Experiment, variant_algo
from uavnav.fileio import write_json_atomic  # noqa: F401  (re-exported: jobs.write_json_atomic)

COMPACT_KEYS = ("episode", "seed", "success", "reached", "collisions", "mutations", "path_length", "frames",
                "timeout", "out_of_bounds")
FLOWN_KEPT = 3
"""An evaluation result keeps the headings flown in its first episode and in this many of its worst failures
(``flown``), the episodes its figures re-fly (:class:`uavnav.eval.policy.Recorded` flies them again)."""


def job_key(job: dict) -> str:
    """A short stable hash of a job's parameters (its identity in the cache)."""
    body = {k: v for k, v in job.items() if k not in ("result", "label")}
    return hashlib.sha1(json.dumps(body, sort_keys=True).encode()).hexdigest()[:12]




def train_dir(runs: Path, algo: str, scenario: str, seed: int, episodes: int, num_envs: int = 0,
              swarm: str = "") -> Path:
    """Where a training run lives (shared by every experiment that needs the same run)."""
    tail = (f"-n{num_envs}" if num_envs else "") + swarm
    return runs / "train" / Path(scenario).stem / f"{algo}-s{seed}-e{episodes}{tail}"


def plan(exp: Experiment, runs: Path) -> tuple[list[dict], list[dict]]:
    """(training jobs, evaluation jobs) of an experiment; evaluations of models come after training."""
    trains: list[dict] = []
    evals: list[dict] = []
    models: list[tuple[str, int, str]] = []
    if exp.train is not None:
        t = exp.train
        named = [(algo, None, t.seeds) for algo in t.algos]
        named += [(a, c, t.variant_seeds or t.seeds) for a, c in t.variants.items()]
        named += [(peer, None, t.peer_seeds or t.seeds) for peer in t.peers]
        swarm, tail = _swarm_training(t)
        for algo, config, seeds in named:
            for seed in seeds:
                d = train_dir(runs, algo, t.scenario, seed, t.episodes, t.num_envs, tail)
                job = {"kind": "train", "algo": algo, "scenario": t.scenario, "seed": seed,
                       "episodes": t.episodes, "num_envs": t.num_envs, "dir": str(d),
                       "label": f"train {algo} s{seed}", **swarm}
                if t.eval_every and algo not in t.peers:     # SB3 peers train in one go, unevaluated
                    job.update(eval_every=t.eval_every, eval_episodes=t.eval_episodes, eval_seed=t.eval_seed)
                if config is not None:      # a variant: "algo" is its name, the file says what it trains
                    job.update(config=str(config), base_algo=variant_algo(algo, config))
                trains.append(job)
                models.append((algo, seed, str(d / "model")))
    if exp.evaluate is not None:
        ev = exp.evaluate
        for setting in ev.settings:
            common = {"kind": "eval", "scenario": ev.scenario, "mode": ev.mode, "episodes": ev.episodes,
                      "seed": ev.seed, "overrides": dict(setting), "record": ev.record}
            for p in ev.policies:
                job = dict(common, policy=p, model=None, planner_args=dict(ev.planner_args.get(p, {})),
                           algo=p, train_seed=None, label=f"eval {p} {setting}")
                evals.append(job)
            for algo, seed, model in models:
                evals.append(dict(common, policy=None, model=model, planner_args={}, algo=algo, train_seed=seed,
                                  label=f"eval {algo} s{seed} {setting}"))
    if exp.swarm is not None:
        from uavnav.experiments.swarm import swarm_jobs

        trained = [] if exp.train is None or not exp.train.uavs else \
            [(f"{algo}-swarm s{seed}", model, _swarm_training(exp.train)[0]["share_range"]) for algo, seed, model
             in models]
        evals += swarm_jobs(exp.swarm, trained, None if exp.train is None else exp.train.scenario)
    for job in evals:
        job["result"] = str(runs / "eval" / f"{job_key(job)}.json")
    return trains, evals


def _swarm_training(t: Any) -> tuple[dict[str, Any], str]:
    """(the training jobs' swarm keys, the run directories' suffix) of a train section: none for one UAV alone;
    with ``uavs``, ``uavs`` and ``share_range`` (None, metres or "inf") and ``-u{N}-r{R}``."""
    if not t.uavs:
        return {}, ""
    from uavnav.experiments.swarm import share_value

    share = share_value("none" if t.share_range is None else t.share_range, "train")
    return {"uavs": int(t.uavs), "share_range": share}, f"-u{t.uavs}-r{'none' if share is None else share}"


def needs(trains: list[dict], later: list[dict]) -> dict[int, list[int]]:
    """Which of ``trains`` each of the ``later`` jobs flies the model of, as the executors' ``needs`` of the list
    ``trains + later``: {index in that list: [index of the training job]}."""
    made = {str(Path(t["dir"]) / "model"): i for i, t in enumerate(trains)}
    return {len(trains) + k: [made[j["model"]]] for k, j in enumerate(later) if j.get("model") in made}


def is_done(job: dict) -> bool:
    """Has this job's result been written? (A figure job is never done: figures are drawn on every run.)"""
    if job["kind"] == "figure":
        return False
    if job["kind"] == "train":
        return (Path(job["dir"]) / "done.json").is_file()
    return Path(job["result"]).is_file()


def run_job(job: dict) -> dict:
    """Run one job (train, eval, swarm or figure) and return its result; reuse a finished result."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    if job["kind"] == "train":
        return _train(job)
    if job["kind"] == "eval":
        return _eval(job)
    if job["kind"] == "swarm":
        from uavnav.experiments.swarm import run_swarm_job

        return run_swarm_job(job)
    if job["kind"] == "figure":
        from uavnav.experiments.report import figure_job

        return figure_job(job)
    raise ValueError(f"unknown job kind {job['kind']!r}")


def _train(job: dict) -> dict:
    """A training job: :func:`uavnav.agents.launch.train` into ``job["dir"]`` (resumed from its checkpoint if a
    previous session was cut off; a peer starts again), its notes, warnings and summary appended to
    ``<dir>.log``; ``done.json`` marks it finished."""
    from uavnav.agents import PEER_ALGOS
    from uavnav.agents.launch import summary_line, train
    from uavnav.eval.evaluation import periodic_evaluation

    d = Path(job["dir"])
    done = d / "done.json"
    if done.is_file():
        return json.loads(done.read_text())
    algo = job.get("base_algo", job["algo"])
    resume = False
    if d.exists():
        if (d / "model").is_dir() and job["algo"] not in PEER_ALGOS:     # peers cannot resume: they start again
            resume = True
        else:
            shutil.rmtree(d)
    d.parent.mkdir(parents=True, exist_ok=True)
    eval_every = int(job.get("eval_every") or 0)
    evaluate = (periodic_evaluation(job["scenario"], job["eval_episodes"], job["eval_seed"]) if eval_every
                else None)
    t0 = time.perf_counter()
    log = d.parent / f"{d.name}.log"
    with open(log, "a") as f, warnings.catch_warnings():
        def note(msg: str) -> None:
            print(msg, file=f, flush=True)

        def show(message, category, filename, lineno, file=None, line=None) -> None:   # warnings go to the log
            f.write(warnings.formatwarning(message, category, filename, lineno, line))
            f.flush()

        warnings.showwarning = show
        note(f"train {algo} on {job['scenario']}: {job['episodes']} episodes, seed {job['seed']}"
             + (" (resumed)" if resume else ""))
        try:
            summary = train(algo, job["scenario"], job["episodes"], d, seed=job["seed"], config=job.get("config"),
                            resume=resume, num_envs=job.get("num_envs") or None, eval_every=eval_every,
                            evaluate=evaluate, progress=False, log=note, **_swarm_keywords(job),
                            **({} if algo in PEER_ALGOS else {"learner": "inline"}))   # the other jobs use the cores
        except Exception as e:
            note(f"error: {type(e).__name__}: {e}")
            raise RuntimeError(f"{job['label']}: training {algo} failed ({type(e).__name__}: {e}); "
                               f"see {log}") from e
        note(summary_line(summary))
    if summary["interrupted"]:
        raise RuntimeError(f"{job['label']}: training {algo} was interrupted; see {log}")
    result = {"dir": str(d), "algo": job["algo"], "seed": job["seed"], "episodes": job["episodes"],
              "wall_s_this_session": round(time.perf_counter() - t0, 2)}
    write_json_atomic(done, result)
    return result


def _swarm_keywords(job: dict) -> dict[str, Any]:
    """``uavs`` and ``share_range`` (math.inf for "inf") of a swarm training job, for the training entry point."""
    if not job.get("uavs"):
        return {}
    share = job["share_range"]
    return {"uavs": job["uavs"], "share_range": math.inf if share == "inf" else share}


def _eval(job: dict) -> dict:
    path = Path(job["result"])
    if path.is_file():
        return json.loads(path.read_text())
    from uavnav.eval.metrics import summarize, worst_failures
    from uavnav.eval.runner import run_episodes
    from uavnav.sim.scenarios import make_scenario

    policy = job_policy(job, make_scenario(job["scenario"], **job["overrides"]))
    t0 = time.perf_counter()
    eps = run_episodes(policy, job["scenario"], mode=job["mode"], episodes=job["episodes"], seed=job["seed"],
                       record=job["record"], snapshots=job["record"], actions=True, **job["overrides"])
    wall = time.perf_counter() - t0
    kept = {e["episode"]: e for e in [eps[0], *worst_failures(eps, FLOWN_KEPT)]}
    result = {"job": {k: v for k, v in job.items() if k != "result"}, "summary": summarize(eps),
              "episodes": [{k: _plain(e.get(k)) for k in COMPACT_KEYS} for e in eps], "wall_s": round(wall, 3),
              "flown": [{"episode": k, "seed": e["seed"], "actions": e["actions"].tolist()} for k, e in kept.items()]}
    if job["record"]:
        result["recordings"] = [_recording(e) for e in eps[:3]]
    write_json_atomic(path, result)
    return result


def job_policy(job: dict, scenario: Any) -> Any:
    """The policy an evaluation job flies on ``scenario`` (a Scenario): its planner (with its ``planner_args``)
    or its trained model."""
    from uavnav.eval.policy import load_policy
    from uavnav.planners import make_planner

    if job["policy"] is not None:
        return make_planner(job["policy"], scenario, **job.get("planner_args", {}))
    return load_policy(job["model"], None, scenario)[0]


def _recording(e: dict) -> dict:
    out = {"trajectory": _plain(e["trajectory"]), "actions": _plain(e["actions"]),
           "target_pos": _plain(e["target_pos"])}
    snaps = e.get("snapshots")
    if snaps:
        out["obstacles"] = [_plain(s["obstacle_pos"]) for s in snaps]
        out["obstacle_speed"] = _plain(snaps[0]["obstacle_speed"])
    return out


def _plain(v: Any) -> Any:
    import numpy as np

    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v
