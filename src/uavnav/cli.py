"""The `uavnav` command. Each area registers its own subcommands; heavy imports happen lazily.

    uavnav bench env      native batched env vs Gymnasium SyncVectorEnv
    uavnav render         an episode flown by a policy, to a GIF
    uavnav train          train an agent            (uavnav.agents.commands)
    uavnav bench train    training throughput       (uavnav.agents.commands)
    uavnav evaluate       the paper's indicators    (uavnav.eval.commands)
    uavnav reproduce      the paper's experiments   (uavnav.experiments.commands)
    uavnav export         a model as one ONNX file  (uavnav.deploy.commands)
    uavnav bench act      act latency, torch vs ONNX (uavnav.deploy.commands)
With ``--json`` the last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

COMMAND_MODULES = ("uavnav.commands", "uavnav.agents.commands", "uavnav.eval.commands",
                   "uavnav.experiments.commands", "uavnav.deploy.commands")


def print_json(obj: Any) -> None:
    """Print one JSON object on its own (last) line."""
    print(json.dumps(obj, sort_keys=True), flush=True)


def _int_at_least(lo: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return v

    parse.__name__ = f"{what.replace('-', '_')}_int"
    return parse


positive_int = _int_at_least(1, "positive")
"""argparse type: an integer >= 1."""
nonneg_int = _int_at_least(0, "non-negative")
"""argparse type: an integer >= 0."""


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with every area's subcommands registered."""
    parser = argparse.ArgumentParser(prog="uavnav", description="UAV navigation among fast drifting obstacles")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks (print figures; --json for one JSON line)")
    bench_sub = bench.add_subparsers(dest="bench_what", required=True)
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(sub, bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `uavnav` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except ValueError as e:
        print(f"uavnav: error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        if type(e).__name__ != "JobsFailed":
            raise
        print(f"uavnav: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("uavnav: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
