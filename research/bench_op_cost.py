"""What does one onnxruntime node of each kind cost at batch 1, on the shapes the exported step uses?

    .venv/bin/python research/bench_op_cost.py [--nodes 40] [--rounds 5] [--json]

For each op below, a graph of ``--nodes`` copies of the node, all reading the same inputs, their outputs joined by one
``Concat``, is timed (bare ``InferenceSession.run``, ``uavnav.deploy.policy.session_options``, graph optimisations
off so that nothing is merged or folded) against the same graph made of ``Identity`` nodes; the figure is the
difference per node, in microseconds: what a node of that kind costs beyond the cheapest node there is; the line
"Identity itself" is what an ``Identity`` node costs (2n of them against n). Rounds
alternate the graphs, and each figure is the median over rounds of the per-round p50. The shapes are the front
end's at batch 1 (16 sectors, a few tracks, float64); the ``If`` line is an ``If`` whose branch runs one
``Identity`` against that ``Identity`` alone; the last five lines, a broadcast's layout and the roll
as a product.
Needs onnx and onnxruntime.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _cases() -> dict:
    """name -> (inputs {name: array}, node factory (inputs, output) -> NodeProto, constant initializers)."""
    from onnx import helper as h

    rng = np.random.default_rng(0)
    v16 = rng.random((1, 16))
    m16 = rng.random((1, 16, 16))
    rows = rng.random((1, 3, 21))
    b16 = v16 > 0.5
    idx = np.arange(16).reshape(1, 16) % 16
    xy = rng.random((1, 16, 2))
    roll = (np.arange(16)[:, None] + np.arange(16)[None, :]) % 16
    c = {
        "Add (1,16) f64": ({"a": v16}, lambda o: h.make_node("Add", ["a", "a"], [o]), {}),
        "Mul (1,16) f64 by a constant": ({"a": v16}, lambda o: h.make_node("Mul", ["a", "k1"], [o]),
                                         {"k1": np.array(2.0)}),
        "Where (1,16) f64": ({"b": b16, "a": v16}, lambda o: h.make_node("Where", ["b", "a", "k1"], [o]),
                             {"k1": np.array(2.0)}),
        "Greater (1,16) f64": ({"a": v16}, lambda o: h.make_node("Greater", ["a", "k1"], [o]), {"k1": np.array(0.5)}),
        "And (1,16) bool": ({"b": b16}, lambda o: h.make_node("And", ["b", "b"], [o]), {}),
        "Cast bool->f64 (1,16)": ({"b": b16}, lambda o: h.make_node("Cast", ["b"], [o], to=11), {}),
        "ReduceSum (1,16) axis 1": ({"a": v16}, lambda o: h.make_node("ReduceSum", ["a", "ax1"], [o], keepdims=1),
                                    {"ax1": np.array([1], dtype=np.int64)}),
        "ReduceMax (1,16) all": ({"a": v16}, lambda o: h.make_node("ReduceMax", ["a"], [o], keepdims=1), {}),
        "ReduceMin (1,16,16) axis 2": ({"m": m16}, lambda o: h.make_node("ReduceMin", ["m"], [o], axes=[2],
                                                                         keepdims=1), {}),
        "ArgMin (1,16,16) axis 2": ({"m": m16}, lambda o: h.make_node("ArgMin", ["m"], [o], axis=2, keepdims=1), {}),
        "Gather (1,16) by (16,16)": ({"a": v16}, lambda o: h.make_node("Gather", ["a", "roll"], [o], axis=1),
                                     {"roll": roll.astype(np.int64)}),
        "Gather (1,16) by (16,)": ({"a": v16}, lambda o: h.make_node("Gather", ["a", "i16"], [o], axis=1),
                                   {"i16": idx[0].astype(np.int64)}),
        "MatMul f64 (1,3,21)x(21,26)": ({"r": rows}, lambda o: h.make_node("MatMul", ["r", "w"], [o]),
                                        {"w": rng.random((21, 26))}),
        "MatMul f64 (1,1,16)x(16,16)": ({"a": v16[None]}, lambda o: h.make_node("MatMul", ["a", "w16"], [o]),
                                        {"w16": rng.random((16, 16))}),
        "Slice (1,3,21) const": ({"r": rows}, lambda o: h.make_node("Slice", ["r", "s0", "s1", "s2"], [o]),
                                 {"s0": np.array([0], dtype=np.int64), "s1": np.array([2], dtype=np.int64),
                                  "s2": np.array([1], dtype=np.int64)}),
        "Reshape (1,3,21)->(1,63)": ({"r": rows}, lambda o: h.make_node("Reshape", ["r", "sh"], [o]),
                                     {"sh": np.array([0, -1], dtype=np.int64)}),
        "Unsqueeze (1,16)": ({"a": v16}, lambda o: h.make_node("Unsqueeze", ["a", "ax1"], [o]),
                             {"ax1": np.array([1], dtype=np.int64)}),
        "Concat 2x(1,16)": ({"a": v16}, lambda o: h.make_node("Concat", ["a", "a"], [o], axis=1), {}),
        "Split (1,3,21) in 2": ({"r": rows}, lambda o: h.make_node("Split", ["r", "sp"], [o, o + "_b"], axis=2),
                                {"sp": np.array([20, 1], dtype=np.int64)}),
        "TopK (1,16) k=16": ({"a": v16}, lambda o: h.make_node("TopK", ["a", "k16"], [o, o + "_i"], axis=1,
                                                               largest=0), {"k16": np.array([16], dtype=np.int64)}),
        "CumSum (1,16) int64": ({"i": idx.astype(np.int64)}, lambda o: h.make_node("CumSum", ["i", "ax1"], [o]),
                                {"ax1": np.array(1, dtype=np.int64)}),
        "ReduceL2 (1,3,2) axis 2": ({"p": rows[..., :2].copy()}, lambda o: h.make_node("ReduceL2", ["p"], [o], axes=[2],
                                                                                   keepdims=0), {}),
        "If, each branch one Identity of (1,16)": ({"a": v16, "c": np.array(True)}, _if_node, {}),
        # broadcasting: onnxruntime loops over the spans one input repeats, so the layout sets the cost
        "Add (1,16,2) + (1,16,2), the same shape": ({"x": xy}, lambda o: h.make_node("Add", ["x", "c_same"], [o]),
                                                    {"c_same": rng.random((1, 16, 2))}),
        "Add (1,16,2) + (1,1,2): 16 spans of 2": ({"x": xy}, lambda o: h.make_node("Add", ["x", "c_row"], [o]),
                                                  {"c_row": rng.random((1, 1, 2))}),
        "Add (1,2,16) + (1,2,1): 2 spans of 16": ({"x": xy.transpose(0, 2, 1).copy()},
                                                  lambda o: h.make_node("Add", ["x", "c_col"], [o]),
                                                  {"c_col": rng.random((1, 2, 1))}),
        "Gather's (16,16) roll as MatMul (1,16)x(16,256) + Reshape": (
            {"a": v16}, lambda o: [h.make_node("MatMul", ["a", "roll_p"], [o + "_m"]),
                                   h.make_node("Reshape", [o + "_m", "sh16"], [o])],
            {"roll_p": np.eye(16)[roll.ravel()].T.copy(), "sh16": np.array([0, 16, 16], dtype=np.int64)}),
        "Mul (1,4,1,5,16) x (1,4,2,1,16), both broadcast": (
            {"u": rng.random((1, 4, 1, 5, 16)), "w": rng.random((1, 4, 2, 1, 16))},
            lambda o: h.make_node("Mul", ["u", "w"], [o]), {}),
    }
    return c


def _if_node(o: str):
    """An ``If`` on the input c whose branches each hold one ``Identity`` of the outer input a (the node beside
    it: what the ``If`` itself costs, with the one node it runs)."""
    import onnx
    from onnx import helper as h

    def branch(tag: str):
        return h.make_graph([h.make_node("Identity", ["a"], [f"{o}_{tag}"])], f"{o}_{tag}", [],
                            [onnx.ValueInfoProto(name=f"{o}_{tag}")])

    return h.make_node("If", ["c"], [o], then_branch=branch("t"), else_branch=branch("e"))


def _model(inputs: dict, make, consts: dict, n: int, identity: bool):
    import onnx
    from onnx import helper as h
    from onnx import numpy_helper as nh

    first = next(iter(inputs))
    nodes, outs = [], []
    for i in range(n):
        o = f"o{i}"
        made = h.make_node("Identity", [first], [o]) if identity else make(o)
        nodes.extend(made if isinstance(made, list) else [made])             # a case may be a chain of nodes
        outs.append(o)
    nodes.append(h.make_node("Concat", outs, ["out"], axis=0))
    ins = [h.make_tensor_value_info(k, onnx.helper.np_dtype_to_tensor_dtype(v.dtype), list(v.shape))
           for k, v in inputs.items()]
    g = h.make_graph(nodes, "ops", ins, [onnx.ValueInfoProto(name="out")],
                     initializer=[nh.from_array(np.asarray(v), k) for k, v in consts.items()])
    return h.make_model(g, opset_imports=[h.make_opsetid("", 17)]).SerializeToString()


def measure(n: int, rounds: int, calls: int = 2000) -> dict:
    """Per-node microseconds beyond an ``Identity`` node, per case (see the module doc)."""
    import onnxruntime as ort

    from uavnav.deploy.policy import session_options

    so = session_options()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    built = []
    for name, (inputs, make, consts) in _cases().items():
        pair = []
        for ident in (True, False):
            s = ort.InferenceSession(_model(inputs, make, consts, n, ident), so, providers=["CPUExecutionProvider"])
            pair.append(s)
        built.append((name, inputs, pair))
    res: dict[str, list[float]] = {name: [] for name, _, _ in built}
    v = np.random.default_rng(0).random((1, 16))               # the Identity node itself: 2n of them against n
    ident = [ort.InferenceSession(_model({"a": v}, None, {}, k, True), so, providers=["CPUExecutionProvider"])
             for k in (n, 2 * n)]
    res["Identity itself (2n against n)"] = []
    for _ in range(rounds):
        t = []
        for s in ident:
            run, ns = s._sess.run, np.empty(calls)
            for i in range(calls):
                t0 = time.perf_counter_ns()
                run(["out"], {"a": v}, None)
                ns[i] = time.perf_counter_ns() - t0
            t.append(float(np.median(ns)))
        res["Identity itself (2n against n)"].append((t[1] - t[0]) / n / 1e3)
        for name, feed, (base, op) in built:
            t = []
            for s in (base, op):
                run, ns = s._sess.run, np.empty(calls)
                for i in range(calls):
                    t0 = time.perf_counter_ns()
                    run(["out"], feed, None)
                    ns[i] = time.perf_counter_ns() - t0
                t.append(float(np.median(ns)))
            res[name].append((t[1] - t[0]) / n / 1e3)
    return {name: round(float(np.median(v)), 3) for name, v in res.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--nodes", type=int, default=40, help="nodes of each kind per graph (default 40)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    if a.nodes < 1 or a.rounds < 1:
        ap.error("--nodes and --rounds must be >= 1")
    r = measure(a.nodes, a.rounds)
    if a.json:
        print(json.dumps({"nodes": a.nodes, "rounds": a.rounds, "us_beyond_identity": r}))
        return 0
    for k, v in sorted(r.items(), key=lambda kv: -kv[1]):
        print(f"{v:7.3f} us  {k}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
