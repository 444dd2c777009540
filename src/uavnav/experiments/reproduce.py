"""One of the paper's experiments end to end (what ``uavnav reproduce NAME`` does), and the shipped models.

:func:`reproduce` plans the experiment's jobs, runs those not done yet, renders its figures and its RESULTS.md
section; :func:`ship_models` trains (or reuses) the runs that models/ is copied from (seed 0 unless SHIP_SEEDS says).
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavnav import paths
from uavnav.agents import registry

ROOT = paths.work_root()
"""Where runs/ and docs/results/ go by default: the checkout, or the current directory when installed."""
NAMES = ("fig5", "table2", "fig6", "fig7", "table3", "fig8", "smoke", "swarm", "models")
"""What ``uavnav reproduce`` accepts: the experiments (configs/experiments/NAME.toml) and 'models'."""
MODEL_SOURCES = ("table3", "fig8")
"""Shipped models are runs of these experiments' training grids (mixed and fast): seed 0 unless SHIP_SEEDS says."""
SHIP_SEEDS = {("table3", "layered-rqn"): 1}
"""(experiment, algo) -> the training seed shipped instead of 0, chosen by SR on tuning evaluation seeds that are
never reported: ``python scripts/select_shipped.py table3 layered-rqn --seeds 5 6 8 9 --episodes 300``
(docs/findings.md, "Which training seed ships?"). A grid without that seed (``--quick``) ships its seed 0."""
SHIPPED = (*registry.ALGOS, "layered-rqn-paper")
"""Which of those runs are shipped: our algorithms and the paper's Layered-RQN (not the peers or other variants)."""


def default_paths(quick: bool = False, runs: str | Path | None = None, out: str | Path | None = None,
                  results: str | Path | None = None) -> tuple[Path, Path, Path]:
    """(runs folder, figures folder, RESULTS.md): the given ones, else the defaults under ROOT."""
    q = "quick" if quick else ""
    runs_p = Path(runs) if runs else ROOT / "runs" / q
    out_p = Path(out) if out else ROOT / "docs" / "results" / q
    results_p = Path(results) if results else (ROOT / "docs" / "results" / "quick" / "RESULTS.md"
                                               if quick else ROOT / "docs" / "RESULTS.md")
    return runs_p, out_p, results_p


def execute(jobs: list[dict], executor: str = "local", workers: int = 2, ray_address: str | None = None,
            what: str = "jobs", progress: bool = True, needs: dict[int, list[int]] | None = None,
            on_result: Callable[[dict, dict], None] | None = None) -> list[tuple[dict, dict]]:
    """Run ``jobs`` (those done are reused) and return (job, result) pairs in the jobs' order; ``progress``: a
    progress bar on stderr; ``needs``: which jobs wait for which (:func:`uavnav.experiments.executors.run_local`);
    ``on_result``: called with each (job, result) as it finishes. Failed jobs:
    :class:`uavnav.experiments.executors.JobsFailed` once all have ended."""
    from uavnav.experiments.executors import run

    out: list[tuple[dict, dict]] = []
    if not jobs:
        return out
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=what, unit="job", file=sys.stderr, dynamic_ncols=True)
    for job, res in run(jobs, executor, workers, ray_address, needs):
        out.append((job, res))
        if on_result is not None:
            on_result(job, res)
        if bar is not None:
            bar.set_postfix_str(job.get("label", ""))
            bar.update(1)
    if bar is not None:
        bar.close()
    order = {id(j): i for i, j in enumerate(jobs)}
    out.sort(key=lambda jr: order.get(id(jr[0]), 0))
    return out


def reproduce(name: str, *, executor: str = "local", workers: int = 2, ray_address: str | None = None,
              quick: bool = False, runs: str | Path | None = None, out: str | Path | None = None,
              results: str | Path | None = None, progress: bool = True) -> dict[str, Any]:
    """The summary of experiment ``name`` (what ``uavnav reproduce --json`` prints): its jobs planned, those not
    done run, its figures rendered into ``out`` and its section of ``results`` updated; ``section`` is the
    section's Markdown body. ``name == "models"``: :func:`ship_models`'s dict, its ``section`` the directories
    written, one a line."""
    runs_p, out_p, results_p = default_paths(quick, runs, out, results)
    if ray_address and executor != "ray":
        raise ValueError("--ray-address needs --executor ray")
    t0 = time.perf_counter()
    from uavnav.experiments import spec
    from uavnav.experiments.jobs import is_done, plan
    from uavnav.experiments.report import RENDERERS, figure_jobs, update_results_md

    if name == "models":
        summary = ship_models(runs_p, out, quick=quick, executor=executor, workers=workers,
                              ray_address=ray_address, progress=progress)
        return dict(summary, section="\n".join(summary["models"]))
    exp = spec.load(name, quick=quick)
    trains, evals = plan(exp, runs_p)
    reused = sum(is_done(j) for j in trains + evals)
    figs = figure_jobs(exp, evals, out_p) if executor == "local" else []
    if executor == "local" and (figs or reused < len(trains) + len(evals)):
        _start_pool(workers)
    out_p.mkdir(parents=True, exist_ok=True)
    kw = dict(executor=executor, workers=workers, ray_address=ray_address, progress=progress)
    train_res, eval_res, drawn = _run_grid(exp.name, trains, evals, figs, kw)
    body = RENDERERS[exp.name](exp, train_res, eval_res, out_p, **({"drawn": drawn} if figs else {}))
    rel = os.path.relpath(out_p, results_p.parent)
    body = body.replace("(results/", f"({rel}/")
    command = f"uavnav reproduce {name}" + (" --quick" if quick else "")
    update_results_md(results_p, exp.name, exp.title, body, command)
    files = sorted(str(p) for p in out_p.glob(f"{exp.name}*"))
    summary = {"experiment": exp.name, "quick": quick, "executor": executor, "jobs": len(trains) + len(evals),
               "jobs_reused": reused, "wall_s": round(time.perf_counter() - t0, 1), "files": files,
               "results_md": str(results_p), "section": body}
    return summary


def _start_pool(workers: int) -> None:
    """Start the local pool's workers now, and load matplotlib here while they import PyTorch (seconds, on the other
    cores): the report draws with it once they are done."""
    from uavnav.experiments.executors import warm_pool
    from uavnav.experiments.figures import pyplot

    warm_pool(workers)
    pyplot()


def _run_grid(name: str, trains: list[dict], evals: list[dict], figs: list[tuple[dict, list[int]]],
              kw: dict[str, Any]) -> tuple[list, list, dict[str, Any]]:
    """Run an experiment's training, evaluation and figure jobs as one batch, each evaluation as soon as the model
    it flies is trained and each figure as soon as the evaluations it reads are done: (training results, evaluation
    results, {figure: what its job drew} as :func:`uavnav.experiments.report.render_table3` takes it)."""
    from uavnav.experiments.jobs import needs
    from uavnav.experiments.report import finish_figure

    after = needs(trains, evals)
    first = len(trains) + len(evals)
    after.update({first + k: [len(trains) + i for i in ix] for k, (_, ix) in enumerate(figs)})
    drawn: dict[str, Any] = {}
    drawing: list[threading.Thread] = []
    errors: list[BaseException] = []

    def finish(res: dict) -> None:
        try:
            drawn[res["figure"]] = finish_figure(res)
        except BaseException as e:  # noqa: BLE001 - raised below, in the calling thread
            errors.append(e)

    def on_result(job: dict, res: dict) -> None:     # draw it beside the jobs still running
        if job["kind"] == "figure":
            drawing.append(threading.Thread(target=finish, args=(res,), name=f"draw {job['label']}"))
            drawing[-1].start()

    try:
        done = execute(trains + evals + [f for f, _ in figs], what=f"{name}: jobs", needs=after,
                       on_result=on_result, **kw)
    finally:
        for t in drawing:
            t.join()
    if errors:
        raise errors[0]
    return done[:len(trains)], done[len(trains):first], drawn


def shipped_seed(experiment: str, algo: str, seeds: Any) -> int:
    """The training seed of ``algo`` in ``experiment``'s grid (training seeds ``seeds``) that models/ ships."""
    seed = SHIP_SEEDS.get((experiment, algo), 0)
    return seed if seed in tuple(seeds) else 0


def ship_models(runs: Path, out: str | Path | None = None, *, quick: bool = False, executor: str = "local",
                workers: int = 2, ray_address: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Train (or reuse) the shipped runs of the mixed and fast grids (:func:`shipped_seed`) and copy their models
    into ``out`` (default models/, models/quick/); ``{"models": [the directories written]}``."""
    from uavnav.agents import load
    from uavnav.experiments import spec
    from uavnav.experiments.jobs import plan

    jobs = []
    for name in MODEL_SOURCES:
        exp = spec.load(name, quick=quick)
        trains, _ = plan(exp, runs)
        jobs += [j for j in trains if j["algo"] in SHIPPED
                 and j["seed"] == shipped_seed(name, j["algo"], exp.train.seeds)]
    done = execute(jobs, executor, workers, ray_address, what="models: training", progress=progress)
    dest_root = Path(out) if out else ROOT / "models" / ("quick" if quick else "")
    shipped = []
    for job, _ in done:
        dest = dest_root / f"{job['algo']}-{Path(job['scenario']).stem}"
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        load(str(Path(job["dir"]) / "model")).save(tmp, weights_only=True)   # no replay, optimizer or env state
        for extra in ("metrics.csv", "config.toml"):
            if (Path(job["dir"]) / extra).is_file():
                shutil.copy2(Path(job["dir"]) / extra, tmp / extra)
        shutil.rmtree(dest, ignore_errors=True)
        os.replace(tmp, dest)
        shipped.append(str(dest))
    return {"models": shipped}
