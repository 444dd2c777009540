"""What the output pool buys at batch 1: ``OnnxPolicy.act`` with and without it, and the bare session

    .venv/bin/python research/bench_onnx_act.py [--model models/drqn-mixed] [--steps 2000] [--rounds 4] [--json]

Exports the model, records the agent flying the frames ``uavnav bench act`` times (its training scenario's
validation episodes from seed 0, one env, 100 warm-up frames), and times on them, interleaved in ``--rounds``
rounds in one process with the garbage collector paused: ``pooled`` (``OnnxPolicy.act`` as it runs: outputs
written into arrays bound once, ``uavnav.deploy.policy._Pool``), ``plain`` (the same ``act`` with the pool off:
every call an ``InferenceSession.run`` that allocates its outputs) and ``session`` (the bare
``InferenceSession.run``, no checks), each with its own session of the same file. p50 and p99 in microseconds.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="models/drqn-mixed", help="a shipped model directory")
    ap.add_argument("--steps", type=int, default=2000, help="timed frames (default 2000, as bench act)")
    ap.add_argument("--rounds", type=int, default=4, help="interleaved rounds (default 4)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.steps < a.rounds or a.rounds < 1:
        ap.error("--rounds must be >= 1 and --steps >= --rounds")
    from uavnav import agents
    from uavnav.agents.base import torch_threads
    from uavnav.deploy.bench import _record, _time_calls, _time_session
    from uavnav.deploy.export import export_onnx
    from uavnav.deploy.policy import OnnxPolicy

    agent = agents.load(a.model)
    torch_threads(int(agent.config.torch_threads))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.onnx"
        export_onnx(a.model, path, check=False)
        pooled, plain, bare = OnnxPolicy(path), OnnxPolicy(path), OnnxPolicy(path)
        plain._poolable = False
        xs, st = _record(agent, agent.spec.scenario or "mixed", 1, 100 + a.steps, 0)
        # each variant flies the frames as one flight: a round goes on from the state the last one left
        runs = {"pooled": lambda i, s: _time_calls(pooled, xs[i], st[i], s),
                "plain": lambda i, s: _time_calls(plain, xs[i], st[i], s),
                "session": lambda i, s: _time_session(bare, xs[i, 0], st[i], s)}
        state = {k: run(np.arange(100), None)[1] for k, run in runs.items()}
        times: dict = {k: [] for k in runs}
        gc.disable()
        try:
            for idx in np.array_split(np.arange(100, 100 + a.steps), a.rounds):
                for k, run in runs.items():
                    ns, state[k] = run(idx, state[k])
                    times[k].append(ns)
        finally:
            gc.enable()
    out = {"model": a.model, "steps": a.steps, "rounds": a.rounds}
    for k, v in times.items():
        us = np.concatenate(v) / 1e3
        out[k] = {"us_p50": round(float(np.median(us)), 1), "us_p99": round(float(np.percentile(us, 99)), 1)}
        print(f"{k:8s} batch 1 p50 {out[k]['us_p50']:7.1f} us  p99 {out[k]['us_p99']:7.1f} us")
    out["pooled_over_plain"] = round(out["pooled"]["us_p50"] / out["plain"]["us_p50"], 3)
    print(f"pooled / plain: {out['pooled_over_plain']}")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
