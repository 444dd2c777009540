"""Batch-1 latency of the ``track`` front end alone in onnxruntime, and its node count (issue 11's hot spot).

    .venv/bin/python scripts/bench_front_end.py [--scenario mixed] [--tracks 32] [--calls 2000] [--parts] [--json]

Exports ``uavnav.deploy.track_torch.TrackFrontEnd.forward`` (``clearances`` then ``advance``: what the
exported policy step runs per frame besides the networks) for the scenario's geometry, counts the nodes
onnxruntime keeps after its graph optimisation (by op type), and times ``InferenceSession.run`` at batch 1
on recorded frames of the numpy planner flying validation episodes (its state carried through the graph).
``--against FILE`` also exports the front end of another version of ``track_torch.py`` (e.g. ``git show
REV:src/uavnav/deploy/track_torch.py > old.py``), checks that both graphs give the same outputs (to 1e-9) on
recorded frames, and times the two alternating in ``--rounds`` rounds in this process (the fair A/B on a noisy
box). ``--parts`` also exports and times each stage (walls, detections, association cost, association, Kalman update,
packing the kept tracks and births, clearance, wall check, predict) on its own. ``--node-cost`` times onnxruntime's
cost per node: chains of 400 float64 Adds on a small (1, 16) and a clearance-sized (1, 3840) tensor, and a
broadcast Add whose innermost span is 5 elements against one whose broadcast axis leads.
Needs torch, onnx and onnxruntime (``uavnav[deploy]``).
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def _session(module, args, names, folder: Path, label: str):
    """(onnxruntime session, nodes after optimisation by op type) of ``module(*args)`` exported."""
    import onnx
    import onnxruntime as ort
    import torch

    from uavnav.deploy.policy import session_options

    path, opt = folder / f"{label}.onnx", folder / f"{label}_opt.onnx"
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), input_names=names, opset_version=17, dynamo=False,
                          dynamic_axes={n: {0: "batch"} for n in names})
    so = session_options()
    so.optimized_model_filepath = str(opt)
    ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    ops = collections.Counter(n.op_type for n in onnx.load(str(opt)).graph.node)
    return ort.InferenceSession(str(path), session_options(), providers=["CPUExecutionProvider"]), ops


def _time(sess, feeds: list[dict]) -> dict:
    for f in feeds[:50]:
        sess.run(None, f)
    ns = []
    for f in feeds:
        t0 = time.perf_counter_ns()
        sess.run(None, f)
        ns.append(time.perf_counter_ns() - t0)
    us = np.asarray(ns) / 1e3
    return {"us_p50": round(float(np.median(us)), 1), "us_p99": round(float(np.percentile(us, 99)), 1)}


class _Part:
    """One stage of the front end as a module (for ``--parts``)."""

    def __init__(self, fn):
        import torch

        class M(torch.nn.Module):
            def forward(self, *a):
                return tuple(fn(*a))

        self.module = M()


def _parts(fe, obs, state, folder: Path) -> dict:
    import torch

    from uavnav.deploy.track_torch import _kalman_apply, _kalman_terms, _mutual_best, _slots

    pos, origin, x, p, mis = state
    t, s = fe.max_tracks, fe.num_sectors
    r = obs[:, :s].double() * fe.range
    with torch.no_grad():
        rows = fe.rows(x, p, mis, t)
        org, _, obstacle = fe._walls(r, pos, origin)
        det, dv = fe._detections(r, obstacle, pos)
        cost, valid, _ = fe._cost(det, dv, rows)
        af = _mutual_best(cost, fe.gate, valid).double()
        used = af.amax(2, keepdim=True) > 0.5
        zr = torch.matmul(af, det)
        mid = fe._track_update(det, dv, rows)
        cl = fe._clearance(pos, mid)
        keep = torch.cat([rows[..., 20] > 0.5, dv], 1)
        both = torch.cat([rows, torch.matmul(det, fe.det_row)], 1)
    stages = {
        "walls": (lambda r, pos, origin: fe._walls(r, pos, origin), (r, pos, origin)),
        "detections": (lambda r, ob, pos: fe._detections(r, ob, pos), (r, obstacle, pos)),
        "cost": (lambda d, v, rows: fe._cost(d, v, rows), (det, dv, rows)),
        "association": (lambda c, v: (_mutual_best(c, fe.gate, v),), (cost, valid)),
        "kalman": (lambda zr, rows, used: (_kalman_apply(*_kalman_terms(zr, rows, fe.kal_in, [0, -1, 13, 2]),
                                                         rows[..., :20], used, fe.kal_out, fe.kal_half),),
                   (zr, rows, used)),
        "pack": (lambda k, b: (fe._pack(k, b, _slots(k, fe.slots_all)),), (keep, both)),
        "clearance": (lambda pos, mid: (fe._clearance(pos, mid),), (pos, mid)),
        "wall_check": (lambda c, pos, o: (fe._wall_check(c, pos, o),), (cl, pos, org)),
        "predict": (lambda pos, o, mid, a: fe.predict((pos, o, mid), a),
                    (pos, origin, mid, torch.zeros(len(pos), dtype=torch.int64))),
    }
    out = {}
    for label, (fn, args) in stages.items():
        names = [f"in{i}" for i in range(len(args))]
        sess, ops = _session(_Part(fn).module, args, names, folder, label)
        feed = {n: a[:1].numpy() for n, a in zip(names, args)}
        out[label] = {"nodes": sum(ops.values()), **_time(sess, [feed] * 500)}
    return out


def _against(path: str, fe, planner, probe, names, feeds: list[dict], folder: Path, rounds: int) -> dict:
    """Nodes and p50 of this front end and of the one in the ``track_torch.py`` at ``path``, alternating."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("track_torch_other", path)
    other = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(other)
    fe2 = other.TrackFrontEnd(planner, num_sectors=fe.num_sectors, max_tracks=fe.max_tracks).eval()
    built = {"this": _session(fe, probe, names, folder, "this"), "other": _session(fe2, probe, names, folder, "other")}
    for f in feeds[::20]:
        a, b = (sess.run(None, f) for sess, _ in built.values())
        if not all(np.allclose(x, y, rtol=1e-12, atol=1e-9, equal_nan=True) for x, y in zip(a, b)):
            raise SystemExit(f"--against {path}: the two front ends give different outputs")
    p50 = {k: [] for k in built}
    for _ in range(rounds):
        for k, (sess, _) in built.items():
            p50[k].append(_time(sess, feeds)["us_p50"])
    return {"file": path, "nodes": {k: sum(ops.values()) for k, (_, ops) in built.items()},
            "us_p50_rounds": p50, "this_over_other": round(float(np.median(np.array(p50["this"])
                                                                            / np.array(p50["other"]))), 3)}


def _node_cost(n: int = 400) -> dict:
    """Microseconds per node of a chain of ``n`` float64 Adds (y_k = a + y_k-1), by operand shapes (no graph
    optimisation; only the last output is fetched)."""
    import onnxruntime as ort
    from onnx import TensorProto, helper

    from uavnav.deploy.policy import session_options

    cases = {"same_1x16": ([1, 16], [1, 16]), "same_1x3840": ([1, 3840], [1, 3840]),
             "broadcast_inner_span_5": ([1, 768, 1], [1, 768, 5]), "broadcast_axis_leading": ([1, 1, 768], [1, 5, 768])}
    out = {}
    for label, (sa, sb) in cases.items():
        nodes = [helper.make_node("Add", ["a", "b" if i == 0 else f"y{i - 1}"], [f"y{i}"]) for i in range(n)]
        graph = helper.make_graph(nodes, "chain", [helper.make_tensor_value_info("a", TensorProto.DOUBLE, sa),
                                                   helper.make_tensor_value_info("b", TensorProto.DOUBLE, sb)],
                                  [helper.make_tensor_value_info(f"y{n - 1}", TensorProto.DOUBLE, None)])
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        so = session_options()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
        feed = {"a": np.random.default_rng(0).random(sa), "b": np.random.default_rng(1).random(sb)}
        r = _time(sess, [feed] * 200)
        out[label] = round(r["us_p50"] / n, 3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="mixed", help="scenario whose geometry the front end uses (default mixed)")
    ap.add_argument("--tracks", type=int, default=32, help="max_tracks, the agents' tracker_tracks (default 32)")
    ap.add_argument("--calls", type=int, default=2000, help="batch-1 calls timed (default 2000)")
    ap.add_argument("--parts", action="store_true", help="also time each stage on its own")
    ap.add_argument("--node-cost", action="store_true", help="also time onnxruntime's cost per node (Add chains)")
    ap.add_argument("--against", metavar="FILE", help="another track_torch.py to time alternating with this one")
    ap.add_argument("--rounds", type=int, default=6, help="alternating rounds for --against (default 6)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.tracks < 1 or a.calls < 1 or a.rounds < 1:
        ap.error("--tracks, --calls and --rounds must be >= 1")
    if a.against and not Path(a.against).is_file():
        ap.error(f"--against {a.against!r}: no such file")
    import torch

    from uavnav.deploy.track_torch import TrackFrontEnd, state_tensors
    from uavnav.envs.vector import AirspaceVectorEnv
    from uavnav.planners.track import TrackPlanner

    torch.set_num_threads(1)
    env = AirspaceVectorEnv(1, scenario=a.scenario, mode="validation")
    sc = env.scenario
    planner = TrackPlanner(diagonal=sc.diagonal, uav_speed=sc.uav_speed, size=sc.size, sensor_range=sc.sensor_range)
    fe = TrackFrontEnd(planner, num_sectors=sc.num_sectors, max_tracks=a.tracks).eval()
    # recorded frames: the numpy planner flies, its state packed like the agent's
    obs, _ = env.reset(seed=0)
    st = planner.initial_state(1)
    feeds = []
    while len(feeds) < a.calls:
        packed = state_tensors(planner.pack(st, a.tracks))
        actions, st = planner.act(obs, st)
        feeds.append({"obs": obs.astype(np.float32), **{k: t.numpy() for k, t in zip(
            ("pos", "origin", "x", "p", "misses"), packed)}, "actions": np.asarray(actions, dtype=np.int64)})
        obs, _, term, trunc, _ = env.step(actions)
        st = planner.reset_state(st, np.asarray(term) | np.asarray(trunc))
    names = ["obs", "pos", "origin", "x", "p", "misses", "actions"]
    probe = (torch.from_numpy(feeds[0]["obs"]).repeat(2, 1),) + tuple(
        torch.from_numpy(feeds[0][n]).repeat(2, *[1] * (feeds[0][n].ndim - 1)) for n in names[1:])
    with tempfile.TemporaryDirectory() as tmp:
        sess, ops = _session(fe, probe, names, Path(tmp), "front_end")
        res = {"scenario": a.scenario, "max_tracks": a.tracks, "calls": a.calls, "nodes": sum(ops.values()),
               "ops": dict(ops.most_common()), **_time(sess, feeds)}
        if a.parts:
            res["parts"] = _parts(fe, probe[0], probe[1:6], Path(tmp))
        if a.against:
            res["against"] = _against(a.against, fe, planner, probe, names, feeds, Path(tmp), a.rounds)
    if a.node_cost:
        res["us_per_node"] = _node_cost()
    print(f"track front end ({a.scenario}, {a.tracks} tracks): {res['nodes']} nodes after onnxruntime's "
          f"optimisation; batch 1 p50 {res['us_p50']} us, p99 {res['us_p99']} us")
    for label, r in res.get("parts", {}).items():
        print(f"  {label:12s} {r['nodes']:4d} nodes  p50 {r['us_p50']:7.1f} us")
    if "against" in res:
        g = res["against"]
        print(f"  against {g['file']}: nodes {g['nodes']['this']} vs {g['nodes']['other']}; p50 per round "
              f"{g['us_p50_rounds']['this']} vs {g['us_p50_rounds']['other']}; this / other {g['this_over_other']}")
    for label, us in res.get("us_per_node", {}).items():
        print(f"  one Add, {label}: {us} us")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
