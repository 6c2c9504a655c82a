"""argparse value types shared by the command-line tools: a bad number is exit 2 naming the option."""
from __future__ import annotations

import argparse
import math

__all__ = ["finite", "positive"]


def finite(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number")
    return v


def positive(text: str) -> float:
    """A finite number > 0."""
    v = finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v
