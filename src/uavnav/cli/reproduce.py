"""`uavnav reproduce NAME` (the paper's experiments) and `uavnav demo` (the main job)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from uavnav import paths
from uavnav.cli.common import positive_int, print_json
from uavnav.experiments.reproduce import NAMES, default_paths


def register(sub: Any, bench_sub: Any) -> None:
    """Add `reproduce` and `demo`."""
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


def reproduce(args: argparse.Namespace) -> int:
    """Handler of `uavnav reproduce`: :func:`uavnav.api.reproduce`, then the section and where it went."""
    from uavnav import api

    summary = api.reproduce(args.name, executor=args.executor, workers=args.workers, ray_address=args.ray_address,
                            quick=args.quick, runs=args.runs, out=args.out, results=args.results)
    if args.json:
        print_json(summary)
    elif args.name == "models":
        print(summary["section"])
    else:
        _, out, _ = default_paths(args.quick, args.runs, args.out, args.results)
        print(summary["section"])
        print(f"{summary['experiment']}: {summary['jobs']} jobs ({summary['jobs_reused']} reused) in "
              f"{summary['wall_s']} s -> {out}, {summary['results_md']}")
    return 0


def demo(args: argparse.Namespace) -> int:
    """Evaluate the shipped Layered-RQN on mixed (Table 3 protocol) beside the planners; write demo.gif."""
    from uavnav import api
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
        rows.append((label, api.evaluate(m, p, "mixed", mode="validation", episodes=args.episodes, seed=0)))
    print("\nTable 3 protocol: mixed scenario, validation mode, target covered from frame 100\n")
    print(f"{'method':24s} {'SR':>6s} {'CN/ep':>7s} {'CN':>5s} {'MN/ep':>7s} {'PL (m)':>8s}")
    for label, s in rows:
        pl = s["path_length_mean"]
        print(f"{label:24s} {s['success_rate']:6.2f} {s['collisions_mean']:7.2f} {s['collisions_total']:5d} "
              f"{s['mutations_mean']:7.2f} {pl if pl is None else round(pl):>8}")
    p = PAPER_TABLE3["layered-rqn"]
    print(f"{'paper: Layered-RQN':24s} {p['success_rate']:6.2f} {p['collisions_mean']:7.2f}")
    from uavnav.cli.main import main as cli_main

    render_args = ["render", "--scenario", "mixed", "--seed", "1000000", "--out", args.out]
    render_args += ["--model", str(model)] if model.is_dir() else ["--policy", "vo"]
    cli_main(render_args)
    summary = {"results": {label: s for label, s in rows}, "gif": args.out}
    print_json(summary) if args.json else None
    return 0
