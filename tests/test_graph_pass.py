"""``uavnav.deploy.graph_pass.fold_any``: each folded ``any`` gives the same tensor, and nothing else is touched."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from onnx import TensorProto as T  # noqa: E402
from onnx import helper as h  # noqa: E402
from onnx import numpy_helper as nh  # noqa: E402

from uavnav.deploy.graph_pass import count_nodes, fold_any  # noqa: E402


def _any(x: str, thr: str, red: str, axes: str | None, out: str, keepdims: int, to: int = T.DOUBLE,
         zero: str = "c0") -> list:
    """Cast(x > thr) -> red(axes) -> Greater(., zero): the exporter's any()."""
    ins = [f"{out}_c"] + ([axes] if axes else [])
    return [h.make_node("Greater", [x, thr], [f"{out}_b"]),
            h.make_node("Cast", [f"{out}_b"], [f"{out}_c"], to=to),
            h.make_node(red, ins, [f"{out}_r"], keepdims=keepdims),
            h.make_node("Greater", [f"{out}_r", zero], [out])]


def _model() -> onnx.ModelProto:
    consts = [nh.from_array(np.array(0.0), "c0"), nh.from_array(np.array(1.0), "c1"),
              nh.from_array(np.array(0.5, dtype=np.float32), "half32"),
              nh.from_array(np.array(0.5), "half"), nh.from_array(np.array([1], dtype=np.int64), "ax1")]
    nodes = []
    nodes += _any("x", "half", "ReduceSum", "ax1", "a1", 1)                    # folds
    nodes += _any("x", "half", "ReduceMax", "ax1", "a2", 0, to=T.FLOAT, zero="half32")   # folds: any type, c < 1
    nodes += _any("x", "half", "ReduceSum", None, "a3", 0)                     # folds, over every axis
    # not an any: the threshold 1 (a sum > 1 is "two or more")
    nodes += [h.make_node("Greater", ["x", "half"], ["b4"]), h.make_node("Cast", ["b4"], ["c4"], to=T.DOUBLE),
              h.make_node("ReduceSum", ["c4", "ax1"], ["r4"], keepdims=1), h.make_node("Greater", ["r4", "c1"], ["a4"])]
    # not an any: a Cast of a float (the sum of the values themselves)
    nodes += [h.make_node("Cast", ["x"], ["c5"], to=T.DOUBLE), h.make_node("ReduceSum", ["c5", "ax1"], ["r5"],
                                                                        keepdims=1),
              h.make_node("Greater", ["r5", "c0"], ["a5"])]
    # inside an If body, reading outer-scope values
    body = h.make_graph(_any("x", "half", "ReduceSum", "ax1", "a6in", 1), "then", [],
                        [h.make_tensor_value_info("a6in", T.BOOL, None)])
    other = h.make_graph([h.make_node("Greater", ["x", "c1"], ["a6out"])], "else", [],
                         [h.make_tensor_value_info("a6out", T.BOOL, None)])
    nodes += [h.make_node("ReduceMax", ["x"], ["m"], keepdims=0), h.make_node("Greater", ["m", "half"], ["cond"]),
              h.make_node("If", ["cond"], ["a6"], then_branch=body, else_branch=other)]
    outs = [h.make_tensor_value_info(n, T.BOOL, None) for n in ("a1", "a2", "a3", "a4", "a5", "a6")]
    g = h.make_graph(nodes, "g", [h.make_tensor_value_info("x", T.DOUBLE, [None, 5])], outs, initializer=consts)
    return h.make_model(g, opset_imports=[h.make_opsetid("", 20)])


def _run(m: onnx.ModelProto, x: np.ndarray) -> list:
    s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    return s.run(None, {"x": x})


def test_fold_any_gives_the_same_tensors_in_fewer_nodes():
    m = _model()
    before = count_nodes(m.graph)
    folded = onnx.ModelProto()
    folded.CopyFrom(m)
    assert fold_any(folded) == 4                                  # a1, a2, a3 and the one in the If body
    assert count_nodes(folded.graph) == before - 4 * 2             # each any: 3 nodes -> 1 (its Greater stays)
    ops = [n.op_type for n in folded.graph.node]
    assert ops.count("ReduceMax") == 4 and ops.count("ReduceSum") == 2    # a4's and a5's sums are left alone
    rng = np.random.default_rng(0)
    for rows in (1, 3, 7):
        for _ in range(20):
            x = rng.random((rows, 5)) * rng.choice([0.2, 1.0, 3.0])           # some rows with none above 0.5
            for want, got in zip(_run(m, x), _run(folded, x)):
                assert want.shape == got.shape and want.dtype == got.dtype and (want == got).all()


def test_fold_any_refuses_an_opset_without_a_bool_reducemax():
    m = _model()
    m.opset_import[0].version = 17
    with pytest.raises(ValueError, match="opset >= 20"):
        fold_any(m)
