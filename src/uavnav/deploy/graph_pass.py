"""Rewrites of the exported ONNX graph that the torch exporter cannot emit (fewer nodes at batch 1).

:func:`fold_any` turns each ``any`` the exporter writes as three nodes, ``Greater(ReduceSum(Cast(b)), c)`` (or with
``ReduceMax``) for a bool ``b`` and a constant ``0 <= c < 1``, into one ``ReduceMax`` of ``b`` itself (bool
``ReduceMax``: ONNX opset 20), in the graph and in every ``If``/``Loop`` body. The result is the same bool tensor
(a sum or a max of 0/1 entries exceeds such a ``c`` exactly when some entry is 1). The ``If`` conditions of the
track front end are such ``any`` s, and onnxruntime at batch 1 pays per node (``research/bench_op_cost.py``).
"""

from __future__ import annotations

from typing import Any

ANY_OPSET = 20
"""The least default-domain opset with a bool ``ReduceMax`` (what :func:`fold_any` needs)."""

_BOOL_OPS = {"Greater", "Less", "Equal", "GreaterOrEqual", "LessOrEqual", "And", "Or", "Not", "Xor", "IsNaN",
             "IsInf"}
"""Ops whose output is always bool: a ``Cast`` of their output is a Cast of a bool tensor."""


def _constants(graph: Any, outer: dict[str, float | None]) -> dict[str, float | None]:
    """Scalar constants visible in ``graph`` (its initializers and ``Constant`` nodes, and ``outer``'s): name ->
    value, None for a non-scalar."""
    from onnx import numpy_helper

    out = dict(outer)
    for t in graph.initializer:
        a = numpy_helper.to_array(t)
        out[t.name] = float(a.reshape(())) if a.size == 1 and a.dtype.kind in "fiub" else None
    for n in graph.node:
        if n.op_type == "Constant":
            for at in n.attribute:
                if at.name == "value":
                    a = numpy_helper.to_array(at.t)
                    out[n.output[0]] = float(a.reshape(())) if a.size == 1 and a.dtype.kind in "fiub" else None
    return out


def _uses(graph: Any) -> dict[str, int]:
    """How many times each name is read in ``graph``: by its nodes, by the bodies of its ``If``/``Loop`` nodes
    (outer-scope reads) and as a graph output."""
    count: dict[str, int] = {}

    def visit(g: Any) -> None:
        for n in g.node:
            for i in n.input:
                if i:
                    count[i] = count.get(i, 0) + 1
            for at in n.attribute:
                if at.g is not None and at.g.ByteSize():
                    visit(at.g)
                for sub in at.graphs:
                    visit(sub)
        for o in g.output:
            count[o.name] = count.get(o.name, 0) + 1

    visit(graph)
    return count


def _bools(graph: Any, outer: set[str]) -> set[str]:
    """Names of the bool tensors visible in ``graph`` (``outer``'s, its inputs', the value types shape inference
    recorded, and the outputs of the ops that always give bool)."""
    from onnx import TensorProto

    out = set(outer)
    for v in [*graph.input, *graph.value_info, *graph.output]:
        if v.type.tensor_type.elem_type == TensorProto.BOOL:
            out.add(v.name)
    for n in graph.node:
        if n.op_type in _BOOL_OPS:
            out.update(n.output)
    return out


def _fold_graph(graph: Any, outer: dict[str, float | None], outer_bools: set[str]) -> int:
    """:func:`fold_any` on one graph and its bodies; returns the number of ``any`` s folded."""
    from onnx import helper

    consts = _constants(graph, outer)
    bools = _bools(graph, outer_bools)
    folded = 0
    for n in graph.node:
        for at in n.attribute:
            if at.g is not None and at.g.ByteSize():
                folded += _fold_graph(at.g, consts, bools)
    uses = _uses(graph)
    producer = {o: n for n in graph.node for o in n.output}
    drop: set[int] = set()
    replace: dict[int, Any] = {}
    for g in graph.node:
        if g.op_type != "Greater" or len(g.input) != 2:
            continue
        c = consts.get(g.input[1])
        red = producer.get(g.input[0])
        if c is None or not 0.0 <= c < 1.0 or red is None or red.op_type not in ("ReduceSum", "ReduceMax"):
            continue
        cast = producer.get(red.input[0])
        if cast is None or cast.op_type != "Cast" or cast.input[0] not in bools or uses.get(red.output[0], 0) != 1:
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in red.attribute}
        node = helper.make_node("ReduceMax", [cast.input[0], *red.input[1:]], list(g.output),
                                name=f"{g.name or g.output[0]}_any", **attrs)
        replace[id(g)] = node
        drop.add(id(red))
        if uses.get(cast.output[0], 0) == 1:
            drop.add(id(cast))
        folded += 1
    if replace:
        kept = [replace.get(id(n), n) for n in graph.node if id(n) not in drop]
        del graph.node[:]
        graph.node.extend(kept)
    return folded


def fold_any(model: Any) -> int:
    """Fold the ``any`` patterns of ``model`` (an ``onnx.ModelProto`` of default-domain opset >= 20, changed in
    place; see the module doc); returns how many were folded. ValueError for a lower opset."""
    import onnx

    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    if opset < ANY_OPSET:
        raise ValueError(f"fold_any needs opset >= {ANY_OPSET} (a bool ReduceMax), the model has {opset}")
    typed = onnx.shape_inference.infer_shapes(model)          # value types, to know which Casts read a bool
    return _fold_graph(model.graph, {}, _all_bools(typed.graph))


def _all_bools(graph: Any) -> set[str]:
    """Every bool tensor name of ``graph`` and of its bodies (names are unique across an exported model)."""
    out = _bools(graph, set())
    for n in graph.node:
        for at in n.attribute:
            if at.g is not None and at.g.ByteSize():
                out |= _all_bools(at.g)
    return out


def count_nodes(graph: Any) -> int:
    """Nodes of ``graph``, the bodies of its ``If``/``Loop`` nodes included."""
    return sum(1 + sum(count_nodes(a.g) for a in n.attribute if a.g is not None and a.g.ByteSize())
               for n in graph.node)


