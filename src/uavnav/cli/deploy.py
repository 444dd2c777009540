"""`uavnav export` and `uavnav bench act` (torch and onnx imported lazily)."""

from __future__ import annotations

import argparse
from typing import Any

from uavnav.cli.common import nonneg_int, positive_int, print_json
from uavnav.deploy import OPSET


def register(sub: Any, bench_sub: Any) -> None:
    """Add ``export`` to the top-level subcommands and ``act`` to ``bench``."""
    p = sub.add_parser("export", help="export a trained model's whole policy step as one ONNX file",
                       description="Export a model directory (uavnav train --out DIR, or models/NAME; an SB3 "
                                   "peer's too) as one ONNX graph: inputs obs (batch, W) and the acting state, "
                                   "outputs action, q (Layered-RQN: choice too; a PPO peer: logits instead of q) "
                                   "and the next state; metadata_props describe the layout and the initial state. "
                                   "The file is checked in onnxruntime against the agent before the command "
                                   "returns. Run it with `uavnav evaluate --onnx FILE` or examples/fly_onnx.py.")
    p.add_argument("--model", required=True, metavar="DIR", help="a trained model directory")
    p.add_argument("--out", required=True, metavar="FILE", help="the .onnx file to write")
    p.add_argument("--opset", type=positive_int, default=OPSET,
                   help=f"ONNX opset (>= 17; default {OPSET}: below 20 each any() is three nodes, not one)")
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.set_defaults(func=cmd_export)

    b = bench_sub.add_parser("act", help="per-step latency of the agent's act: PyTorch vs its ONNX export",
                             description="Time act(obs, state) of the PyTorch agent and of its ONNX file in "
                                         "onnxruntime, side by side in one run: p50/p99 microseconds at batch 1 "
                                         "and env-steps/s at batch 256 (see uavnav.deploy.bench).")
    b.add_argument("--model", required=True, metavar="DIR", help="a trained model directory")
    b.add_argument("--onnx", metavar="FILE", default=None, help="its export (default: exported to a temp file)")
    b.add_argument("--steps", type=positive_int, default=2000, help="batch-1 calls timed for each (default 2000)")
    b.add_argument("--seed", type=nonneg_int, default=0)
    b.add_argument("--torch-threads", type=positive_int, default=None,
                   help="torch.set_num_threads for the agent (default: the model's config.torch_threads, 1)")
    b.add_argument("--realtime", action="store_true",
                   help="time both under SCHED_FIFO (if permitted), so that other jobs cannot preempt the calls")
    b.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    b.set_defaults(func=cmd_bench_act)


def cmd_export(args: argparse.Namespace) -> int:
    """Handler of `uavnav export`: :func:`uavnav.api.export`, then its summary."""
    from uavnav import api

    if args.opset < 17:
        raise ValueError(f"--opset {args.opset} is not allowed; use 17 or later")
    res = api.export(args.model, args.out, opset=args.opset)
    if args.json:
        print_json(res)
    else:
        key, diff = next((k, v) for k, v in res["check"].items() if k.startswith("max_abs_"))
        head = "Q" if key == "max_abs_q_diff" else key[len("max_abs_"):-len("_diff")]      # a peer's "logits"
        print(f"{res['algorithm']} -> {res['out']} ({res['bytes']} bytes, opset {res['opset']}); inputs "
              f"{', '.join(res['inputs'])}; outputs {', '.join(res['outputs'])}; max |d{head}| vs the agent "
              f"{diff:.2g}")
    return 0


def cmd_bench_act(args: argparse.Namespace) -> int:
    """Handler of `uavnav bench act`: :func:`uavnav.deploy.bench.bench_act`, then its figures."""
    from uavnav.deploy.bench import bench_act

    res = bench_act(args.model, onnx=args.onnx, steps=args.steps, seed=args.seed, torch_threads=args.torch_threads,
                    realtime=args.realtime)
    if args.json:
        print_json(res)
    else:
        print(f"{res['algo']} act at batch 1: torch p50 {res['torch_us_p50']} us, p99 {res['torch_us_p99']} us; "
              f"onnx p50 {res['onnx_us_p50']} us, p99 {res['onnx_us_p99']} us; ratio {res['ratio']}; batch 256: "
              f"torch {res['torch_batch256_steps_per_s']} / onnx {res['onnx_batch256_steps_per_s']} env-steps/s")
    return 0
