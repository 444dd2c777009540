"""The base of the errors that uavnav raises for a user to read (the `uavnav` command prints them on one line).

This module imports nothing from uavnav, so every layer may use it.
"""

from __future__ import annotations


class UavnavError(Exception):
    """An error whose message is meant for the user; the command line prints it and exits 1."""
