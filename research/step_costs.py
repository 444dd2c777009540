"""Where does the exported step's batch-1 time go, node by node and ``If`` by ``If``?

    .venv/bin/python research/step_costs.py models/dqn-fast [--frames 1500] [--rounds 3] [--top 30] [--json]
        [--onnx F] [--skip-nodes] [--skip-ifs]

Two measurements on the graph onnxruntime runs (the model exported now, or ``--onnx``, optimised with
``uavnav.deploy.policy.session_options``), on the frames ``uavnav bench act`` times (the agent flying validation
episodes of its training scenario from seed 0, one env, each frame fed the agent's own recorded state):

- ``nodes``: what each top-level node costs beyond an ``Identity`` at its real shapes and values: for one recorded
  frame with two or more tracks, a graph of 30 copies of the node reading that frame's values (graph optimisations
  off, outputs joined by one ``Concat``) against 30 ``Identity`` nodes of its output, the difference per copy, the
  smaller of two tries. A node alone, hot in the caches, is cheaper than in the step, so the figures rank the nodes
  and shapes rather than add up to the step's time (the clearance's ``d0 - u w``, its tracks the innermost axis,
  at 1.5-3.5 us beyond an ``Identity`` led to the (N, K, 2, H, 16) layout, where it is 0.3).
- ``ifs``: for each top-level ``If``, the step with that ``If`` replaced by its ``else`` branch's nodes (the frames
  that need the ``then`` branch then get wrong outputs: a timing stand-in only), timed against the step itself,
  the two alternating frame by frame (which one first alternating too), each frame at its fastest of ``--rounds``;
  per pair kind (the tracks and detections the frame has, each counted up to 3) the median saving in us, and the
  saving of the whole median. Where the ``then`` branch is rarely needed the saving is what the ``If`` itself
  costs with its condition; where it often is, what the branch costs the frames that take it.

- ``wrapped`` (``--wrapped``): the whole step as both branches of one ``If`` against the step itself, timed the same
  way: what nodes cost inside a branch rather than at the top level, beyond the one ``If``.

Needs torch, onnx and onnxruntime (``uavnav[deploy]``).
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COPIES = 30
"""Copies of a node (and of Identity) in a node-cost graph."""


def _optimised(path: str, out: Path):
    """The graph onnxruntime runs for ``path`` (saved to ``out``), loaded with onnx."""
    import onnx
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    so = session_options()
    so.optimized_model_filepath = str(out)
    ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    return onnx.load(str(out))


def _values(model, feed: dict) -> dict:
    """Every top-level value of ``model`` (an optimised graph) on ``feed``: name -> array (typed values only)."""
    import onnx
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    m = onnx.shape_inference.infer_shapes(model)
    types = {v.name: v.type.tensor_type.elem_type for v in m.graph.value_info}
    have = {o.name for o in m.graph.output}
    for n in m.graph.node:
        for o in n.output:
            if o and types.get(o) and o not in have:
                m.graph.output.append(onnx.helper.make_tensor_value_info(o, types[o], None))
    so = session_options()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    return {**feed, **dict(zip(names, sess.run(names, feed)))}


def _median_run_us(model_bytes: bytes, feed: dict, calls: int = 1500) -> float:
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    so = session_options()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])
    run, out, ro = sess._sess.run, [sess.get_outputs()[0].name], ort.RunOptions()
    for _ in range(200):
        run(out, feed, ro)
    ns = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        run(out, feed, ro)
        ns[i] = time.perf_counter_ns() - t0
    return float(np.median(ns)) / 1e3


def _copies_graph(model, node, feed: dict, inits: dict, out_value: np.ndarray, real: bool) -> bytes:
    """COPIES of ``node`` (``real``) or of an Identity of its output value, joined by one Concat."""
    from onnx import helper, numpy_helper

    elem = numpy_helper.from_array(out_value).data_type
    nodes, outs = [], []
    for c in range(COPIES):
        if real:
            copy = type(node)()
            copy.CopyFrom(node)
            copy.name = f"copy{c}"
            del copy.output[:]
            copy.output.extend([f"{o}__{c}" if o else "" for o in node.output])
            nodes.append(copy)
            outs.append(f"{node.output[0]}__{c}")
        else:
            nodes.append(helper.make_node("Identity", ["ref__"], [f"id{c}"]))
            outs.append(f"id{c}")
    nodes.append(helper.make_node("Concat", outs, ["cat__"], axis=0))
    if real:
        inputs = [helper.make_tensor_value_info(k, numpy_helper.from_array(v).data_type, list(v.shape))
                  for k, v in feed.items()]
        used = [inits[i] for i in dict.fromkeys(node.input) if i in inits]
    else:
        inputs = [helper.make_tensor_value_info("ref__", elem, list(out_value.shape))]
        used = []
    g = helper.make_graph(nodes, "copies", inputs, [helper.make_tensor_value_info("cat__", elem, None)], used)
    m = helper.make_model(g, opset_imports=list(model.opset_import))
    m.ir_version = model.ir_version
    return m.SerializeToString()


def node_costs(model, feed: dict, top: int) -> dict:
    """``nodes`` (see the module doc): the ``top`` costliest top-level nodes and the sum over all measured."""
    vals = _values(model, feed)
    inits = {t.name: t for t in model.graph.initializer}
    rows = []
    for node in model.graph.node:
        ins = [i for i in node.input if i]
        if node.op_type in ("If", "Loop") or node.output[0] not in vals or any(
                i not in vals and i not in inits for i in ins):
            continue
        out = np.asarray(vals[node.output[0]])
        fed = {i: np.asarray(vals[i]) for i in dict.fromkeys(ins) if i not in inits}
        if out.ndim == 0 or not fed:
            continue
        try:
            real = _copies_graph(model, node, fed, inits, out, True)
            ref = _copies_graph(model, node, fed, inits, out, False)
            us = min(_median_run_us(real, fed) - _median_run_us(ref, {"ref__": out}) for _ in range(2)) / COPIES
        except Exception:  # noqa: BLE001 (a node onnxruntime cannot run alone: skipped, counted)
            continue
        rows.append({"node": node.name, "op": node.op_type, "us": round(us, 2),
                     "input_shapes": [list(np.shape(vals[i])) for i in ins if i in vals][:3]})
    rows.sort(key=lambda r: -r["us"])
    return {"measured": len(rows), "top_level_nodes": len(model.graph.node),
            "sum_us": round(sum(r["us"] for r in rows), 1), "top": rows[:top]}


def _without_if(model, name: str):
    """A copy of ``model`` with the top-level If ``name`` replaced by its else branch's nodes."""
    import onnx
    from onnx import helper

    m = onnx.ModelProto()
    m.CopyFrom(model)
    kept = []
    for n in m.graph.node:
        if n.op_type != "If" or n.name != name:
            kept.append(n)
            continue
        branch = next(a.g for a in n.attribute if a.name == "else_branch")
        rename = {o.name: n.output[i] for i, o in enumerate(branch.output)}
        m.graph.initializer.extend(branch.initializer)
        made = set()
        for bn in branch.node:
            c = onnx.NodeProto()
            c.CopyFrom(bn)
            for i, o in enumerate(c.output):
                if o in rename:
                    c.output[i] = rename[o]
                    made.add(o)
            kept.append(c)
        for o in branch.output:                     # outputs that are outer values or branch constants
            if o.name not in made:
                kept.append(helper.make_node("Identity", [o.name], [rename[o.name]], name=f"{name}_else_{o.name}"))
    del m.graph.node[:]
    m.graph.node.extend(kept)
    return m


def if_costs(model, feeds: list, kinds: list, rounds: int) -> dict:
    """``ifs`` (see the module doc): per top-level If, the median saving per pair kind and of the median."""
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    base = ort.InferenceSession(model.SerializeToString(), session_options(), providers=["CPUExecutionProvider"])
    out: dict = {}
    for name in [n.name for n in model.graph.node if n.op_type == "If"]:
        alt = ort.InferenceSession(_without_if(model, name).SerializeToString(), session_options(),
                                   providers=["CPUExecutionProvider"])
        a, b = _alternate(base, alt, feeds, rounds)
        by = {}
        for k, n in collections.Counter(kinds).most_common(8):
            sel = np.array([x == k for x in kinds])
            by[f"{k[0]},{k[1]}"] = {"share": round(n / len(kinds), 3),
                                    "saving_us": round(float(np.median(a[sel] - b[sel])), 1)}
        out[name] = {"median_us": round(float(np.median(a)), 1),
                     "median_saving_us": round(float(np.median(a) - np.median(b)), 1), "by_kind": by}
    return out


def _wrapped(model):
    """``model`` (an optimised graph) as both branches of one ``If`` on a new bool input ``wrap_cond``."""
    import onnx
    from onnx import helper

    g = model.graph
    suffix = {o.name: f"{o.name}__branch" for o in g.output}

    def rename(sub) -> None:
        for n in sub.node:
            n.input[:] = [suffix.get(i, i) for i in n.input]
            n.output[:] = [suffix.get(o, o) for o in n.output]
            for a in n.attribute:
                if a.type == onnx.AttributeProto.GRAPH:
                    rename(a.g)

    def branch(name: str):
        b = onnx.GraphProto()
        b.CopyFrom(g)
        b.name = name
        del b.input[:]
        rename(b)
        for o in b.output:
            o.name = suffix[o.name]
        return b

    node = helper.make_node("If", ["wrap_cond"], [o.name for o in g.output], then_branch=branch("then"),
                            else_branch=branch("else"))
    cond = helper.make_tensor_value_info("wrap_cond", onnx.TensorProto.BOOL, [1])
    m = helper.make_model(helper.make_graph([node], "wrapped", [*g.input, cond], list(g.output)),
                          opset_imports=list(model.opset_import))
    m.ir_version = model.ir_version
    return m


def wrapped_cost(model, feeds: list, rounds: int) -> dict:
    """``wrapped`` (see the module doc): the step's median and the wrapped step's, in us."""
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    base = ort.InferenceSession(model.SerializeToString(), session_options(), providers=["CPUExecutionProvider"])
    alt = ort.InferenceSession(_wrapped(model).SerializeToString(), session_options(),
                               providers=["CPUExecutionProvider"])
    a, b = _alternate(base, alt, feeds, rounds, [{**f, "wrap_cond": np.array([True])} for f in feeds])
    return {"median_us": round(float(np.median(a)), 1), "wrapped_median_us": round(float(np.median(b)), 1),
            "ratio": round(float(np.median(b) / np.median(a)), 3)}


def _alternate(sa, sb, feeds: list, rounds: int, feeds_b: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame microseconds of two sessions (``feeds_b``: B's feeds, if not ``feeds``), alternating frame by
    frame and which one goes first, each frame at its fastest of ``rounds``."""
    ta, tb = np.zeros((rounds, len(feeds))), np.zeros((rounds, len(feeds)))
    a = (sa._sess.run, [o.name for o in sa.get_outputs()], feeds, ta)
    b = (sb._sess.run, [o.name for o in sb.get_outputs()], feeds if feeds_b is None else feeds_b, tb)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for r in range(rounds):
            for t in range(len(feeds)):
                for run, names, fed, out in ((a, b) if (t + r) % 2 == 0 else (b, a)):
                    f = fed[t]
                    t0 = clock()
                    run(names, f, None)
                    out[r, t] = clock() - t0
    finally:
        gc.enable()
    return ta.min(0) / 1e3, tb.min(0) / 1e3


def _kinds(model, feeds: list) -> list:
    """Each frame's (tracks, detections), each up to 3: tracks from the state, detections from the step's own
    detection order (the value ``keys < S`` of ``TrackFrontEnd._detections``)."""
    import onnx
    import onnxruntime as ort

    m = onnx.ModelProto()
    m.CopyFrom(model)
    topk = next(n for n in m.graph.node if n.op_type == "TopK")             # the detection order's keys
    less = next(n for n in m.graph.node if n.op_type == "Less" and n.input[0] == topk.output[0])
    m.graph.output.append(onnx.helper.make_tensor_value_info(less.output[0], onnx.TensorProto.BOOL, None))
    sess = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    out = []
    for f in feeds:
        nd = int(sess.run([less.output[0]], f)[0].sum())
        nt = int((f["trk_rows"][0, :, 20] > 0.5).sum())
        out.append((min(nt, 3), min(nd, 3)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a model directory with the track front end (every shipped DQN-family model)")
    ap.add_argument("--onnx", help="a file exported from the model (default: export it now)")
    ap.add_argument("--frames", type=int, default=1500, help="recorded frames (default 1500)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds for the If measurement (default 3)")
    ap.add_argument("--top", type=int, default=30, help="nodes listed (default 30)")
    ap.add_argument("--skip-nodes", action="store_true", help="no node costs")
    ap.add_argument("--skip-ifs", action="store_true", help="no If costs")
    ap.add_argument("--wrapped", action="store_true", help="also the whole step inside one If (see the module doc)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    if a.frames < 10 or a.rounds < 1 or a.top < 1:
        ap.error("--frames must be >= 10, --rounds >= 1, --top >= 1")
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_step_bound import _frames

    from uavnav import agents
    from uavnav.deploy.export import export_onnx

    agent = agents.load(a.model)
    if "trk_x" not in agent.initial_state(1):
        ap.error(f"{a.model}: no track front end (its state has no trk_x)")
    feeds, _, _ = _frames(agent, a.frames)
    with tempfile.TemporaryDirectory() as tmp:
        path = a.onnx or f"{tmp}/step.onnx"
        if not a.onnx:
            export_onnx(a.model, path, check=False)
        model = _optimised(path, Path(tmp) / "optimised.onnx")
    present = {i.name for i in model.graph.input}
    feeds = [{k: v for k, v in f.items() if k in present} for f in feeds]
    result: dict = {"model": a.model, "frames": len(feeds)}
    if not a.skip_nodes:
        pick = next((f for f in feeds if (f["trk_rows"][0, :, 20] > 0.5).sum() >= 2), feeds[0])
        result["nodes"] = node_costs(model, pick, a.top)
    if not a.skip_ifs:
        result["ifs"] = if_costs(model, feeds, _kinds(model, feeds), a.rounds)
    if a.wrapped:
        result["wrapped"] = wrapped_cost(model, feeds, a.rounds)
    if a.json:
        print(json.dumps(result))
        return 0
    if "nodes" in result:
        r = result["nodes"]
        print(f"{a.model}: {r['top_level_nodes']} top-level nodes, {r['measured']} measured alone, their costs beyond "
              f"an Identity sum to {r['sum_us']} us; the costliest:")
        for row in r["top"]:
            print(f"  {row['us']:6.2f} us  {row['op']:16s} {row['node']:44s} {row['input_shapes']}")
    for name, r in result.get("ifs", {}).items():
        kinds = ", ".join(f"({k}) {v['share']:.0%} {v['saving_us']:+.1f}" for k, v in r["by_kind"].items())
        print(f"{name}: as its else branch, the median {r['median_us']} us saves {r['median_saving_us']} us; "
              f"per (tracks, detections): {kinds}")
    if "wrapped" in result:
        w = result["wrapped"]
        print(f"the whole step inside one If: median {w['wrapped_median_us']} us against {w['median_us']} "
              f"({w['ratio']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
