"""Where can DQN's gradient step run beside the training loop, and how fast is it? The measurements behind
uavnav.agents.learner (docs/findings.md, "Where does training time go?").

    .venv/bin/python research/bench_learner_options.py [--steps 400] [--json]

On DQN's default network (400 x 400 MLP over 4 stacked frames of the ``track`` front end's input, batch 64, one
torch thread), microseconds per gradient step (``DQNAgent.learn_batch`` on a fixed random batch):

- ``alone``: the step by itself;
- ``thread``: in a second thread while the main thread steps a 16-world env (the GIL: a torch op gives it up,
  and the step waits for the main thread's pure-Python work to hand it back);
- ``process``: in a forked process while this one steps the same env (its own interpreter and core);
- ``onednn_forward``: the step with the MLP's forward matmuls through oneDNN (``torch.ops.mkldnn._linear_pointwise``,
  the backward through aten) instead of MKL's sgemm; ``onednn_both``: the backward's matmuls through it too;
- ``given_targets``: the step alone with Q_target(x2) given, as a learner process takes it beside the loop (which
  computes those values meanwhile: ``DQNAgent.target_values``);
- ``mm_torch`` / ``mm_numpy``: one (64 x 400) @ (400 x 400) matmul in torch (MKL) and in numpy (its BLAS), the
  step's largest kind of matmul, each on one thread (``OPENBLAS_NUM_THREADS=1`` unless set);
- ``matmul_share``: the share of the step's CPU time in its matmuls (``aten::addmm`` and ``aten::mm``, by
  ``torch.profiler`` over 100 steps alone).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import threading
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # numpy's BLAS on one thread, as torch's here
import numpy as np  # noqa: E402


def _batch(agent: Any) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    b, d = 64, agent.in_dim
    return {"x": rng.random((b, d), dtype=np.float32), "x2": rng.random((b, d), dtype=np.float32),
            "a": rng.integers(0, 16, b), "r": rng.random(b, dtype=np.float32), "done": np.zeros(b, np.float32)}


def _per_call(fn: Any, n: int) -> float:
    for _ in range(max(n // 10, 5)):
        fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def _env_busy(seconds: float) -> float:
    """Step a 16-world `mixed` env with random headings for ``seconds``: microseconds per vector step."""
    from uavnav.agents.train import make_env

    env = make_env("mixed", 16)
    env.reset(seed=0)
    rng, n, t0 = np.random.default_rng(0), 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(rng.integers(0, 16, 16))
        n += 1
    return (time.perf_counter() - t0) / n * 1e6


def _onednn(agent: Any, backward: bool = False) -> None:
    """Route the agent's MLP forward matmuls through oneDNN (``backward``: the backward's too; else aten's)."""
    import types

    import torch

    lp = torch.ops.mkldnn._linear_pointwise

    class Lin(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x, w, bias):
            ctx.save_for_backward(x, w)
            return lp(x, w, bias, "none", [], "")

        @staticmethod
        def backward(ctx, g):
            x, w = ctx.saved_tensors
            if backward:
                gx = lp(g, w.t().contiguous(), None, "none", [], "") if ctx.needs_input_grad[0] else None
                return gx, lp(g.t().contiguous(), x.t().contiguous(), None, "none", [], ""), g.sum(0)
            return (g @ w if ctx.needs_input_grad[0] else None), g.t() @ x, g.sum(0)

    def forward(net, x):
        for m in net.net:
            if isinstance(m, torch.nn.Linear):
                x = Lin.apply(x, m.weight, m.bias) if torch.is_grad_enabled() else lp(x, m.weight, m.bias, "none",
                                                                                        [], "")
            else:
                x = torch.relu(x)
        return x

    for net in (agent.q, agent.q_target):
        net.forward = types.MethodType(forward, net)


def measure(steps: int) -> dict[str, float]:
    """Every figure of the module docstring."""
    import torch

    from uavnav.agents import make_agent, make_config
    from uavnav.agents.base import Step

    torch.set_num_threads(1)
    agent = make_agent("dqn", "convergence", make_config("dqn"), seed=0)
    b = _batch(agent)
    out = {"alone": _per_call(lambda: agent.learn_batch(b), steps)}
    values = agent.target_values([Step("learn_batch", {"b": b})])[0]
    agent.values_from = lambda: values
    out["given_targets"] = _per_call(lambda: agent.learn_batch(b), steps)
    agent.values_from = None
    done: list[float] = []
    th = threading.Thread(target=lambda: done.append(_per_call(lambda: agent.learn_batch(b), max(steps // 20, 5))))
    th.start()
    while th.is_alive():
        _env_busy(0.05)
    out["thread"] = done[0]
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=lambda: q.put(_per_call(lambda: agent.learn_batch(b), steps)))
    p.start()
    while p.is_alive():
        _env_busy(0.05)
    out["process"] = q.get()
    p.join()
    a, w = torch.rand(64, 400), torch.rand(400, 400)
    out["mm_torch"] = _per_call(lambda: a @ w, steps * 5)
    an, wn = a.numpy(), w.numpy()
    out["mm_numpy"] = _per_call(lambda: an @ wn, steps * 5)
    out["matmul_share"] = _matmul_share(lambda: agent.learn_batch(b))
    _onednn(agent)
    out["onednn_forward"] = _per_call(lambda: agent.learn_batch(b), steps)
    _onednn(agent, backward=True)
    out["onednn_both"] = _per_call(lambda: agent.learn_batch(b), steps)
    return {k: round(v, 3 if k == "matmul_share" else 1) for k, v in out.items()}


def _matmul_share(step: Any) -> float:
    """The share of ``step``'s self CPU time spent in ``aten::addmm`` and ``aten::mm`` over 100 calls."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(100):
            step()
    rows = prof.key_averages()
    total = sum(r.self_cpu_time_total for r in rows)
    return sum(r.self_cpu_time_total for r in rows if r.key in ("aten::addmm", "aten::mm")) / total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="gradient steps per measurement (default 400)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    res = measure(a.steps)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:16s} {v:10.3f}" if k == "matmul_share" else f"{k:16s} {v:10.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
