"""Does an onnxruntime session setting make the batched tracker's two graphs faster on an evaluation's frames?

    .venv/bin/python research/bench_tracker_options.py [MODEL_DIR] [--episodes 6] [--rounds 5] [--json]

Records the feeds of the first 1000 ``observe`` and ``predict`` calls of ``MODEL_DIR`` (default the shipped
``models/dqn-mixed``) flying ``--episodes`` validation episodes of ``mixed`` (one batch of that many worlds, the
way ``reproduce table3 --quick`` evaluates), then times the bare ``InferenceSession.run`` of both graphs on those
feeds for each session variant, interleaved in ``--rounds`` rounds so that machine load hits all alike:
``base`` (one thread each, onnxruntime's defaults: memory reuse on), ``no_mem_reuse`` (each tensor its own place in
the planned block: what :func:`uavnav.planners.tracker._build` sets), ``no_mem_pattern`` and ``priority_order``.
Prints microseconds per call (median over the rounds) and each variant's ratio to ``base``, whether its outputs
equal ``base``'s bit for bit, then one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = ("base", "no_mem_reuse", "no_mem_pattern", "priority_order")


def _record(model: str, episodes: int) -> tuple[Any, dict[str, list[dict]]]:
    """(the agent's tracker, {"observe": feeds, "predict": feeds}) of an evaluation of ``model``."""
    from uavnav import agents
    from uavnav.eval.runner import run_episodes

    agent = agents.load(model)
    tracker = agent.front_end()
    feeds: dict[str, list[dict]] = {"observe": [], "predict": []}

    class Recording:
        def __init__(self, session: Any, name: str) -> None:
            self.session, self.name = session, name

        def run(self, outputs: Any, feed: dict) -> Any:
            if len(feeds[self.name]) < 1000:
                feeds[self.name].append({k: np.array(v) for k, v in feed.items()})
            return self.session.run(outputs, feed)

    kept = tracker._observe, tracker._predict
    tracker._observe, tracker._predict = Recording(kept[0], "observe"), Recording(kept[1], "predict")
    try:
        run_episodes(agent, "mixed", mode="validation", episodes=episodes, seed=0)
    finally:
        tracker._observe, tracker._predict = kept
    return tracker, feeds


def _sessions(tracker: Any, variant: str) -> tuple[Any, Any]:
    import onnxruntime as ort

    from uavnav.planners.tracker import _graphs

    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    so.log_severity_level = 3
    so.enable_mem_reuse = variant != "no_mem_reuse"
    so.enable_mem_pattern = variant != "no_mem_pattern"
    if variant == "priority_order":
        so.execution_order = ort.ExecutionOrder.PRIORITY_BASED
    graphs = _graphs(tracker.planner, tracker.num_sectors, tracker.max_tracks)
    return tuple(ort.InferenceSession(g, so, providers=["CPUExecutionProvider"]) for g in graphs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default=str(ROOT / "models" / "dqn-mixed"), help="a model directory")
    ap.add_argument("--episodes", type=int, default=6, help="episodes flown, one batch (default 6)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.rounds < 1:
        ap.error("--episodes and --rounds must be >= 1")
    tracker, feeds = _record(a.model, a.episodes)
    sessions = {v: _sessions(tracker, v) for v in VARIANTS}
    times: dict[str, dict[str, list[float]]] = {v: {"observe": [], "predict": []} for v in VARIANTS}
    for _ in range(a.rounds):
        for v in VARIANTS:
            for part, session in zip(("observe", "predict"), sessions[v]):
                t0 = time.perf_counter()
                for f in feeds[part]:
                    session.run(None, f)
                times[v][part].append((time.perf_counter() - t0) / len(feeds[part]) * 1e6)
    same = {}
    for v in VARIANTS:
        same[v] = all(np.array_equal(x, y, equal_nan=True) for part, k in (("observe", 0), ("predict", 1))
                      for f in feeds[part][:200]
                      for x, y in zip(sessions["base"][k].run(None, f), sessions[v][k].run(None, f)))
    med = {v: {p: round(median(t), 1) for p, t in parts.items()} for v, parts in times.items()}
    res = {"model": a.model, "episodes": a.episodes, "calls": {p: len(f) for p, f in feeds.items()},
           "us_per_call": med, "ratio_to_base": {v: round((m["observe"] + m["predict"]) /
                                                          (med["base"]["observe"] + med["base"]["predict"]), 3)
                                                 for v, m in med.items()}, "same_outputs": same}
    for v in VARIANTS:
        print(f"{v:16s} observe {med[v]['observe']:7.1f} us  predict {med[v]['predict']:6.1f} us  "
              f"x{res['ratio_to_base'][v]}  same outputs: {same[v]}")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
