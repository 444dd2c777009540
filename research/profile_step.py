"""Where does an exported policy step spend its time at batch 1? onnxruntime's own profile, per node

    .venv/bin/python research/profile_step.py models/dqn-mixed [--onnx F] [--frames 1000] [--top 25] [--json]

Runs the bare ``InferenceSession.run`` (the options ``uavnav.deploy.policy.session_options`` gives, plus
onnxruntime's profiler) on the frames ``uavnav bench act`` times (the agent flying validation episodes of its
training scenario from seed 0, one env, each frame fed the agent's own state) and sums the profiler's per-node
kernel times over them, and counts the nodes of the optimised graph (at the top level, and with its ``If``/``Loop``
bodies). Prints, per frame on average: the whole ``run`` as the profiler saw it (``run_us``), the
time inside node kernels (``kernel_us``, top-level and subgraph nodes alike) and the rest (``between_us``: the
executor's own work between kernels, which grows with the node count), then the op types and the nodes that cost
most. The profiler adds its own cost to every node, so the figures are larger than ``bench act``'s; what they
give is where the time goes, not how much there is. ``--onnx``: a file exported from the model (default: export
it now). Needs torch, onnx and onnxruntime (``uavnav[deploy]``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path


def profile(model: str, onnx: str | None, frames: int) -> dict:
    """The summed profile (see the module doc): totals per frame and per-op / per-node microseconds per frame."""
    import onnx as onnx_lib
    import onnxruntime as ort

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents
    from uavnav.deploy.export import export_onnx
    from uavnav.deploy.graph_pass import count_nodes
    from uavnav.deploy.policy import session_options

    agent = agents.load(model)
    feeds, _, _ = _frames(agent, frames)
    with tempfile.TemporaryDirectory() as tmp:
        path = onnx or str(Path(tmp) / "step.onnx")
        if onnx is None:
            export_onnx(model, path, check=False)
        so = session_options()
        so.enable_profiling = True
        so.profile_file_prefix = str(Path(tmp) / "prof")
        so.optimized_model_filepath = str(Path(tmp) / "optimised.onnx")
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        graph = onnx_lib.load(str(Path(tmp) / "optimised.onnx")).graph
        present = {i.name for i in sess.get_inputs()}
        fs = [{k: v for k, v in f.items() if k in present} for f in feeds]
        outs = [o.name for o in sess.get_outputs()]
        for f in fs:
            sess.run(outs, f)
        events = json.loads(Path(sess.end_profiling()).read_text())
    return {**_summary(events, len(fs)), "top_level_nodes": len(graph.node), "nodes_with_branches": count_nodes(graph)}


def _summary(events: list[dict], n: int) -> dict:
    """Per-frame totals and per-op / per-node sums of the profiler's events."""
    run = sum(e["dur"] for e in events if e.get("cat") == "Session" and e.get("name") == "model_run")
    per_op: dict[str, float] = defaultdict(float)
    per_node: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)
    for e in events:
        if e.get("cat") != "Node" or not e.get("name", "").endswith("_kernel_time"):
            continue
        op = e.get("args", {}).get("op_name", "?")
        node = e["name"][: -len("_kernel_time")]
        per_op[op] += e["dur"]
        per_node[f"{op} {node}"] += e["dur"]
        calls[f"{op} {node}"] += 1
    kernel = sum(per_op.values())
    return {"frames": n, "run_us": round(run / n, 1), "kernel_us": round(kernel / n, 1),
            "between_us": round((run - kernel) / n, 1),
            "nodes_run_per_frame": round(sum(calls.values()) / n, 1),
            "per_op_us": {k: round(v / n, 2) for k, v in sorted(per_op.items(), key=lambda kv: -kv[1])},
            "per_node_us": {k: [round(v / n, 2), round(calls[k] / n, 3)]
                            for k, v in sorted(per_node.items(), key=lambda kv: -kv[1])}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a model directory (models/dqn-mixed)")
    ap.add_argument("--onnx", help="a file exported from the model (default: export it now)")
    ap.add_argument("--frames", type=int, default=1000, help="frames after bench act's 100 warm-up ones (default 1000)")
    ap.add_argument("--top", type=int, default=25, help="op types and nodes listed (default 25)")
    ap.add_argument("--json", action="store_true", help="print the whole summary as JSON")
    a = ap.parse_args(argv)
    if a.frames < 1 or a.top < 1:
        ap.error("--frames and --top must be >= 1")
    if a.onnx is not None and not Path(a.onnx).is_file():
        ap.error(f"--onnx {a.onnx!r}: no such file")
    s = profile(a.model, a.onnx, a.frames)
    if a.json:
        print(json.dumps(s))
        return 0
    print(f"{a.model}: {s['frames']} frames; per frame run {s['run_us']} us = kernels {s['kernel_us']} + between "
          f"{s['between_us']}; {s['nodes_run_per_frame']} nodes run; the optimised graph has {s['top_level_nodes']} "
          f"nodes at the top level, {s['nodes_with_branches']} with its If/Loop bodies")
    print("op types (us per frame):")
    for k, v in list(s["per_op_us"].items())[: a.top]:
        print(f"  {v:8.2f}  {k}")
    print("nodes (us per frame, runs per frame):")
    for k, (v, c) in list(s["per_node_us"].items())[: a.top]:
        print(f"  {v:8.2f}  {c:5.3f}  {k}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
