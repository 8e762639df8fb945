"""The fast paths of the exact LML + gradient (issue 12): kernel derivative terms, the
lower-triangle reads of ``B^-1``, the warm start at the mode, and the k-means++ seeding.

Each fast path is checked against the plain computation it replaces."""

from __future__ import annotations

import numpy as np
import pytest

from terragp._linalg import (
    cho_inverse,
    cholesky,
    scale_outer,
    sym_lower_inner,
    sym_lower_rowsums,
    sym_matvec,
)
from terragp.errors import InputError
from terragp.gp import GPClassifier, LogMean, berczi_kernel
from terragp.gp import inference as inf
from terragp.gp.inducing import kmeans_plusplus_inducing
from terragp.gp.kernels import (
    ConstantKernel,
    DotProduct,
    Product,
    SquaredExponential,
    WhiteKernel,
)
from terragp.gp.likelihoods import get_likelihood

KERNELS = [
    berczi_kernel(2.0, 1.5),
    ConstantKernel(2.0) * SquaredExponential([1.0, 2.0, 0.5]),
    SquaredExponential(1.3) + WhiteKernel(0.1),
    ConstantKernel(1.5) * SquaredExponential(0.7) * DotProduct(0.5),
    SquaredExponential(1.3) * DotProduct(0.5, "fixed"),
    DotProduct() * (SquaredExponential(2.0, "fixed") * ConstantKernel(2.0)),
    WhiteKernel(0.2) * ConstantKernel(3.0),
]


def _plain(k, X, Y=None):
    """The kernel evaluated factor by factor (no fused path)."""
    if isinstance(k, Product):
        return _plain(k.k1, X, Y) * _plain(k.k2, X, Y)
    return k._K(X, Y)


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_value_and_gradient_terms_are_the_derivatives(rng, kernel):
    X = rng.normal(size=(40, 3))
    Y = rng.normal(size=(7, 3))
    np.testing.assert_allclose(kernel(X), _plain(kernel, X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(kernel(X, Y), _plain(kernel, X, Y), rtol=1e-12, atol=1e-12)
    K, terms = kernel.value_and_gradient(X)
    np.testing.assert_allclose(K, kernel(X), rtol=1e-13, atol=1e-13)
    dKs = list(kernel.gradient(X))
    got = []
    for t in terms:
        base = K if t.matrix is None else (K * t.matrix() if t.is_factor else t.matrix())
        got.append(t.scale * base)
    assert len(got) == len(dKs) == kernel.n_dims
    for g, dK in zip(got, dKs, strict=True):
        np.testing.assert_allclose(g, dK, rtol=1e-11, atol=1e-12)


def test_symmetric_lower_triangle_helpers(rng):
    n = 61
    A = rng.normal(size=(n, n))
    L, _ = cholesky(A @ A.T + n * np.eye(n))
    Bl = cho_inverse(L, mirror=False)
    B = cho_inverse(L)
    assert np.all(np.triu(Bl, 1) == 0.0)
    M = rng.normal(size=(n, n))
    M = M + M.T
    for MM in (M, np.asfortranarray(M)):
        np.testing.assert_allclose(sym_lower_inner(Bl, MM), np.sum(B * MM), rtol=1e-12)
        np.testing.assert_allclose(sym_lower_rowsums(Bl, MM), np.sum(B * MM, axis=1),
                                   rtol=1e-12, atol=1e-14)
    v = rng.normal(size=(n, 3))
    np.testing.assert_allclose(sym_matvec(Bl, v), B @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sym_matvec(M, v[:, 0]), M @ v[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sym_matvec(M, rng.normal(size=(n, 12))).shape, (n, 12))
    d = rng.random(n)
    out = scale_outer(M, d, add_diagonal=1.0, out=np.empty_like(M), block=64)
    np.testing.assert_allclose(out, d[:, None] * M * d[None, :] + np.eye(n), rtol=1e-14)
    Bs = np.array(Bl, order="F")
    scale_outer(Bs, d, lower_only=True, block=64)
    np.testing.assert_allclose(Bs, np.tril(d[:, None] * B * d[None, :]), rtol=1e-13)


@pytest.mark.parametrize("likelihood", ["logistic", "probit", "robust_logistic:0.05"])
def test_gradient_from_terms_equals_gradient_from_matrices(rng, likelihood):
    X = np.abs(rng.normal(size=(80, 3))) * 0.5
    y = np.where(X[:, 0] - X[:, 1] + 0.1 * rng.normal(size=80) > 0.0, 1.0, -1.0)
    k, mu = berczi_kernel(2.0, 1.2), LogMean(0.3, 2.0)
    K, terms = k.value_and_gradient(X)
    post = inf.laplace_binary(K, y, mu(X), get_likelihood(likelihood), solver="cholesky")
    g_mat = inf.laplace_binary_lml_gradient(post, K, k.gradient(X), mu.gradient(X))
    g_terms = inf.laplace_binary_lml_gradient(post, K, terms, mu.gradient(X), overwrite_L=True)
    np.testing.assert_allclose(g_terms, g_mat, rtol=1e-10, atol=1e-12)


def test_warm_start_at_the_mode_takes_no_newton_step(rng):
    X = np.abs(rng.normal(size=(120, 4)))
    y = (X[:, 0] > X[:, 1]).astype(int)
    clf = GPClassifier(kernel=berczi_kernel(2.0, 1.0), mean=LogMean(1.0, 1.0),
                       optimizer=None).fit(X, y)
    post = clf.posterior_
    K = clf.kernel_(X)
    again = inf.laplace_binary(K, clf.y_train_, clf.mean_(X), clf.likelihood_, a0=post.a)
    assert again.n_newton == 0 and again.converged
    np.testing.assert_allclose(again.lml, post.lml, rtol=1e-12)
    # elsewhere the warm start is not the mode: Newton steps are taken
    k2 = clf.kernel_.clone_with_theta(clf.kernel_.theta + 0.3)
    moved = inf.laplace_binary(k2(X), clf.y_train_, clf.mean_(X), clf.likelihood_, a0=post.a)
    assert moved.n_newton > 0
    cold = inf.laplace_binary(k2(X), clf.y_train_, clf.mean_(X), clf.likelihood_)
    np.testing.assert_allclose(moved.f_hat, cold.f_hat, atol=1e-5)


def test_kmeanspp_equals_scikit_learn(rng):
    from sklearn.cluster import kmeans_plusplus

    X = rng.normal(size=(300, 4))
    for seed in (0, 7):
        sk_seed = int(np.random.default_rng(seed).integers(2**31))
        for trials in (1, 3, None):  # None: scikit-learn's greedy default, 2 + log m
            _, ref = kmeans_plusplus(X, 25, random_state=sk_seed, n_local_trials=trials)
            got = kmeans_plusplus_inducing(X, 25, np.random.default_rng(seed),
                                           n_local_trials=trials)
            np.testing.assert_array_equal(got, ref)
    # the default is one draw per centre, and it differs from the greedy choice
    one = kmeans_plusplus_inducing(X, 25, 0)
    np.testing.assert_array_equal(one, kmeans_plusplus_inducing(X, 25, 0, n_local_trials=1))
    assert not np.array_equal(one, kmeans_plusplus_inducing(X, 25, 0, n_local_trials=None))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_kmeanspp_rejects_bad_trials(bad):
    with pytest.raises(InputError, match="n_local_trials"):
        kmeans_plusplus_inducing(np.zeros((10, 2)) + np.arange(10)[:, None], 3, 0,
                                 n_local_trials=bad)
