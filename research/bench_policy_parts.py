"""Where does the exported policy step's batch-1 time go: the networks or the ``track`` front end?

    .venv/bin/python research/bench_policy_parts.py [--model DIR] [--frames 800] [--rounds 3] [--thrash-mb 0] [--json]

Exports a Layered-RQN model with the tracker front end five ways and times the bare ``InferenceSession.run``
at batch 1 on the same recorded frames (the agent flying validation episodes of ``mixed``, one env), every
variant fed the same inputs: each frame's observation and the agent's own state at that frame (a variant's
outputs, which are not the agent's, never feed back, so its front end sees the tracks the agent's saw),
interleaved in ``--rounds`` rounds so that machine load hits all alike:

- ``full``: the graph ``uavnav export`` writes;
- ``networks``: the same graph with the front end's clearance ring replaced by zeros (no tracker nodes): the
  three LSTM networks, their heads, the veto and the fusion;
- ``front_end``: the front end (clearances, then advance on the heading its ring prefers) with the
  networks removed (the preprocessing and the target's dead reckoning stay);
- ``full_no_lstm``, ``networks_no_lstm``: ``full`` and ``networks`` with every ONNX ``LSTM`` node replaced by
  identities (the state passes through): their difference to ``full`` / ``networks`` is what the six LSTM
  layers cost in each graph;
- ``full_ring0``: ``full`` with the clearance ring the networks see replaced by zeros (the front end still runs
  and advances): whether the ring's values matter to the networks' time;
- ``full_no_clearance``: the same with a ring that does not depend on the tracks, so the clearance and the wall
  check are pruned (the tracker still takes in the frame and predicts); ``observe_only``: also without the
  prediction (the tracks pass through): with their ``_no_lstm`` twins, how the LSTMs' time changes as the front
  end's work shrinks.

With ``--thrash-mb M`` each variant is timed a second time (``<variant>_cold``) with M MB written before every
call, so that each call starts with cold caches: how much of a variant's time is cache misses (the LSTMs' 1.57 MB
of float32 weights stream through this box's 2 MB L2 at every step and evict the rest of the graph's working
set).

On the same frames, in the same rounds, it also times the PyTorch agent (``agent_front_end``: the agent's own
front end, the batched tracker ``uavnav.planners.tracker.Tracker`` run by onnxruntime, ``front_pass`` (its
``observe``) then ``predict`` as ``policy_step`` runs them; ``torch_act``: the whole ``act``), so that the front
end's share of each side is measured, not guessed.

The two parts are not exact complements (``full`` - ``networks`` is the front end in place), but together
they show which part a faster graph must shrink. Node counts are after onnxruntime's graph optimisation.
Needs torch, onnx and onnxruntime (``uavnav[deploy]``). The variants are for timing only: their
outputs are not the agent's.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def _variant(agent, name: str):
    """The step module of ``agent`` changed to ``name`` (see the module docstring)."""
    import torch

    from uavnav.deploy import export as ex

    module, heads = ex.build_step_module(agent)
    module.eval()
    if name == "networks":
        module.track_ring = lambda obs, st: (obs[:, :16].float() * 0.0, None)
    elif name == "full_ring0":
        ring_of = module.track_ring

        def ring0(obs, st):                 # the front end runs (its tracks advance), the networks see zeros
            ring, mid = ring_of(obs, st)
            return ring * 0.0, mid
        module.track_ring = ring0
    elif name in ("full_no_clearance", "observe_only"):
        ring_of = module.track_ring

        def ring_const(obs, st):            # a ring not derived from the tracks: the clearance is pruned
            _, mid = ring_of(obs, st)
            zero = obs[:, :16].float() * 0.0
            return (zero + 0.0 * mid[2].sum().float() if name == "observe_only" else zero), mid
        module.track_ring = ring_const
        if name == "observe_only":          # the tracker takes in the frame; the prediction is skipped
            module.track_advance = lambda mid, a, nxt: None
    elif name == "front_end":
        def step(obs, st):
            nxt: dict = {}
            x, offset, mid, _ = ex._layered_input(module, obs, st, nxt, 0)
            q = x[:, -16:]
            a = torch.argmax(q, dim=1)
            nxt["memory"] = module.fly(offset, a)
            for k in ("s_avoid", "s_acquire", "s_packed"):
                if k in st:
                    nxt[k] = st[k]
            module.track_advance(mid, a, nxt)
            return (a, q, a, q, q) + ((q,) if "s_packed" in st else ()), nxt
        module.step = step
    inner = module.step

    def carried(obs, st):                   # state the variant does not compute passes through
        out, nxt = inner(obs, st)
        for k in ex.TRACK_STATE:
            nxt.setdefault(k, st[k])
        return out, nxt

    module.step = carried
    return module, heads


def _without_lstm(path: Path) -> Path:
    """A copy of the graph at ``path`` with every ``LSTM`` node replaced by identities (its outputs: the state it
    was given): the graph minus the LSTMs' own time, for timing only."""
    import onnx
    from onnx import helper, numpy_helper

    m = onnx.load(str(path))
    nodes = []
    for n in m.graph.node:
        if n.op_type != "LSTM":
            nodes.append(n)
            continue
        h0, c0 = n.input[5], n.input[6]
        if n.output[0]:
            nodes.append(helper.make_node("Unsqueeze", [h0, "no_lstm_axis0"], [n.output[0]]))
        nodes += [helper.make_node("Identity", [h0], [n.output[1]]), helper.make_node("Identity", [c0], [n.output[2]])]
    del m.graph.node[:]
    m.graph.node.extend(nodes)
    m.graph.initializer.append(numpy_helper.from_array(np.array([0], dtype=np.int64), "no_lstm_axis0"))
    out = path.with_name(path.stem + "_no_lstm.onnx")
    onnx.save(m, str(out))
    return out


def _session(agent, name: str, folder: Path):
    import onnx
    import onnxruntime as ort
    import torch

    from uavnav.deploy import export as ex
    from uavnav.deploy.policy import session_options

    if name.endswith("_no_lstm"):
        _, outputs, _ = _session(agent, name[:-len("_no_lstm")], folder)
        path = _without_lstm(folder / f"{name[:-len('_no_lstm')]}.onnx")
        so = session_options()
        so.optimized_model_filepath = str(folder / f"{name}_opt.onnx")
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        return sess, outputs, len(onnx.load(so.optimized_model_filepath).graph.node)
    module, heads = _variant(agent, name)
    states = ex.state_spec(agent)
    st = ex.graph_state(agent, agent.initial_state(2))
    args = (torch.from_numpy(ex.probe_batch(agent, 2)),) + tuple(
        torch.from_numpy(np.ascontiguousarray(st[s["name"]])) for s in states)
    inputs = ["obs"] + [s["name"] for s in states]
    outputs = heads + [s["next"] for s in states]
    path = folder / f"{name}.onnx"
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs, opset_version=17,
                          dynamic_axes={k: {0: "batch"} for k in inputs + outputs}, dynamo=False)
    so = session_options()
    so.optimized_model_filepath = str(folder / f"{name}_opt.onnx")
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    nodes = len(onnx.load(so.optimized_model_filepath).graph.node)
    return sess, outputs, nodes


def _recorded(agent, states, frames: int, seed: int) -> tuple[list, np.ndarray, np.ndarray]:
    """(feeds, obs (frames, 1, W), episode starts (frames, 1)): the agent flying validation episodes of ``mixed``
    (one env); each feed is a frame's observation and the agent's own state at that frame (``graph_state``)."""
    from uavnav.deploy.bench import _record
    from uavnav.deploy.export import graph_state

    seen: list = []
    xs, starts = _record(agent, "mixed", 1, frames, seed, states_out=seen)
    feeds = [{"obs": x.astype(np.float32), **{k: np.ascontiguousarray(v) for k, v in graph_state(agent, st).items()}}
             for x, st in zip(xs, seen)]
    return feeds, xs, starts


def _time(sess, feeds: list, thrash: np.ndarray | None = None) -> np.ndarray:
    """Microseconds of ``sess.run`` on each feed (the graph's inputs of it); with ``thrash``, every element of it
    is written before each call (outside the timing), so that each call starts with the caches cold."""
    present = {i.name for i in sess.get_inputs()}
    ns = []
    for feed in feeds:
        f = {k: v for k, v in feed.items() if k in present}
        if thrash is not None:
            thrash += 1.0
        t0 = time.perf_counter_ns()
        sess.run(None, f)
        ns.append(time.perf_counter_ns() - t0)
    return np.asarray(ns) / 1e3


def _time_agent(agent, xs, starts) -> tuple[np.ndarray, np.ndarray]:
    """Microseconds per frame of the agent's front end and of its whole ``act`` (batch 1, state carried)."""
    front = agent.front
    state = agent.initial_state(1)
    fe, act = [], []
    for t in range(xs.shape[0]):
        if starts[t, 0]:
            state = agent.initial_state(1)
        obs = xs[t]
        t0 = time.perf_counter_ns()
        a, nxt = agent.act(obs[0], state)                          # one observation, as bench act times it
        t1 = time.perf_counter_ns()
        _, mid = agent.front_pass(front, obs, state)              # what act's front end did, once more
        front.predict(mid, np.atleast_1d(a))
        t2 = time.perf_counter_ns()
        act.append(t1 - t0)
        fe.append(t2 - t1)
        state = nxt
    return np.asarray(fe) / 1e3, np.asarray(act) / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="models/layered-rqn-mixed", help="a Layered-RQN model with tracker_input")
    ap.add_argument("--frames", type=int, default=800, help="recorded frames timed per round (default 800)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--thrash-mb", type=float, default=0.0,
                    help="also time every variant with this many MB written before each call (cold caches; "
                         "default 0: not)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.frames < 1 or a.rounds < 1 or a.thrash_mb < 0:
        ap.error("--frames and --rounds must be >= 1, --thrash-mb >= 0")
    import os

    load0 = round(os.getloadavg()[0], 2)
    from uavnav import agents
    from uavnav.agents.base import torch_threads
    from uavnav.deploy import export as ex

    agent = agents.load(a.model)
    torch_threads(int(agent.config.torch_threads))                 # as bench act and training run it
    if agent.algo != "layered-rqn" or not agent.config.tracker_input:
        ap.error(f"--model {a.model!r}: needs a Layered-RQN model with tracker_input = true")
    states = ex.state_spec(agent)
    feeds, xs, starts = _recorded(agent, states, a.frames, 3)
    names = ("full", "networks", "front_end", "full_no_lstm", "networks_no_lstm", "full_ring0", "full_no_clearance",
             "full_no_clearance_no_lstm", "observe_only", "observe_only_no_lstm")
    with tempfile.TemporaryDirectory() as tmp:
        built = {k: _session(agent, k, Path(tmp)) for k in names}
        for k in names:                                        # warm-up
            _time(built[k][0], feeds[:50])
        _time_agent(agent, xs[:50], starts[:50])
        cold = [f"{k}_cold" for k in names] if a.thrash_mb > 0 else []
        buf = np.zeros(max(1, int(a.thrash_mb * 1e6 / 8)))
        times: dict = {k: [] for k in (*names, *cold, "agent_front_end", "torch_act")}
        for _ in range(a.rounds):
            for k in names:
                times[k].append(_time(built[k][0], feeds))
                if cold:
                    times[f"{k}_cold"].append(_time(built[k][0], feeds, buf))
            fe, act = _time_agent(agent, xs, starts)
            times["agent_front_end"].append(fe)
            times["torch_act"].append(act)
    out = {"model": a.model, "frames": a.frames, "rounds": a.rounds, "loadavg_1min_at_start": load0}
    for k in times:
        us = np.concatenate(times[k])
        out[k] = {"us_p50": round(float(np.median(us)), 1), "us_p99": round(float(np.percentile(us, 99)), 1)}
        base = k[:-len("_cold")] if k.endswith("_cold") else k
        label = f"onnx {k}, {built[base][2]} nodes" if base in built else f"agent {k}"
        if base in built:
            out[k]["nodes"] = built[base][2]
        print(f"{label:28s} batch 1 p50 {out[k]['us_p50']:7.1f} us  p99 {out[k]['us_p99']:7.1f} us")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
