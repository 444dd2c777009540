"""Where `uavnav reproduce table3 --quick`'s wall time goes: the whole run, each job, the failure gallery's parts.

    .venv/bin/python research/reproduce_jobs.py [--repeats 3] [--checkout DIR] [--json]

Runs ``uavnav reproduce table3 --quick --json`` ``--repeats`` times from an empty runs folder, each in a fresh
process (``--checkout``: another checkout's uavnav, e.g. a git worktree of an older commit, through
``PYTHONPATH``), and reads what every job recorded of itself: an evaluation's ``wall_s`` (its episodes), a training
run's ``wall_s_this_session`` (``done.json``). Then, in one more process (warm, alone), it times the failure
gallery's job again, split into its parts: the re-flights (:func:`uavnav.experiments.report.fly_failures` without
the GIF), the GIF (``uavnav.sim.render.save_animation``) and the grid the report draws
(:func:`uavnav.experiments.report.finish_figure`). Prints the medians: the process's wall time, the sum of the
jobs' own times by kind (what the two workers share), the largest jobs, and the gallery's parts; then one JSON
object with every run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "research"))
from latency_table import _commit, _machine  # noqa: E402


def _env(checkout: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(checkout / "src"))


def _run(runs: Path, checkout: Path) -> float:
    """The wall time of one ``reproduce table3 --quick`` into ``runs`` (empty), in a fresh process."""
    cmd = [sys.executable, "-c", "import sys; from uavnav.cli import main; sys.exit(main())", "reproduce",
           "table3", "--quick", "--runs", str(runs / "runs"), "--out", str(runs / "fig"), "--results",
           str(runs / "RESULTS.md"), "--json"]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=checkout, env=_env(checkout), capture_output=True, text=True, check=True)
    return time.perf_counter() - t0


def _jobs(runs: Path) -> dict[str, float]:
    """{job label: the seconds the job recorded of itself} of a finished run."""
    out = {}
    for f in (runs / "runs" / "eval").glob("*.json"):
        r = json.loads(f.read_text())
        out[r["job"]["label"]] = r["wall_s"]
    for f in (runs / "runs" / "train").glob("*/*/done.json"):
        r = json.loads(f.read_text())
        out[f"train {r['algo']} s{r['seed']}"] = r["wall_s_this_session"]
    return out


def _gallery(runs: Path, out: Path) -> dict[str, float]:
    """The failure gallery of the run's Layered-RQN evaluation, timed in parts (a second pass, warm)."""
    from uavnav.experiments import report
    from uavnav.sim import render

    path = next(f for f in (runs / "runs" / "eval").glob("*.json")
                if json.loads(f.read_text())["job"]["label"].startswith("eval layered-rqn s0"))
    job = {"kind": "figure", "figure": "failures", "eval": str(path), "method": "layered-rqn", "out": str(out),
           "label": "gallery"}
    report.figure_job(job)                                     # warm: the model, the tracker, the font
    saved = render.save_animation
    gif = []

    def timed(frames, where, fps=20):
        t = time.perf_counter()
        saved(frames, where, fps)
        gif.append(time.perf_counter() - t)

    render.save_animation = timed
    try:
        t0 = time.perf_counter()
        res = report.figure_job(job)
        whole = time.perf_counter() - t0
    finally:
        render.save_animation = saved
    t1 = time.perf_counter()
    report.finish_figure(res)
    return {"figure_job": round(whole, 3), "refly_and_tiles": round(whole - gif[0], 3), "gif": round(gif[0], 3),
            "grid": round(time.perf_counter() - t1, 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs from an empty folder (default 3)")
    ap.add_argument("--checkout", type=Path, default=ROOT, help="the checkout whose uavnav runs (default this one)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--gallery-of", type=Path, default=None, help=argparse.SUPPRESS)   # the gallery's own process
    a = ap.parse_args(argv)
    if a.gallery_of is not None:
        print(json.dumps(_gallery(a.gallery_of, a.gallery_of / "gallery")))
        return 0
    if a.repeats < 1:
        ap.error("--repeats must be >= 1")
    checkout = a.checkout.resolve()
    walls, jobs, gallery = [], [], {}
    for k in range(a.repeats):
        with tempfile.TemporaryDirectory() as d:
            walls.append(round(_run(Path(d), checkout), 2))
            jobs.append(_jobs(Path(d)))
            if k == a.repeats - 1:
                out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--gallery-of", d],
                                     cwd=checkout, env=_env(checkout), capture_output=True, text=True, check=True)
                gallery = json.loads(out.stdout.strip().splitlines()[-1])
    labels = sorted(set().union(*jobs))
    med = {lab: round(median(j.get(lab, 0.0) for j in jobs), 3) for lab in labels}
    kinds: dict[str, float] = {}
    for lab, s in med.items():
        kinds[lab.split()[0]] = round(kinds.get(lab.split()[0], 0.0) + s, 3)
    commit = _commit() if checkout == ROOT else subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=checkout, capture_output=True, text=True).stdout.strip()
    res: dict[str, Any] = {"date": datetime.date.today().isoformat(), "machine": _machine(), "commit": commit,
                           "checkout": str(checkout),
                           "wall_s": walls, "wall_s_median": median(walls), "jobs_s_median": med,
                           "jobs_s_by_kind": kinds, "jobs_s_total": round(sum(med.values()), 3), "gallery": gallery}
    print(f"reproduce table3 --quick: {res['wall_s_median']} s (median of {a.repeats}: {walls}); the jobs' own "
          f"times {res['jobs_s_total']} s ({', '.join(f'{k} {v} s' for k, v in kinds.items())})")
    for lab, s in sorted(med.items(), key=lambda kv: -kv[1])[:8]:
        print(f"  {lab:32s} {s:6.3f} s")
    print(f"  gallery (warm, alone): {gallery}")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
