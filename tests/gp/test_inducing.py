"""Inducing-input selection (terragp.gp.inducing)."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.gp import SquaredExponential
from terragp.gp.inducing import select_inducing


@pytest.fixture
def X():
    return np.random.default_rng(0).normal(size=(200, 3))


@pytest.mark.parametrize("method", ["kmeans++", "pivoted_cholesky"])
def test_distinct_training_rows(X, method):
    idx = select_inducing(X, 30, method, kernel=SquaredExponential(1.0), random_state=1)
    assert idx.shape == (30,) and np.unique(idx).size == 30
    assert idx.min() >= 0 and idx.max() < 200


def test_all_rows_when_m_is_n(X):
    assert np.array_equal(np.sort(select_inducing(X, 500, random_state=0)), np.arange(200))
    idx = select_inducing(X, 200, "pivoted_cholesky", kernel=SquaredExponential(1.0))
    assert np.array_equal(np.sort(idx), np.arange(200))


def test_kmeanspp_seeded(X):
    a = select_inducing(X, 20, random_state=3)
    assert np.array_equal(a, select_inducing(X, 20, random_state=3))


def test_duplicated_rows_still_distinct():
    X = np.repeat(np.arange(5.0)[:, None], 10, axis=0)  # 5 distinct points, 50 rows
    idx = select_inducing(X, 12, random_state=0)
    assert np.unique(idx).size == 12


def test_pivoted_cholesky_explains_the_kernel(X):
    k = SquaredExponential(1.5)
    idx = select_inducing(X, 60, "pivoted_cholesky", kernel=k)
    K = k(X)
    Kuu, Kxu = K[np.ix_(idx, idx)], K[:, idx]
    Q = Kxu @ np.linalg.solve(Kuu + 1e-10 * np.eye(60), Kxu.T)
    rand = np.random.default_rng(0).choice(200, 60, replace=False)
    Qr = K[:, rand] @ np.linalg.solve(K[np.ix_(rand, rand)] + 1e-10 * np.eye(60), K[rand])
    # greedy pivots leave less unexplained variance than random ones
    assert np.trace(K - Q) < np.trace(K - Qr)
    assert np.trace(K - Q) >= -1e-6


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_bad_m(X, bad):
    with pytest.raises(InputError, match="n_inducing"):
        select_inducing(X, bad)


def test_bad_method_and_missing_kernel(X):
    with pytest.raises(InputError, match="unknown inducing method"):
        select_inducing(X, 5, "random")
    with pytest.raises(InputError, match="needs the kernel"):
        select_inducing(X, 5, "pivoted_cholesky")
