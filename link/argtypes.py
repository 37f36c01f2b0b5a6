"""argparse types shared by the StateFly command lines (``linktest``, ``perception``).

Here, in the lowest package, so that any CLI can import them without loading more than
argparse: ``perception``'s start-up and ``--help`` stay free of torch and pymavlink.
"""

from __future__ import annotations

import argparse


def seed(text: str) -> int:
    """A ``--seed``: numpy's generators take only non-negative integers."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {value}")
    return value
