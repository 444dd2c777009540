"""The `uavnav` command (console script ``uavnav = "uavnav.cli:main"``; also ``python -m uavnav.cli``).

The only layer that builds argparse parsers or prints for the user; nothing outside ``uavnav.cli`` imports
it (``tests/test_layers.py``). :mod:`uavnav.cli.main` builds the parser and runs a command; the subcommands
live in :mod:`uavnav.cli.misc` (bench env, render), :mod:`uavnav.cli.train` (train, bench train),
:mod:`uavnav.cli.evaluate`, :mod:`uavnav.cli.reproduce` (reproduce, demo) and :mod:`uavnav.cli.deploy`
(export, bench act); each parses its arguments, calls the library (:mod:`uavnav.api`) and prints.
"""

from uavnav.cli.common import nonneg_int, plain, positive_int, print_json
from uavnav.cli.main import build_parser, main

__all__ = ["main", "build_parser", "print_json", "positive_int", "nonneg_int", "plain"]
