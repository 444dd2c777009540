"""Would one fused ``torch.lstm_cell`` per layer make Layered-RQN's LSTM step faster than its gate arithmetic?

    .venv/bin/python research/bench_lstm_cell.py [--batch 16] [--train-batch 64] [--calls 2000] [--json]

Times ``HeadingLSTMQ.step`` (2 layers x 120, the heading head, the default Layered-RQN input) as the agents run it
against the same step with each layer as one ``torch.lstm_cell`` call, on one torch thread: an acting step without
gradients at ``--batch`` rows, and a training step (forward and backward) at ``--train-batch`` rows. Prints both
times, the ratio, and the largest difference of the outputs (the fused cell adds the biases in another order).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any


def _fused_step(net: Any, x: Any, state: Any) -> tuple[Any, Any]:
    import torch

    layers, w = net.layers, net.lstm._flat_weights
    hs, cs, inp = [], [], x
    for k in range(layers):
        h, c = torch.lstm_cell(inp, (state[:, k], state[:, layers + k]), *w[4 * k:4 * k + 4])
        hs.append(h)
        cs.append(c)
        inp = h
    return net.q_from(inp, x), torch.stack(hs + cs, dim=1)


def _time(fn: Any, calls: int) -> float:
    for _ in range(50):
        fn()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def measure(batch: int, train_batch: int, calls: int) -> dict[str, float]:
    """Microseconds per call of both steps, acting and training, and the outputs' largest difference."""
    import torch

    from uavnav.agents.nets import HeadingLSTMQ

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = HeadingLSTMQ(16 + 2 + 16 + 16, 120, 2, 16, heading_rings=1)
    x, s = torch.randn(batch, 50), torch.randn(batch, 4, 120)
    xt, st = torch.randn(train_batch, 50), torch.randn(train_batch, 4, 120)

    def train(step: Any) -> None:
        q, s2 = step(net, xt, st)
        (q.sum() + s2.sum()).backward()

    with torch.no_grad():
        a, b = type(net).step(net, x, s), _fused_step(net, x, s)
        diff = max(float((a[0] - b[0]).abs().max()), float((a[1] - b[1]).abs().max()))
        act = _time(lambda: type(net).step(net, x, s), calls)
        act_fused = _time(lambda: _fused_step(net, x, s), calls)
    tr = _time(lambda: train(type(net).step), calls // 4)
    tr_fused = _time(lambda: train(_fused_step), calls // 4)
    return {"act_us": round(act, 1), "act_fused_us": round(act_fused, 1), "act_ratio": round(act_fused / act, 3),
            "train_us": round(tr, 1), "train_fused_us": round(tr_fused, 1), "train_ratio": round(tr_fused / tr, 3),
            "max_abs_diff": diff}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16, help="rows of the acting step (default 16, as training)")
    ap.add_argument("--train-batch", type=int, default=64, help="rows of the training step (default 64)")
    ap.add_argument("--calls", type=int, default=2000, help="timed calls of the acting step (training: a quarter)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    res = measure(a.batch, a.train_batch, a.calls)
    if a.json:
        print(json.dumps(res))
    else:
        print(f"acting step: {res['act_us']} us, fused {res['act_fused_us']} us ({res['act_ratio']}); training step: "
              f"{res['train_us']} us, fused {res['train_fused_us']} us ({res['train_ratio']}); outputs differ by "
              f"{res['max_abs_diff']:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
