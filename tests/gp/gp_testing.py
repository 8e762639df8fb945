"""Shared helpers of the GP tests (imported as a plain module: pytest puts tests/gp on sys.path)."""

import numpy as np


def fd_gradient(f, theta, h=1e-5):
    """Central finite differences of a scalar function."""
    theta = np.asarray(theta, dtype=float)
    g = np.empty_like(theta)
    for j in range(theta.size):
        e = np.zeros_like(theta)
        e[j] = h
        g[j] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g
