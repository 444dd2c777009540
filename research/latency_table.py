"""docs/deploy.md's latency table: `uavnav bench act` run several times over the shipped models, medians per model.

    .venv/bin/python research/latency_table.py [MODEL_DIR ...] [--repeats 3] [--steps 2000] [--out runs.json]
    .venv/bin/python research/latency_table.py --from runs.json

Runs ``uavnav bench act --model M --steps STEPS --realtime --json`` for every model (default: every directory
under models/), the models one after the other, the whole sweep ``--repeats`` times, each run in its own process
(each exports its model afresh). Prints a markdown table of each figure's median over the repeats (torch and
ONNX ``act`` p50 / p99 at batch 1, ``ratio``, ``round_ratio_median``, env-steps/s at batch 256) and then one JSON
object with the medians, every run's figures, the machine, the date and the commit. ``--out`` writes that JSON
to a file as each run ends (so a long sweep can be read while it runs); ``--from`` renders a saved one again.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
from pathlib import Path
from statistics import median
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

FIGURES = ("torch_us_p50", "torch_us_p99", "onnx_us_p50", "onnx_us_p99", "ratio", "round_ratio_median",
           "torch_batch256_steps_per_s", "onnx_batch256_steps_per_s", "batch256_ratio")


def _bench(model: Path, steps: int) -> dict[str, Any]:
    """One ``uavnav bench act --json`` run of ``model`` in a fresh process: its JSON object."""
    cmd = [sys.executable, "-c", "import sys; from uavnav.cli import main; sys.exit(main())",
           "bench", "act", "--model", str(model), "--steps", str(steps), "--realtime", "--json"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _machine() -> str:
    """The CPU's model name and count, as /proc/cpuinfo and os.cpu_count give them."""
    import os

    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.machine()}, {name}, {os.cpu_count()} CPUs"


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def medians(runs: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, float]]:
    """Per model, each figure's median over its runs."""
    return {m: {k: round(float(median(r[k] for r in rs)), 3) for k in FIGURES if all(k in r for r in rs)}
            for m, rs in runs.items() if rs}


def table(med: dict[str, dict[str, float]], n_runs: dict[str, int]) -> str:
    """The markdown table of the medians."""
    def n(x: float) -> str:
        return f"{x:,.0f}"

    lines = ["| model | runs | torch p50 / p99, us | ONNX `act` p50 / p99, us | ratio | `round_ratio_median` "
             "| batch 256, env-steps/s: torch / ONNX |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for m, f in med.items():
        lines.append(f"| {m} | {n_runs[m]} | {n(f['torch_us_p50'])} / {n(f['torch_us_p99'])} "
                     f"| {n(f['onnx_us_p50'])} / {n(f['onnx_us_p99'])} | {f['ratio']:.3f} "
                     f"| {f['round_ratio_median']:.3f} "
                     f"| {n(f['torch_batch256_steps_per_s'])} / {n(f['onnx_batch256_steps_per_s'])} |")
    return "\n".join(lines)


def sweep(models: list[Path], repeats: int, steps: int, out: Path | None) -> dict[str, Any]:
    """Every model ``repeats`` times (the models in turn, then again): the record ``--out`` holds."""
    rec: dict[str, Any] = {"command": f"uavnav bench act --model M --steps {steps} --realtime --json",
                           "repeats": repeats, "machine": _machine(), "commit": _commit(),
                           "started": datetime.datetime.now().isoformat(timespec="seconds"),
                           "runs": {m.name: [] for m in models}}
    for i in range(repeats):
        for m in models:
            res = _bench(m, steps)
            rec["runs"][m.name].append(res)
            print(f"[{i + 1}/{repeats}] {m.name}: ratio {res['ratio']}, onnx p50 {res['onnx_us_p50']} us, "
                  f"load {res.get('loadavg_1min_at_start')}", file=sys.stderr, flush=True)
            if out is not None:
                out.write_text(json.dumps(rec, indent=1))
    rec["finished"] = datetime.datetime.now().isoformat(timespec="seconds")
    if out is not None:
        out.write_text(json.dumps(rec, indent=1))
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", help="model directories (default: every directory under models/)")
    ap.add_argument("--repeats", type=int, default=3, help="sweeps over the models (default 3)")
    ap.add_argument("--steps", type=int, default=2000, help="bench act's --steps (default 2000)")
    ap.add_argument("--out", type=Path, help="write the record (every run's JSON) here as the sweep goes")
    ap.add_argument("--from", dest="src", type=Path, help="render a record written by --out; run nothing")
    args = ap.parse_args(argv)
    if args.src is not None:
        rec = json.loads(args.src.read_text())
    else:
        models = [Path(m) for m in args.models] or sorted(p for p in (ROOT / "models").iterdir() if p.is_dir())
        rec = sweep(models, args.repeats, args.steps, args.out)
    runs = rec["runs"]
    med = medians(runs)
    print(f"{rec['command']}, {rec['repeats']} sweeps, {rec['machine']}, commit {rec['commit']}, "
          f"{rec['started']} - {rec.get('finished')}")
    print(table(med, {m: len(rs) for m, rs in runs.items()}))
    print(json.dumps({"medians": med, "machine": rec["machine"], "commit": rec["commit"],
                      "started": rec["started"], "finished": rec.get("finished"), "command": rec["command"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
