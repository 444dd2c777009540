"""What every subcommand module shares: argparse types, plain help texts and the JSON line."""

from __future__ import annotations

import argparse
import json
import math
import re
from typing import Any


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


def finite_nonneg(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite non-negative number, got {text!r}")
    return v



def share_range(text: str) -> float:
    """argparse type of ``--share-range``: metres (a number >= 0) or ``inf`` (every UAV)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of metres >= 0 or inf, got {text!r}") from None
    if math.isnan(v) or v < 0 or (math.isinf(v) and text.strip().lower() not in ("inf", "+inf", "infinity")):
        raise argparse.ArgumentTypeError(f"expected a number of metres >= 0 or inf, got {text!r}")
    return v


def plain(text: str | None) -> str | None:
    """Help text without reST markup: ``x``, `x` and :role:`x` become x."""
    if text is None:
        return None
    text = re.sub(r":[a-z]+:`([^`]+)`", r"\1", text)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    return re.sub(r"`([^`]+)`", r"\1", text)
