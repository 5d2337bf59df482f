"""Seeded random streams: one independent numpy Generator per named random process.

Every stream is derived from ``scenario.seed`` and a stable hash of its name
(``SeedSequence(seed, spawn_key=(crc32(name),))``), so adding a new random
process never shifts the numbers of the others, and the same seed always gives
the same numbers.
"""

from __future__ import annotations

import zlib

import numpy as np


def stream(seed: int, name: str) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),))))


class NormalBlocks:
    """Standard normal draws of a fixed width, generated in blocks (a numpy call per draw is slow).

    ``next()`` returns a list of ``width`` Python floats. The sequence depends only on the
    generator and the width, not on the block size. A block is kept as one flat list of floats
    (row-major: the rows of ``standard_normal((block, width))``), not a list of row lists: a
    thousand long-lived little lists per block would feed the cyclic garbage collector.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 1024) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        self._flat: list[float] = []
        self._i = 0  # index of the next draw's first value in _flat

    def _refill(self) -> None:
        self._flat = self._rng.standard_normal((self._block, self._width)).ravel().tolist()
        self._i = 0

    def next(self) -> list[float]:
        i = self._i
        if i >= len(self._flat):
            self._refill()
            i = 0
        j = i + self._width
        self._i = j
        return self._flat[i:j]

    def take_rest_flat(self) -> list[float]:
        """All draws left in the current block (a new block if none is left), flat: the values of
        the coming ``next()`` calls one after the other."""
        if self._i >= len(self._flat):
            self._refill()
        i = self._i
        rest = self._flat[i:] if i else self._flat
        self._i = len(self._flat)
        return rest


class UniformBlocks:
    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self._rng = rng
        self._block = block
        self._vals: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._vals):
            self._vals = self._rng.random(self._block).tolist()
            self._i = 0
        v = self._vals[self._i]
        self._i += 1
        return v
