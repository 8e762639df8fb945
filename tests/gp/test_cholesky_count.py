"""The binary Laplace LML gradient at its O(N^3) floor (issue 12 item 3): one factorisation of
``B`` at the mode and one inverse from it, no N x N triangular solve, and still exact (a dense
transcription of RW Alg. 5.1 and finite differences, in the likelihood tails too)."""

from __future__ import annotations

import numpy as np
import pytest

from terragp.gp import GPClassifier, LogMean, berczi_kernel
from terragp.gp import inference as inf
from terragp.gp.kernels import ConstantKernel, SquaredExponential
from terragp.gp.likelihoods import get_likelihood
from terragp.gp.means import ConstantMean


def _dense_alg51(post, K, dKs, dms):
    """RW Alg. 5.1 lines 7-15 written out with dense inverses (the reference)."""
    n = K.shape[0]
    sW = np.sqrt(post.W)
    B = np.eye(n) + sW[:, None] * K * sW[None, :]
    R = sW[:, None] * np.linalg.inv(B) * sW[None, :]
    Sigma = K - K @ R @ K  # (K^-1 + W)^-1
    s2 = 0.5 * np.diag(Sigma) * post.d3
    out = []
    for dK in dKs:
        s1 = 0.5 * post.a @ dK @ post.a - 0.5 * np.trace(R @ dK)
        b = dK @ post.grad
        out.append(s1 + s2 @ (b - K @ R @ b))
    for dm in dms.T:
        out.append(post.a @ dm + s2 @ (dm - K @ R @ dm))
    return np.array(out)


def _problem(rng, n=90, amp=2.0):
    X = np.abs(rng.normal(size=(n, 3))) * 0.4
    y = np.where(X[:, 0] - X[:, 1] + 0.1 * rng.normal(size=n) > 0.0, 1.0, -1.0)
    k = ConstantKernel(amp) * SquaredExponential(0.8)
    mu = LogMean(0.3, 2.0)
    return X, y, k, mu


@pytest.mark.parametrize("likelihood", ["logistic", "probit", "robust_logistic:0.05"])
@pytest.mark.parametrize("amp", [2.0, 1e4])
def test_gradient_equals_the_dense_algorithm(rng, likelihood, amp):
    X, y, k, mu = _problem(rng, amp=amp)
    K = k(X)
    post = inf.laplace_binary(K, y, mu(X), get_likelihood(likelihood), solver="cholesky")
    counts: dict = {}
    g = inf.laplace_binary_lml_gradient(post, K, k.gradient(X), mu.gradient(X), counts=counts)
    ref = _dense_alg51(post, K, list(k.gradient(X)), mu.gradient(X))
    # two orderings of the same algebra: at amp 1e4 (W K up to ~1e4) their roundoff reached a
    # relative 1.3e-8 in one run (BLAS summation order varies with threads), hence 1e-7 there
    rtol = 1e-8 if amp < 100 else 1e-7
    np.testing.assert_allclose(g, ref, rtol=rtol, atol=1e-9 * np.max(np.abs(ref)))
    assert counts["cho_inverse"] == 1
    if likelihood == "logistic":  # |d3| <= W: the O(N^2) identity everywhere
        assert counts["solve_columns"] == 0


def test_probit_tails_take_the_triangular_solve_and_match_finite_differences(rng,
                                                                           fd_gradient):
    # a huge prior variance puts most latents deep in the probit tails (W K tiny, |d3| > W)
    X, y, _, _ = _problem(rng, n=70)
    clf = GPClassifier(kernel=ConstantKernel(1e4) * SquaredExponential(0.8),
                       mean=ConstantMean(0.1), likelihood="probit", optimizer=None,
                       solver="cholesky").fit(X, y)
    post = clf.posterior_
    K = clf.kernel_(X)
    counts: dict = {}
    inf.laplace_binary_lml_gradient(post, K, clf.kernel_.gradient(X),
                                    clf.mean_.gradient(X), counts=counts)
    assert counts["solve_columns"] > 0
    theta = np.concatenate([clf.kernel_.theta, clf.mean_.theta])
    _, g = clf.log_marginal_likelihood(theta, eval_gradient=True)
    fd = fd_gradient(lambda t: clf.log_marginal_likelihood(t), theta, h=1e-4)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


@pytest.mark.filterwarnings("ignore::terragp.errors.ConvergenceWarning")
def test_robust_gradient_with_clipped_W_matches_finite_differences(rng, fd_gradient):
    """Where W is clipped the mode still moves with theta through the true Hessian:
    ``df_hat = (I + K W)^-1 dK grad`` with W < 0 there (a rank-|C| Woodbury correction).

    With W+ Newton converges only linearly, so the mode is polished far below the default
    tolerance: the finite differences see every digit of it."""
    X, y, _, _ = _problem(rng, n=80)
    y[:6] = -y[:6]  # contradicted labels: W < 0 there, clipped to 0
    clf = GPClassifier(kernel=berczi_kernel(20.0, 1.0), mean=LogMean(0.3, 2.0),
                       likelihood="robust_logistic:0.1", optimizer=None, solver="cholesky",
                       newton_tol=1e-20, max_iter_newton=400).fit(X, y)
    assert clf.posterior_.W_raw is not None and np.sum(clf.posterior_.W == 0) > 0
    theta = np.concatenate([clf.kernel_.theta, clf.mean_.theta])
    _, g = clf.log_marginal_likelihood(theta, eval_gradient=True)
    fd = fd_gradient(lambda t: clf.log_marginal_likelihood(t), theta)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_lml_and_gradient_factorise_once_and_invert_once(rng, monkeypatch):
    """With CG Newton the optimiser's objective holds one Cholesky (of B at the mode), one
    inverse from it, and no triangular solve with N right-hand sides."""
    X, y, k, mu = _problem(rng, n=120)
    calls = {"cholesky": [], "solve": []}
    real_chol, real_solve = inf.factor_B, inf.solve_lower

    def chol(K, sW):
        calls["cholesky"].append(K.shape[0])
        return real_chol(K, sW)

    def solve(L, B):
        calls["solve"].append(np.shape(B))
        return real_solve(L, B)

    monkeypatch.setattr(inf, "factor_B", chol)
    monkeypatch.setattr(inf, "solve_lower", solve)
    clf = GPClassifier(kernel=k, mean=mu, optimizer=None, solver="cg").fit(X, y)
    calls["cholesky"].clear()
    theta = np.concatenate([clf.kernel_.theta, clf.mean_.theta]) + 0.05
    lml, g = clf.log_marginal_likelihood(theta, eval_gradient=True)
    assert calls["cholesky"] == [120]
    assert all(len(s) == 1 or s[1] < 120 for s in calls["solve"])
    assert np.all(np.isfinite(g)) and np.isfinite(lml)
