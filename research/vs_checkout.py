"""This checkout against another one, timed one after the other in one run: an evaluation and `reproduce --quick`.

    git worktree add /tmp/base 98a34ee
    .venv/bin/python research/vs_checkout.py /tmp/base [--repeats 3] [--episodes 60]
        [--reproduce [--reproduce-repeats 3]] [--out runs.json]

Each command runs in a fresh process with ``PYTHONPATH`` set to the checkout's ``src`` (so the same venv imports
that checkout's uavnav), the two checkouts alternating, ``--repeats`` times:

- ``uavnav evaluate --policy track --scenario mixed --mode validation --episodes E --seed 0 --json``: the
  evaluation's own ``wall_s`` (from the first reset to the last episode's end) and the process's wall time;
- with ``--models E``: ``uavnav evaluate --model models/M --scenario S --episodes E --seed 0 --json`` for every
  shipped model (S: its training scenario, the name's last part), once per checkout: whether both fly the same
  episodes (every figure both summaries report, but the clocks);
- with ``--reproduce``: ``uavnav reproduce table3 --quick --runs R --out O --results F`` from an empty ``R``
  (``--reproduce-repeats`` times per checkout, default once, the checkouts alternating), its wall time (the
  median; every run under ``reproduce_runs``).

Prints the medians, the ratios (other / this) and whether both evaluations flew alike (the same success rate
and mean path length), then one JSON object with every run.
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


def _run(checkout: Path, args: list[str]) -> tuple[float, str]:
    """(wall seconds, stdout) of ``uavnav ARGS`` with ``checkout``'s uavnav."""
    env = dict(os.environ, PYTHONPATH=str(checkout / "src"))
    cmd = [sys.executable, "-c", "import sys; from uavnav.cli import main; sys.exit(main())", *args]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True, check=True).stdout
    return time.perf_counter() - t0, out


def _evaluate(checkout: Path, episodes: int) -> dict[str, Any]:
    wall, out = _run(checkout, ["evaluate", "--policy", "track", "--scenario", "mixed", "--mode", "validation",
                                "--episodes", str(episodes), "--seed", "0", "--json"])
    s = json.loads(out.strip().splitlines()[-1])
    return {"process_s": round(wall, 3), "wall_s": s["wall_s"], "success_rate": s["success_rate"],
            "path_length": s.get("path_length_mean", s.get("path_length"))}


CLOCKS = ("wall_s", "episodes_per_s")


def _models(checkout: Path, episodes: int) -> dict[str, dict]:
    out = {}
    for m in sorted(p.name for p in (ROOT / "models").iterdir() if (p / "config.json").exists()):
        _, text = _run(checkout, ["evaluate", "--model", str(ROOT / "models" / m), "--scenario", m.rsplit("-", 1)[1],
                                  "--episodes", str(episodes), "--seed", "0", "--json"])
        out[m] = {k: v for k, v in json.loads(text.strip().splitlines()[-1]).items() if k not in CLOCKS}
    return out


def _same(this: dict, other: dict) -> dict:
    """Whether two summaries of one model's evaluation agree on every figure both report (a key only one checkout
    reports, such as a newer summary's ``uses_shared``, is listed, not compared)."""
    both = sorted(set(this) & set(other))
    return {"same": all(this[k] == other[k] for k in both), "success_rate": this["success_rate"],
            "other_success_rate": other["success_rate"], "only_one": sorted(set(this) ^ set(other))}


def _reproduce(checkout: Path) -> float:
    with tempfile.TemporaryDirectory() as d:
        wall, _ = _run(checkout, ["reproduce", "table3", "--quick", "--runs", f"{d}/runs", "--out", f"{d}/fig",
                                  "--results", f"{d}/RESULTS.md"])
    return round(wall, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout's root (e.g. a git worktree of an older commit)")
    ap.add_argument("--repeats", type=int, default=3, help="evaluations per checkout, alternating (default 3)")
    ap.add_argument("--episodes", type=int, default=60, help="episodes of each evaluation (default 60)")
    ap.add_argument("--models", type=int, default=0, metavar="E", help="also fly every shipped model E episodes")
    ap.add_argument("--reproduce", action="store_true", help="also time reproduce table3 --quick once per checkout")
    ap.add_argument("--reproduce-repeats", type=int, default=1, metavar="R",
                    help="with --reproduce: this many runs per checkout, alternating (default 1)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON to this file")
    a = ap.parse_args(argv)
    sides = {"this": ROOT, "other": a.other.resolve()}
    res: dict[str, Any] = {"date": datetime.date.today().isoformat(), "machine": _machine(), "commit": _commit(),
                           "other": str(sides["other"]), "evaluate": {"this": [], "other": []}, "reproduce": {}}
    for _ in range(a.repeats):
        for side, path in sides.items():
            res["evaluate"][side].append(_evaluate(path, a.episodes))
    if a.models:
        flown = {side: _models(path, a.models) for side, path in sides.items()}
        res["models"] = {m: _same(flown["this"][m], flown["other"][m]) for m in flown["this"]}
        for m, r in res["models"].items():
            print(f"{m}: same episodes {r['same']} (SR {r['success_rate']} / {r['other_success_rate']})")
    if a.reproduce:
        runs: dict[str, list[float]] = {side: [] for side in sides}
        for _ in range(a.reproduce_repeats):
            for side, path in sides.items():
                runs[side].append(_reproduce(path))
        res["reproduce"] = {side: median(r) for side, r in runs.items()}
        res["reproduce_runs"] = runs
    med = {side: {k: median(r[k] for r in runs) for k in ("wall_s", "process_s")}
           for side, runs in res["evaluate"].items()}
    res["median"] = med
    res["evaluate_ratio"] = round(med["other"]["wall_s"] / med["this"]["wall_s"], 2)
    res["evaluate_process_ratio"] = round(med["other"]["process_s"] / med["this"]["process_s"], 2)
    res["same_episodes"] = all(r["success_rate"] == res["evaluate"]["other"][0]["success_rate"]
                               and r["path_length"] == res["evaluate"]["other"][0]["path_length"]
                               for r in res["evaluate"]["this"])
    if a.reproduce:
        res["reproduce_ratio"] = round(res["reproduce"]["other"] / res["reproduce"]["this"], 2)
    print(f"evaluate ({a.episodes} episodes, median of {a.repeats}): this {med['this']['wall_s']} s, other "
          f"{med['other']['wall_s']} s: {res['evaluate_ratio']}x (whole process {res['evaluate_process_ratio']}x); "
          f"same episodes: {res['same_episodes']}")
    if a.reproduce:
        print(f"reproduce table3 --quick (median of {a.reproduce_repeats}): this {res['reproduce']['this']} s, "
              f"other {res['reproduce']['other']} s: {res['reproduce_ratio']}x")
    if a.out:
        a.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
