"""Argument types the subcommands share: numbers that must make sense, checked by argparse.

A value that parses as a float but means nothing (``nan``, ``inf``, a negative
duration, a marker a kilometre wide) is refused with argparse's one-line usage
error and exit status 2, before the command starts.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _finite(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number of {what}, got {text!r}")
    return value


def seconds(text: str) -> float:
    """Seconds: a finite number greater than 0."""
    value = _finite(text, "seconds")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def metres(upper: float) -> Callable[[str], float]:
    """A length in metres: finite, greater than 0 and at most ``upper``."""

    def parse(text: str) -> float:
        value = _finite(text, "metres")
        if not 0 < value <= upper:
            raise argparse.ArgumentTypeError(f"expected metres in (0, {upper:g}], got {text!r}")
        return value

    return parse


def count(text: str) -> int:
    """A whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {text!r}")
    return value
