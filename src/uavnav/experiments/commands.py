"""`uavnav reproduce NAME` (the paper's experiments) and `uavnav demo` (the main job)."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from uavnav import paths

ROOT = paths.work_root()
"""Where runs/ and docs/results/ go by default: the checkout, or the current directory when installed."""
NAMES = ("fig5", "table2", "fig6", "fig7", "table3", "fig8", "smoke", "models")
MODEL_SOURCES = ("table3", "fig8")
"""Shipped models are the seed-0 runs of these experiments' training grids (mixed and fast)."""
SHIPPED = ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn", "layered-rqn-paper")
"""Which of those runs are shipped: our algorithms and the paper's Layered-RQN (not the peers or other variants)."""


def register(sub: Any, bench_sub: Any) -> None:
    """Add `reproduce` and `demo`."""
    from uavnav.cli import positive_int

    p = sub.add_parser("reproduce", help="run one of the paper's experiments and regenerate its results")
    p.add_argument("name", choices=NAMES, help="experiment (configs/experiments/NAME.toml); 'models' trains and "
                                               "copies the shipped models")
    p.add_argument("--executor", default="local", choices=["local", "ray"], help="process pool or Ray tasks")
    p.add_argument("--ray-address", default=None, help="join an existing Ray cluster (with --executor ray)")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--quick", action="store_true", help="the experiment shrunk to minutes (separate output)")
    p.add_argument("--runs", default=None, help="where runs and cached results live (default runs/, runs/quick/)")
    p.add_argument("--out", default=None, help="figures folder (default docs/results, docs/results/quick)")
    p.add_argument("--results", default=None, help="RESULTS.md to update (default docs/RESULTS.md, "
                                                    "docs/results/quick/RESULTS.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=reproduce)

    d = sub.add_parser("demo", help="the main job: the shipped Layered-RQN on the Table 3 protocol, and demo.gif")
    d.add_argument("--episodes", type=positive_int, default=150, help="evaluation episodes (Table 3: 150)")
    d.add_argument("--model", default=str(paths.model_dir("layered-rqn-mixed")),
                   help="model directory (default: the shipped models/layered-rqn-mixed)")
    d.add_argument("--out", default="demo.gif", help="animation of the first episode")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=demo)


def _paths(args: argparse.Namespace) -> tuple[Path, Path, Path]:
    q = "quick" if args.quick else ""
    runs = Path(args.runs) if args.runs else ROOT / "runs" / q
    out = Path(args.out) if args.out else ROOT / "docs" / "results" / q
    results = Path(args.results) if args.results else (ROOT / "docs" / "results" / "quick" / "RESULTS.md"
                                                       if args.quick else ROOT / "docs" / "RESULTS.md")
    return runs, out, results


def _execute(jobs: list[dict], args: argparse.Namespace, what: str) -> list[tuple[dict, dict]]:
    from tqdm import tqdm

    from uavnav.experiments.executors import run

    out: list[tuple[dict, dict]] = []
    if not jobs:
        return out
    bar = tqdm(total=len(jobs), desc=what, unit="job", file=sys.stderr, dynamic_ncols=True)
    for job, res in run(jobs, args.executor, args.workers, args.ray_address):
        out.append((job, res))
        bar.set_postfix_str(job.get("label", ""))
        bar.update(1)
    bar.close()
    order = {id(j): i for i, j in enumerate(jobs)}
    out.sort(key=lambda jr: order.get(id(jr[0]), 0))
    return out


def reproduce(args: argparse.Namespace) -> int:
    """Plan the experiment's jobs, run those not done yet, render its figures and RESULTS.md section."""
    from uavnav.cli import print_json
    from uavnav.experiments import spec
    from uavnav.experiments.jobs import is_done, plan
    from uavnav.experiments.report import RENDERERS, update_results_md

    runs, out, results = _paths(args)
    if args.ray_address and args.executor != "ray":
        raise ValueError("--ray-address needs --executor ray")
    t0 = time.perf_counter()
    if args.name == "models":
        return _ship_models(args, runs)
    exp = spec.load(args.name, quick=args.quick)
    trains, evals = plan(exp, runs)
    reused = sum(is_done(j) for j in trains + evals)
    train_res = _execute(trains, args, f"{exp.name}: training")
    eval_res = _execute(evals, args, f"{exp.name}: evaluating")
    out.mkdir(parents=True, exist_ok=True)
    body = RENDERERS[exp.name](exp, train_res, eval_res, out)
    rel = os.path.relpath(out, results.parent)
    body = body.replace("(results/", f"({rel}/")
    command = f"uavnav reproduce {args.name}" + (" --quick" if args.quick else "")
    update_results_md(results, exp.name, exp.title, body, command)
    files = sorted(str(p) for p in out.glob(f"{exp.name}*"))
    summary = {"experiment": exp.name, "quick": args.quick, "executor": args.executor, "jobs": len(trains) + len(evals),
               "jobs_reused": reused, "wall_s": round(time.perf_counter() - t0, 1), "files": files,
               "results_md": str(results)}
    if not args.json:
        print(body)
        print(f"{exp.name}: {summary['jobs']} jobs ({reused} reused) in {summary['wall_s']} s -> {out}, {results}")
    print_json(summary) if args.json else None
    return 0


def _ship_models(args: argparse.Namespace, runs: Path) -> int:
    """Train (or reuse) the seed-0 runs of the mixed and fast grids and copy their models into models/."""
    from uavnav.cli import print_json
    from uavnav.experiments import spec
    from uavnav.experiments.jobs import plan

    jobs = []
    for name in MODEL_SOURCES:
        exp = spec.load(name, quick=args.quick)
        trains, _ = plan(exp, runs)
        jobs += [j for j in trains if j["seed"] == 0 and j["algo"] in SHIPPED]
    done = _execute(jobs, args, "models: training")
    dest_root = Path(args.out) if args.out else ROOT / "models" / ("quick" if args.quick else "")
    shipped = []
    from uavnav.agents import load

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
    summary = {"models": shipped}
    if not args.json:
        print("\n".join(shipped))
    print_json(summary) if args.json else None
    return 0


def demo(args: argparse.Namespace) -> int:
    """Evaluate the shipped Layered-RQN on mixed (Table 3 protocol) beside the planners; write demo.gif."""
    from uavnav.cli import print_json
    from uavnav.eval.commands import evaluate
    from uavnav.experiments.report import PAPER_TABLE3

    rows = []
    model = Path(args.model)
    entries: list[tuple[str, str | None, str | None]] = []
    if model.is_dir():
        entries.append(("layered-rqn (shipped)", str(model), None))
    elif args.model != str(paths.model_dir("layered-rqn-mixed")):    # given on the command line: an error
        raise ValueError(f"--model {args.model!r} is not a model directory"
                         + (" (it is a file)" if model.exists() else " (it does not exist)"))
    else:
        print(f"note: no model at {model}; showing the planners only", file=sys.stderr)
    entries += [("greedy", None, "greedy"), ("track", None, "track"), ("vo", None, "vo")]
    for label, m, p in entries:
        print(f"evaluating {label} on mixed, {args.episodes} episodes ...", file=sys.stderr, flush=True)
        s, _ = evaluate(m, p, "mixed", "validation", episodes=args.episodes, seed=0)
        rows.append((label, s))
    print("\nTable 3 protocol: mixed scenario, validation mode, target covered from frame 100\n")
    print(f"{'method':24s} {'SR':>6s} {'CN/ep':>7s} {'CN':>5s} {'MN/ep':>7s} {'PL (m)':>8s}")
    for label, s in rows:
        pl = s["path_length_mean"]
        print(f"{label:24s} {s['success_rate']:6.2f} {s['collisions_mean']:7.2f} {s['collisions_total']:5d} "
              f"{s['mutations_mean']:7.2f} {pl if pl is None else round(pl):>8}")
    p = PAPER_TABLE3["layered-rqn"]
    print(f"{'paper: Layered-RQN':24s} {p['success_rate']:6.2f} {p['collisions_mean']:7.2f}")
    from uavnav.cli import main as cli_main

    render_args = ["render", "--scenario", "mixed", "--seed", "1000000", "--out", args.out]
    render_args += ["--model", str(model)] if model.is_dir() else ["--policy", "vo"]
    cli_main(render_args)
    summary = {"results": {label: s for label, s in rows}, "gif": args.out}
    print_json(summary) if args.json else None
    return 0
