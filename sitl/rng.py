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
    generator and the width, not on the block size.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 1024) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self._width)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row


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
