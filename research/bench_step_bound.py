"""Can a model's exported policy step reach 1/3 of its PyTorch agent's ``act`` at batch 1? A lower bound

    .venv/bin/python research/bench_step_bound.py [--model models/dqn-mixed] [--frames 2000] [--rounds 3] [--json]

For a model with the ``track`` front end (``tracker_input``: every shipped model), exports three graphs and times
the bare ``InferenceSession.run`` at batch 1 on the frames ``uavnav bench act`` times (the agent flying validation
episodes of its training scenario from seed 0, one env; every graph fed each frame's observation and the agent's
own state at that frame), interleaved in ``--rounds`` rounds with the PyTorch agent's ``act`` on the same frames
(timed as ``uavnav bench act`` times it, the garbage collector paused):

- ``full``: the graph ``uavnav export`` writes;
- ``without_networks``: the same step with its networks (the DQN family's MLP; DRQN's LSTM layers and head;
  Layered-RQN's LSTM networks and heads) replaced by stand-ins of one or two nodes: the front end, the inputs,
  the veto, the heading's dead reckoning and everything else the step does;
- ``networks_alone``: the networks alone, as a graph of their own (their inputs fed as graph inputs).

Each part timed alone is the least it can cost in the step: in the step the two share the caches (the
networks' weights, 0.9-1.6 MB of float32, and the front end's ~300 nodes evict each other on this box's 2 MB L2),
so ``full`` > ``without_networks`` + ``networks_alone`` (``context`` is the difference). ``bound`` =
``without_networks`` + ``networks_alone``; ``third`` = ``torch_act`` / 3. Where ``bound`` > ``third``, no
faster networks and no cache layout can bring the step to 1/3: only fewer front-end nodes can. ``needed_cut``:
the fraction of ``without_networks``' time that would have to go, with the networks and the context as measured.
Needs torch, onnx and onnxruntime (``uavnav[deploy]``). The stand-in graphs are for timing only.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def _stand_ins(module) -> None:
    """Replace the networks of a step module by stand-ins of one or two nodes (same output shapes)."""
    import torch

    class Cheap(torch.nn.Module):
        def forward(self, x):
            return x[:, :16] * 2.0

    if hasattr(module, "cell"):                                  # DRQN
        hidden = module.cell.hidden
        module.cell.step = lambda mod, x3, s: (torch.cat([x3, x3, x3, x3], 2)[:, :, :hidden] * 2.0, s)
        module.q.q_from = lambda h, x: h[:, :16] * 2.0
    else:                                                        # DQN, DDQN, DPQN
        module.q = Cheap()


def _network_module(agent, module):
    """(the networks alone as a module, their example inputs): the MLP on its stacked input, or DRQN's LSTM step
    and head on one frame's input and its state."""
    import torch

    if hasattr(module, "cell"):
        width = module.cell.names[0]["w_ih"]
        d_in = int(getattr(module, width).shape[1])

        class Net(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.m = module

            def forward(self, x, s):
                h, s2 = self.m.cell.step(self.m, x[None], s)
                return self.m.q.q_from(h[0], x), s2

        layers, hidden = module.cell.layers, module.cell.hidden
        return Net(), (torch.randn(2, d_in), torch.zeros(2, 2 * layers, hidden))
    d_in = int(agent.q.net[0].in_features)

    class Mlp(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.q = agent.q

        def forward(self, x):
            return self.q(x)

    return Mlp(), (torch.randn(2, d_in),)


def _export(module, args, names, path: Path):
    import onnx
    import onnxruntime as ort
    import torch

    from uavnav.deploy.policy import session_options

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), input_names=names, opset_version=17, dynamo=False,
                          dynamic_axes={n: {0: "batch"} for n in names})
    so = session_options()
    so.optimized_model_filepath = str(path.with_name(path.stem + "_opt.onnx"))
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return sess, len(onnx.load(so.optimized_model_filepath).graph.node)


def _sessions(agent, folder: Path) -> dict:
    """{name: (session, nodes, feeds-from-step-feed function)} of the three graphs."""
    import torch

    from uavnav.deploy import export as ex

    states = ex.state_spec(agent)
    names = ["obs"] + [s["name"] for s in states]
    st = ex.graph_state(agent, agent.initial_state(2))
    args = (torch.from_numpy(ex.probe_batch(agent, 2)),) + tuple(
        torch.from_numpy(np.ascontiguousarray(st[s["name"]])) for s in states)
    out = {}
    for label in ("full", "without_networks"):
        module, _ = ex.build_step_module(agent)
        module.eval()
        if label == "without_networks":
            _stand_ins(module)
        sess, nodes = _export(module, args, names, folder / f"{label}.onnx")
        out[label] = (sess, nodes)
    module, _ = ex.build_step_module(agent)
    net, net_args = _network_module(agent, module.eval())
    net_names = [f"net_in{i}" for i in range(len(net_args))]
    sess, nodes = _export(net, net_args, net_names, folder / "networks_alone.onnx")
    rng = np.random.default_rng(0)
    out["networks_alone"] = (sess, nodes, [{n: rng.standard_normal((1, *a.shape[1:])).astype(np.float32) * 0.5
                                            for n, a in zip(net_names, net_args)} for _ in range(64)])
    return out


def _frames(agent, frames: int, states_out: list | None = None) -> tuple[list, np.ndarray, np.ndarray]:
    """(feeds, obs (frames, 1, W), episode starts (frames, 1)): the frames ``uavnav bench act`` times (seed 0, its
    100 warm-up frames dropped), each feed the frame's observation and the agent's own state at that frame;
    ``states_out`` (a list): those agent states appended to it."""
    from uavnav.deploy.bench import _record
    from uavnav.deploy.export import graph_state

    seen: list = []
    xs, starts = _record(agent, agent.spec.scenario or "mixed", 1, 100 + frames, 0, states_out=seen)
    feeds = [{"obs": x.astype(np.float32), **{k: np.ascontiguousarray(v) for k, v in graph_state(agent, st).items()}}
             for x, st in zip(xs, seen)]
    if states_out is not None:
        states_out.extend(seen[100:])
    return feeds[100:], xs[100:], starts[100:]


def _time(sess, feeds: list) -> np.ndarray:
    present = {i.name for i in sess.get_inputs()}
    run, outs = sess._sess.run, [o.name for o in sess.get_outputs()]
    fs = [{k: v for k, v in f.items() if k in present} for f in feeds]
    ns = []
    for f in fs:
        t0 = time.perf_counter_ns()
        run(outs, f, None)
        ns.append(time.perf_counter_ns() - t0)
    return np.asarray(ns) / 1e3


def _time_act(agent, xs, starts, state: dict) -> np.ndarray:
    """Microseconds of each ``agent.act`` on the recorded frames, timed as ``uavnav bench act`` times it, from
    ``state`` (the agent's own at the first frame: the frames begin mid-episode)."""
    from uavnav.deploy.bench import _time_calls

    return _time_calls(agent, xs, starts, state)[0] / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="models/dqn-mixed", help="a DQN-family or DRQN model with tracker_input")
    ap.add_argument("--frames", type=int, default=2000, help="recorded frames timed per round (default 2000, as "
                    "bench act)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    a = ap.parse_args(argv)
    if a.frames < 1 or a.rounds < 1:
        ap.error("--frames and --rounds must be >= 1")
    from uavnav import agents
    from uavnav.agents.base import torch_threads
    agent = agents.load(a.model)
    if agent.algo == "layered-rqn" or not getattr(agent.config, "tracker_input", False):
        ap.error(f"--model {a.model!r}: needs a DQN-family or DRQN model with tracker_input = true "
                 "(Layered-RQN: research/bench_policy_parts.py)")
    torch_threads(int(agent.config.torch_threads))
    seen: list = []
    feeds, xs, starts = _frames(agent, a.frames, seen)
    with tempfile.TemporaryDirectory() as tmp:
        built = _sessions(agent, Path(tmp))
        net_feeds = built["networks_alone"][2]
        plan = {"full": feeds, "without_networks": feeds, "networks_alone": [net_feeds[i % 64] for i in
                                                                             range(len(feeds))]}
        for k, (sess, *_) in built.items():
            _time(sess, plan[k][:50])
        _time_act(agent, xs[:50], starts[:50], seen[0])
        times: dict = {k: [] for k in (*built, "torch_act")}
        gc.disable()                                            # as bench act times them
        try:
            for _ in range(a.rounds):
                for k, (sess, *_) in built.items():
                    times[k].append(_time(sess, plan[k]))
                times["torch_act"].append(_time_act(agent, xs, starts, seen[0]))
        finally:
            gc.enable()
    p50 = {k: round(float(np.median(np.concatenate(v))), 1) for k, v in times.items()}
    bound = round(p50["without_networks"] + p50["networks_alone"], 1)
    third = round(p50["torch_act"] / 3.0, 1)
    out = {"model": a.model, "algo": agent.algo, "frames": a.frames, "rounds": a.rounds,
           **{f"{k}_us_p50": v for k, v in p50.items()}, **{f"{k}_nodes": built[k][1] for k in built},
           "bound_us": bound, "third_us": third, "context_us": round(p50["full"] - bound, 1),
           "bound_over_third": bound > third,
           "needed_cut": round(max(0.0, (p50["full"] - third) / p50["without_networks"]), 3)}
    for k in built:
        print(f"onnx {k:18s} {built[k][1]:4d} nodes  batch 1 p50 {p50[k]:7.1f} us")
    print(f"torch act                      batch 1 p50 {p50['torch_act']:7.1f} us  (1/3: {third} us)")
    print(f"bound (parts alone) {bound} us {'>' if bound > third else '<='} 1/3 of act; in the step "
          f"+{out['context_us']} us; to reach 1/3 the step without its networks would need "
          f"{100 * out['needed_cut']:.0f}% less time")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
