import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _fd_gradient(f, theta, h=1e-5):
    """Central finite differences of a scalar function."""
    theta = np.asarray(theta, dtype=float)
    g = np.empty_like(theta)
    for j in range(theta.size):
        e = np.zeros_like(theta)
        e[j] = h
        g[j] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g


@pytest.fixture
def fd_gradient():
    """Central finite differences: ``fd_gradient(f, theta, h=1e-5)``."""
    return _fd_gradient
