"""The README's speed table: `uavnav bench env`, `bench train --vs-sb3` for every algorithm, `bench eval`, one run.

    .venv/bin/python research/speed_table.py [--steps 10000] [--scenario mixed] [--episodes 60] [--out runs.json]
    .venv/bin/python research/speed_table.py --from runs.json

Runs, one after the other, each in its own process: ``uavnav bench env --num-envs 256 --steps 200 --json``;
``uavnav bench train --algo A --scenario S --steps STEPS --vs-sb3 --json`` for dqn, ddqn, dpqn, drqn and
layered-rqn with their default configs (SB3's DQN timed in the same process, right after ours), and ``uavnav bench
train --algo dqn --steps 20000 --vs-sb3 --json`` (its own scenario, ``convergence``); ``uavnav bench
eval --policy track`` and ``--model models/layered-rqn-mixed`` over ``--episodes`` validation episodes of
``mixed``. Prints a markdown table, then one JSON object with every run's figures, the machine, the date and the
commit (``--out`` also writes it to a file; ``--from`` renders a saved one again).
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "research"))
from latency_table import _commit, _machine  # noqa: E402

ALGOS = ("dqn", "ddqn", "dpqn", "drqn", "layered-rqn")


def _cli(*args: str) -> dict[str, Any]:
    """One ``uavnav ... --json`` run in a fresh process: its last JSON line."""
    cmd = [sys.executable, "-c", "import sys; from uavnav.cli import main; sys.exit(main())", *args, "--json"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def measure(steps: int, scenario: str, episodes: int, out: Path | None) -> dict[str, Any]:
    """Every figure of the table (see the module docstring), written to ``out`` as each run ends."""
    res: dict[str, Any] = {"date": datetime.date.today().isoformat(), "machine": _machine(), "commit": _commit(),
                           "steps": steps, "scenario": scenario, "episodes": episodes, "train": {}, "eval": {}}

    def save() -> None:
        if out is not None:
            out.write_text(json.dumps(res, indent=1))

    res["env"] = _cli("bench", "env", "--num-envs", "256", "--steps", "200")
    save()
    for algo in ALGOS:
        res["train"][algo] = _cli("bench", "train", "--algo", algo, "--scenario", scenario, "--steps", str(steps),
                                  "--vs-sb3")
        r = res["train"][algo]
        print(f"train {algo}: {r['ours_steps_per_s']} env-steps/s, ratio {r['ratio']}", file=sys.stderr)
        save()
    res["train_dqn_20000"] = _cli("bench", "train", "--algo", "dqn", "--steps", "20000", "--vs-sb3")
    save()
    evals = (("track", ("--policy", "track")), ("layered-rqn-mixed", ("--model", "models/layered-rqn-mixed")))
    for name, flag in evals:
        res["eval"][name] = _cli("bench", "eval", *flag, "--scenario", "mixed", "--episodes", str(episodes))
        save()
    return res


def table(res: dict[str, Any]) -> str:
    """The markdown table of a :func:`measure` result."""
    env = res["env"]
    lines = ["| what | ours | reference | ratio |", "| --- | --- | --- | --- |",
             f"| `bench env`: 256 `mixed` worlds, env-steps/s | {env['batched_steps_per_s']:,.0f} | "
             f"{env['sync_vector_steps_per_s']:,.0f} (Gymnasium `SyncVectorEnv`) | {env['ratio']:.1f}x |"]
    for algo, r in res["train"].items():
        lines.append(f"| `bench train --algo {algo} --scenario {res['scenario']}`, env-steps/s | "
                     f"{r['ours_steps_per_s']:,.0f} | {r['sb3_steps_per_s']:,.0f} (SB3 DQN) | {r['ratio']:.2f}x |")
    r = res.get("train_dqn_20000")
    if r is not None:
        lines.append(f"| `bench train --algo dqn --steps 20000` (`{r['scenario']}`), env-steps/s | "
                     f"{r['ours_steps_per_s']:,.0f} | {r['sb3_steps_per_s']:,.0f} (SB3 DQN) | {r['ratio']:.2f}x |")
    for name, r in res["eval"].items():
        lines.append(f"| `bench eval` {name}, {r['episodes']} `mixed` episodes | {r['episodes_per_s']:.1f} "
                     f"episodes/s, {r['frames_per_s']:,.0f} frames/s | | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000, help="env-steps of each training bench (default 10000)")
    ap.add_argument("--scenario", default="mixed", help="the training benches' scenario (default mixed)")
    ap.add_argument("--episodes", type=int, default=60, help="episodes of each evaluation bench (default 60)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON to this file")
    ap.add_argument("--from", dest="source", type=Path, default=None, help="render a saved JSON instead")
    a = ap.parse_args(argv)
    res = json.loads(a.source.read_text()) if a.source else measure(a.steps, a.scenario, a.episodes, a.out)
    print(table(res))
    print(f"\n{res['date']}, {res['machine']}, commit {res['commit']}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
