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
import os
import re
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


def plain(text: str | None) -> str | None:
    """Help text without reST markup: ``x``, `x` and :role:`x` become x."""
    if text is None:
        return None
    text = re.sub(r":[a-z]+:`([^`]+)`", r"\1", text)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    return re.sub(r"`([^`]+)`", r"\1", text)


def _plain_help(parser: argparse.ArgumentParser) -> None:
    """Make every help text of ``parser`` and its subcommands plain; a subcommand without a description gets
    its one-line help as one."""
    parser.description = plain(parser.description)
    for action in parser._actions:
        action.help = plain(action.help)
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                if sub.description is None and helps.get(name):
                    sub.description = helps[name][0].upper() + helps[name][1:] + "."
                _plain_help(sub)
            for a in action._choices_actions:
                a.help = plain(a.help)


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
    _plain_help(parser)
    return parser


def _os_error(e: OSError) -> str:
    """One line for an OSError: the path(s) and what failed."""
    if e.filename is not None and e.strerror:
        where = str(e.filename) + (f" -> {e.filename2}" if e.filename2 is not None else "")
        return f"{where}: {e.strerror}"
    return str(e)


def _stdout_to_devnull() -> None:
    """After a broken pipe: point stdout at /dev/null so that flushing it at exit raises nothing more."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):    # no real file descriptor (e.g. captured by a test)
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `uavnav` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
        sys.stdout.flush()                # a closed pipe shows here, not at exit
    except BrokenPipeError:               # e.g. `uavnav evaluate ... | head`: the reader has gone; exit quietly
        _stdout_to_devnull()
        return 1
    except ValueError as e:
        print(f"uavnav: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:                  # a full disk, a read-only folder, ...: one line naming the path
        print(f"uavnav: error: {_os_error(e)}", file=sys.stderr)
        return 1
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
