"""Explicit, seeded randomness: every function that draws takes ``rng``."""

from __future__ import annotations

import numpy as np

__all__ = ["as_generator", "RNGLike"]

RNGLike = np.random.Generator | int | None


def as_generator(rng: RNGLike) -> np.random.Generator:
    """Return a ``numpy.random.Generator`` from a generator, a seed, or ``None``.

    ``None`` gives a generator seeded from the OS: only for interactive use; every experiment in
    terragp passes an explicit seed.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")
