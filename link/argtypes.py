"""Validation of numbers and files shared by the StateFly command lines and config loaders.

Here, in the lowest package, so that any CLI can import it without loading more than
argparse: ``perception``'s start-up and ``--help`` stay free of torch and pymavlink.

Every check raises ``ValueError`` with a one-line message naming the value (the config
loaders' convention); the argparse types wrap the same checks in
``argparse.ArgumentTypeError``, which argparse prints as ``PROG: error: argument --x: ...``
with exit status 2. What is refused everywhere: NaN and infinities, numbers out of their
range (a duration of 1e300 s overflows the integer-nanosecond clock), integers beyond
numpy's 64-bit seeds, files that are not UTF-8 text.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

#: numpy's SeedSequence takes any non-negative int, but the wire and the node pass seeds
#: on as 64-bit integers: 0 .. 2**63 - 1.
MAX_SEED = 2**63 - 1
#: The longest simulated flight or wait a command accepts (s): a day, far inside the
#: integer-nanosecond clock's range.
MAX_DURATION_S = 86_400.0


def check_number(name: str, value: object, *, low: float | None = None,
                 high: float | None = None, low_open: bool = False,
                 integer: bool = False) -> float | int:
    """``value`` if it is a finite number (an int if ``integer``) within [low, high]
    (``low_open``: above ``low``); else ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if integer and not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        bound = ("positive" if low_open else "non-negative") if low == 0 else (
            f"{'>' if low_open else '>='} {low:g}")
        raise ValueError(f"{name} must be {bound}, got {value:g}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be <= {high:g}, got {value:g}")
    return value


#: What a seed must be, in the words of every refusal (config loaders and ``--seed``).
SEED_RANGE = "a non-negative integer below 2**63"


def check_seed(name: str, value: object) -> int:
    """A seed: an integer in 0 .. :data:`MAX_SEED`; else one ValueError for every way of
    missing it (a float, a bool, a negative or too large int), naming ``name``."""
    try:
        return int(check_number(name, value, low=0, high=MAX_SEED, integer=True))
    except ValueError:
        raise ValueError(f"{name} must be {SEED_RANGE}, got {value!r}") from None


def number(kind: type = float, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, what: str | None = None) -> Callable[[str], float | int]:
    """An argparse type: ``kind`` (int or float) parsed from the text, then
    :func:`check_number`; ``what`` names the accepted values in the error instead
    ("must be WHAT, got TEXT")."""

    def parse(text: str) -> float | int:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be {what or ('an integer' if kind is int else 'a number')}, "
                f"got {text!r}") from None
        try:
            return check_number("the value", value, low=low, high=high, low_open=low_open,
                                integer=kind is int)
        except ValueError as exc:
            message = f"must be {what}, got {text}" if what else str(exc).removeprefix(
                "the value ")
            raise argparse.ArgumentTypeError(message) from None

    parse.__name__ = kind.__name__   # argparse names the type in "invalid ... value"
    return parse


def seed(text: str) -> int:
    """A ``--seed``: an integer in 0 .. :data:`MAX_SEED`."""
    return number(int, low=0, high=MAX_SEED, what=SEED_RANGE)(text)


#: ``--duration``-like options: seconds, above 0, at most a day.
duration = number(float, low=0.0, low_open=True, high=MAX_DURATION_S)
#: A moment in a flight (s): 0 .. a day.
moment = number(float, low=0.0, high=MAX_DURATION_S)
#: A probability.
probability = number(float, low=0.0, high=1.0, what="a probability in [0, 1]")


def read_text(path: str | os.PathLike[str], what: str = "file") -> str:
    """A UTF-8 text file's contents; ValueError naming it if it cannot be read or decoded."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text {what} (byte {exc.start})") from None
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad input in one line, ``PROG: error: ...``, and exit status 2
    (no usage dump: ``--help`` has it). Sub-command parsers inherit the class."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")
