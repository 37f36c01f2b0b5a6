"""Standard normal draws for the sensors that take one or two per sample.

A numpy call costs ~1 µs before it draws anything, more than the sample's own arithmetic,
so the draws are taken in blocks and handed out one by one. numpy's ``Generator`` fills an
array draw by draw, so the values and their order are exactly those of drawing them one
at a time: a sensor's readings do not depend on the block size. Drawing ahead is only
invisible because each sensor owns its generator (docs/design.md, Randomness).
"""

from __future__ import annotations

import numpy as np

#: Draws per numpy call: seconds of samples at the flow and range rates.
BLOCK_DRAWS = 1024


class NormalStream:
    """N(0, 1) draws from ``rng``, in the order the generator gives them."""

    __slots__ = ("_block", "_next", "_rng", "_values")

    def __init__(self, rng: np.random.Generator, block: int = BLOCK_DRAWS) -> None:
        if block < 1:
            raise ValueError(f"block must be at least 1, got {block}")
        self._rng = rng
        self._block = block
        self._values: list[float] = []
        self._next = 0

    def draw(self) -> float:
        """The next standard normal value."""
        if self._next == len(self._values):
            self._values = self._rng.standard_normal(self._block).tolist()
            self._next = 0
        value = self._values[self._next]
        self._next += 1
        return value
