"""Argument types of the command line: a bad number is argparse's one-line error and exit 2."""

from __future__ import annotations

import argparse
import math


def seed(text: str) -> int:
    """A seed: an integer in [0, 2^64)."""
    value = _int(text)
    if not 0 <= value < 2**64:
        raise argparse.ArgumentTypeError(f"a seed is an integer in [0, 2^64), got {text}")
    return value


def count(text: str) -> int:
    """A count of hops, runs or repeats: an integer in [1, 10^9]."""
    value = _int(text)
    if not 1 <= value <= 10**9:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, 10^9], got {text}")
    return value


def threads(text: str) -> int:
    """A thread count: 0 (one per core) to 1024."""
    value = _int(text)
    if not 0 <= value <= 1024:
        raise argparse.ArgumentTypeError(
            f"threads must be an integer in [0, 1024] (0: one per core), got {text}"
        )
    return value


def positive(text: str) -> float:
    """A finite number above 0."""
    value = _float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def non_negative(text: str) -> float:
    """A finite number, 0 or above."""
    value = _float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def fraction(text: str) -> float:
    """A finite number in [0, 1)."""
    value = _float(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {text}")
    return value


def finite(text: str) -> float:
    """Any finite number."""
    return _float(text)


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value
