"""The parser of the `uavnav` command and its entry point: every subcommand module registers its own.

    uavnav bench env      native batched env vs Gymnasium SyncVectorEnv   (uavnav.cli.misc)
    uavnav render         an episode flown by a policy, to a GIF          (uavnav.cli.misc)
    uavnav train          train an agent                                  (uavnav.cli.train)
    uavnav bench train    training throughput                             (uavnav.cli.train)
    uavnav evaluate       the paper's indicators                          (uavnav.cli.evaluate)
    uavnav bench eval     evaluation speed: episodes/s, frames/s          (uavnav.cli.evaluate)
    uavnav reproduce      the paper's experiments                         (uavnav.cli.reproduce)
    uavnav demo           the shipped Layered-RQN on Table 3's protocol   (uavnav.cli.reproduce)
    uavnav export         a model as one ONNX file                        (uavnav.cli.deploy)
    uavnav bench act      act latency, torch vs ONNX                      (uavnav.cli.deploy)
    uavnav bench swarm    batched multi-UAV swarm vs PettingZoo one world (uavnav.cli.swarm)

The handlers parse, call the library (:mod:`uavnav.api` and the areas' own functions) and print; heavy
imports happen lazily. With ``--json`` the last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from uavnav.cli.common import plain
from uavnav.errors import UavnavError

COMMAND_MODULES = ("uavnav.cli.misc", "uavnav.cli.train", "uavnav.cli.evaluate", "uavnav.cli.reproduce",
                   "uavnav.cli.deploy", "uavnav.cli.swarm")
"""The subcommand modules, in the order they register (their ``register(sub, bench_sub)``)."""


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
    """The full parser, with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="uavnav", description="UAV navigation among fast drifting obstacles")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks (print figures; --json for one JSON line)")
    bench_sub = bench.add_subparsers(dest="bench_what", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub, bench_sub)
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
    except UavnavError as e:              # e.g. uavnav.experiments.executors.JobsFailed
        print(f"uavnav: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("uavnav: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)
