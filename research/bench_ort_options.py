"""Does any onnxruntime session setting make the exported policy step faster at batch 1?

    .venv/bin/python research/bench_ort_options.py models/layered-rqn-mixed [--frames 1000] [--rounds 3] [--json]

Exports the model (``uavnav export``), records the agent flying validation episodes of its training scenario
(one env), and times the bare ``InferenceSession.run`` on those frames (state carried through the graph,
reset at episode starts) for each session variant, interleaved in ``--rounds`` rounds so that machine load
hits all alike: ``base`` (``uavnav.deploy.policy.session_options``: one intra-op thread, sequential, every
graph optimisation), ``static_batch`` (the symbolic batch axis fixed to 1, so shapes are known ahead),
``no_arena`` (no CPU memory arena), ``no_spinning`` (intra-op threads do not spin), ``extended`` and
``basic`` (lower graph optimisation levels), ``no_mem_pattern`` (onnxruntime's memory planning off),
``mem_reuse`` (tensors sharing memory, onnxruntime's own default: ``session_options`` turns it off),
``denormal_zero`` (denormals flushed to zero), ``no_prepacking`` (weights not pre-packed), ``priority_order``
(onnxruntime's ``PRIORITY_BASED`` node order; ``MEMORY_EFFICIENT`` needs a training build),
``two_threads`` (two intra-op threads: this box's two cores), ``parallel`` (onnxruntime's parallel executor),
``no_arena_mem_reuse``, ``no_arena_static``, ``no_arena_static_mem_reuse`` (combinations).
p50 and p99 in microseconds, and ``nodes``: the graph's node count after onnxruntime's optimisation.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _variants(ort, path: str) -> dict:
    from uavnav.deploy.policy import session_options

    def make(**kw):
        so = session_options()
        if "level" in kw:
            so.graph_optimization_level = kw["level"]
        if kw.get("static"):
            so.add_free_dimension_override_by_name("batch", 1)
        if kw.get("no_arena"):
            so.enable_cpu_mem_arena = False
        if kw.get("no_spin"):
            so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        for key, value in kw.get("entries", ()):
            so.add_session_config_entry(key, value)
        for key, value in kw.get("attrs", ()):
            setattr(so, key, value)
        return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])

    lv = ort.GraphOptimizationLevel
    return {"base": make(), "static_batch": make(static=True), "no_arena": make(no_arena=True),
            "no_spinning": make(no_spin=True), "extended": make(level=lv.ORT_ENABLE_EXTENDED),
            "basic": make(level=lv.ORT_ENABLE_BASIC),
            "no_mem_pattern": make(attrs=[("enable_mem_pattern", False)]),
            "mem_reuse": make(attrs=[("enable_mem_reuse", True)]),
            "denormal_zero": make(entries=[("session.set_denormal_as_zero", "1")]),
            "no_prepacking": make(entries=[("session.disable_prepacking", "1")]),
            "priority_order": make(attrs=[("execution_order", ort.ExecutionOrder.PRIORITY_BASED)]),
            "two_threads": make(attrs=[("intra_op_num_threads", 2)]),
            "parallel": make(attrs=[("execution_mode", ort.ExecutionMode.ORT_PARALLEL)]),
            "no_arena_mem_reuse": make(no_arena=True, attrs=[("enable_mem_reuse", True)]),
            "no_arena_static": make(no_arena=True, static=True),
            "no_arena_static_mem_reuse": make(no_arena=True, static=True, attrs=[("enable_mem_reuse", True)])}


def _nodes(ort, path: str, optimised: Path) -> int:
    """How many nodes the default session keeps after onnxruntime's graph optimisation (the saved optimised model)."""
    import onnx

    from uavnav.deploy.policy import session_options

    so = session_options()
    so.optimized_model_filepath = str(optimised)
    ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    return len(onnx.load(str(optimised)).graph.node)


def _run(sess, pol, xs: np.ndarray, starts: np.ndarray, state: dict | None = None) -> tuple[np.ndarray, dict]:
    """(nanoseconds of each run, the state after the last): from ``state`` (None: the episode-start state)."""
    names = [o.name for o in sess.get_outputs()]
    nxt = [(names.index(s["next"]), s["name"]) for s in pol.states]
    state = pol.initial_state(1) if state is None else state
    out = np.empty(len(xs), dtype=np.int64)
    for t in range(len(xs)):
        if starts[t].any():
            state = pol.reset_state(state, starts[t])
        feed = {"obs": xs[t], **state}
        t0 = time.perf_counter_ns()
        res = sess.run(names, feed)
        out[t] = time.perf_counter_ns() - t0
        state = {k: res[i] for i, k in nxt}
    return out, state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a model directory, e.g. models/layered-rqn-mixed")
    ap.add_argument("--frames", type=int, default=1000, help="timed frames per variant and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    import gc

    import onnxruntime as ort

    from uavnav import agents
    from uavnav.deploy.bench import _record
    from uavnav.deploy.export import export_onnx
    from uavnav.deploy.policy import OnnxPolicy

    agent = agents.load(a.model)
    warm = 200
    xs, st = _record(agent, agent.spec.scenario or "mixed", 1, warm + a.frames, 0)
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "policy.onnx")
        export_onnx(a.model, path, check=False)
        pol = OnnxPolicy(path)
        nodes = _nodes(ort, path, Path(tmp) / "optimised.onnx")
        sessions = _variants(ort, path)
        # every round flies on from the state the warm-up frames leave (not an episode start: bench act's rounds fly on)
        at = {k: _run(s, pol, xs[:warm], st[:warm])[1] for k, s in sessions.items()}
        times: dict[str, list] = {k: [] for k in sessions}
        gc.disable()
        try:
            for _ in range(a.rounds):
                for k, s in sessions.items():
                    times[k].append(_run(s, pol, xs[warm:], st[warm:], at[k])[0])
        finally:
            gc.enable()
    out = {"model": a.model, "frames": a.frames, "rounds": a.rounds, "onnxruntime": ort.__version__,
           "nodes": nodes}
    for k, v in times.items():
        us = np.concatenate(v) / 1e3
        out[k] = {"us_p50": round(float(np.median(us)), 1), "us_p99": round(float(np.percentile(us, 99)), 1)}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{nodes} nodes after onnxruntime's graph optimisation")
        for k in sessions:
            print(f"{k:14s} p50 {out[k]['us_p50']:8.1f} us   p99 {out[k]['us_p99']:8.1f} us")


if __name__ == "__main__":
    main()
