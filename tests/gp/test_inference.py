"""The Laplace and exact-regression maths against scikit-learn, finite differences and closed
forms (RW 2006)."""

import warnings

import numpy as np
import pytest
from scipy.special import logsumexp
from sklearn.gaussian_process import GaussianProcessClassifier, GaussianProcessRegressor
from sklearn.gaussian_process import kernels as sk

from terragp.errors import ConvergenceWarning
from terragp.gp import GPClassifier, GPRegressor
from terragp.gp import inference as inf
from terragp.gp.kernels import ConstantKernel, SquaredExponential, berczi_kernel
from terragp.gp.likelihoods import Gaussian, Logistic
from terragp.gp.means import ConstantMean, LogMean


def _binary_data(rng, n=120, d=3):
    X = rng.normal(size=(n, d))
    y = (X[:, 0] + 0.6 * rng.normal(size=n) > 0.4).astype(int)
    return X, y


@pytest.mark.parametrize("solver", ["cholesky", "cg"])
def test_binary_laplace_matches_sklearn(rng, solver):
    X, y = _binary_data(rng)
    Xs = rng.normal(size=(40, 3))
    skc = GaussianProcessClassifier(kernel=sk.ConstantKernel(2.0) * sk.RBF(1.2),
                                    optimizer=None).fit(X, y)
    ours = GPClassifier(kernel=ConstantKernel(2.0) * SquaredExponential(1.2), optimizer=None,
                        solver=solver).fit(X, y)
    assert ours.log_marginal_likelihood_value_ == pytest.approx(
        skc.log_marginal_likelihood_value_, rel=1e-6)
    f_sk = skc.base_estimator_.f_cached
    assert np.max(np.abs(ours.posterior_.f_hat - f_sk)) <= 1e-6 * np.max(np.abs(f_sk))
    mu, var = ours.latent_mean_and_variance(Xs)
    mu_sk, var_sk = skc.latent_mean_and_variance(Xs)
    np.testing.assert_allclose(mu, mu_sk, rtol=1e-6, atol=1e-6 * np.max(np.abs(mu_sk)))
    np.testing.assert_allclose(var, var_sk, rtol=1e-6)
    # scikit-learn approximates the logistic-Gaussian integral by a mixture of five erfs
    # (RW sec. 3.9); its error is below about 1e-3, ours is below 1e-12.
    p = ours.predict_proba(Xs)
    p_sk = skc.predict_proba(Xs)
    assert np.max(np.abs(p - p_sk)) < 2e-3
    np.testing.assert_array_equal(ours.predict(Xs), skc.predict(Xs))


def test_paper_kernel_matches_sklearn(rng):
    X = rng.normal(size=(150, 25)) * 0.1
    y = (np.ptp(X, axis=1) > np.quantile(np.ptp(X, axis=1), 0.85)).astype(int)
    skk = (sk.ConstantKernel(5.0) * sk.RBF(np.sqrt(0.5))
           * sk.DotProduct(0.0, sigma_0_bounds="fixed"))
    skc = GaussianProcessClassifier(kernel=skk, optimizer=None).fit(X, y)
    ours = GPClassifier(kernel=berczi_kernel(5.0, 0.5), optimizer=None).fit(X, y)
    assert ours.log_marginal_likelihood_value_ == pytest.approx(
        skc.log_marginal_likelihood_value_, rel=1e-6)
    mu, var = ours.latent_mean_and_variance(X[:20])
    mu_sk, var_sk = skc.latent_mean_and_variance(X[:20])
    np.testing.assert_allclose(mu, mu_sk, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var, var_sk, rtol=1e-6)
    # and the LML gradient w.r.t. the kernel's log-hyperparameters agrees too
    _, g_sk = skc.log_marginal_likelihood(skc.kernel_.theta, eval_gradient=True)
    _, g = ours.log_marginal_likelihood(ours.kernel_.theta, eval_gradient=True)
    np.testing.assert_allclose(g, g_sk, rtol=1e-6)


def test_regression_matches_sklearn(rng):
    X = rng.normal(size=(60, 2))
    y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=60)
    Xs = rng.normal(size=(15, 2))
    s = GaussianProcessRegressor(kernel=sk.ConstantKernel(1.3) * sk.RBF(0.9), alpha=0.02,
                                 optimizer=None).fit(X, y)
    r = GPRegressor(kernel=ConstantKernel(1.3) * SquaredExponential(0.9), noise_variance=0.02,
                    optimizer=None).fit(X, y)
    assert r.log_marginal_likelihood_value_ == pytest.approx(s.log_marginal_likelihood_value_,
                                                             rel=1e-10)
    m, sd = r.predict(Xs, return_std=True)
    m2, sd2 = s.predict(Xs, return_std=True)
    np.testing.assert_allclose(m, m2, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(sd, sd2, rtol=1e-8)


def test_gpr_lml_gradient_matches_finite_differences(rng, fd_gradient):
    X = rng.normal(size=(30, 2))
    y = np.cos(X[:, 1]) + 0.5 + 0.1 * rng.normal(size=30)
    r = GPRegressor(kernel=ConstantKernel(1.0) * SquaredExponential(np.array([0.7, 1.4])),
                    mean=ConstantMean(0.2), noise_variance=0.05, optimizer=None).fit(X, y)
    theta = np.concatenate([r.kernel_.theta, np.log([0.05]), r.mean_.theta])
    lml, g = r.log_marginal_likelihood(theta, eval_gradient=True)
    np.testing.assert_allclose(g, fd_gradient(r.log_marginal_likelihood, theta),
                               rtol=1e-6, atol=1e-8)
    # theta=None means the fitted hyperparameters
    lml0, g0 = r.log_marginal_likelihood(eval_gradient=True)
    assert lml0 == pytest.approx(r.log_marginal_likelihood_value_, rel=1e-12)
    np.testing.assert_allclose(g0, g, rtol=1e-10)
    fixed = GPRegressor(kernel=ConstantKernel(1.0) * SquaredExponential(0.7),
                        mean=ConstantMean(0.2), noise_variance=0.05,
                        noise_variance_bounds="fixed", optimizer=None).fit(X, y)
    lml1, g1 = fixed.log_marginal_likelihood(eval_gradient=True)
    th1 = np.concatenate([fixed.kernel_.theta, fixed.mean_.theta])
    assert lml1 == pytest.approx(fixed.log_marginal_likelihood(th1), rel=1e-12)
    np.testing.assert_allclose(g1, fd_gradient(fixed.log_marginal_likelihood, th1),
                               rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("likelihood", ["logistic", "probit"])
def test_binary_lml_gradient_with_log_mean(rng, likelihood, fd_gradient):
    X, y = _binary_data(rng, n=70, d=4)
    X *= 0.3
    clf = GPClassifier(kernel=berczi_kernel(2.0, 1.5), mean=LogMean(0.4, 2.0),
                       likelihood=likelihood, optimizer=None, solver="cholesky").fit(X, y)
    theta = np.concatenate([clf.kernel_.theta, clf.mean_.theta])
    lml, g = clf.log_marginal_likelihood(theta, eval_gradient=True)
    fd = fd_gradient(lambda t: clf.log_marginal_likelihood(t), theta)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_multiclass_lml_gradient_and_dense_lml(rng, fd_gradient):
    n, C = 60, 3
    X = rng.normal(size=(n, 2))
    yc = np.digitize(X[:, 0] + 0.3 * X[:, 1], [-0.5, 0.5])
    clf = GPClassifier(kernel=ConstantKernel(1.5) * SquaredExponential(0.8),
                       mean=ConstantMean(0.2), optimizer=None).fit(X, yc)
    theta = np.concatenate([clf.kernel_.theta, clf.mean_.theta])
    lml, g = clf.log_marginal_likelihood(theta, eval_gradient=True)
    fd = fd_gradient(lambda t: clf.log_marginal_likelihood(t), theta)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    # the LML equals Psi(f_hat) - 1/2 log|I + W K| computed densely in (NC) x (NC)
    post = clf.posterior_
    K = clf.kernel_(X)
    pi = post.pi
    W = np.zeros((n * C, n * C))
    for i in range(n):
        idx = np.arange(C) * n + i
        W[np.ix_(idx, idx)] = np.diag(pi[i]) - np.outer(pi[i], pi[i])
    logdet = np.linalg.slogdet(np.eye(n * C) + np.kron(np.eye(C), K) @ W)[1]
    Y = np.eye(C)[yc]
    F = post.f_hat
    psi = -0.5 * np.sum(post.a * (F - 0.2)) + np.sum(Y * F) - logsumexp(F, axis=1).sum()
    assert post.lml == pytest.approx(psi - 0.5 * logdet, rel=1e-10)
    # at the mode a = K^-1 (f - m) = y - pi (RW eq. 3.38)
    np.testing.assert_allclose(post.a, Y - pi, atol=1e-7)


def test_laplace_with_gaussian_likelihood_is_exact_regression(rng):
    X = rng.normal(size=(40, 2))
    y = np.sin(2 * X[:, 0]) + 0.2 * rng.normal(size=40)
    k = ConstantKernel(1.1) * SquaredExponential(0.7)
    m = np.full(40, 0.3)
    K = k(X)
    lap = inf.laplace_binary(K, y, m, Gaussian(0.05), solver="cholesky")
    ex = inf.exact_posterior(K, y, m, 0.05)
    assert lap.lml == pytest.approx(ex.lml, rel=1e-10)
    Xs = rng.normal(size=(10, 2))
    mu_l, var_l = inf.laplace_binary_predict(lap, k(X, Xs), k.diag(Xs), np.full(10, 0.3))
    mu_e, var_e = inf.exact_predict(ex, k(X, Xs), k.diag(Xs), np.full(10, 0.3))
    np.testing.assert_allclose(mu_l, mu_e, rtol=1e-8)
    np.testing.assert_allclose(var_l, var_e, rtol=1e-8)
    assert lap.n_newton <= 2  # Newton is exact for a quadratic objective


def test_cg_and_cholesky_newton_agree_and_cg_factorises_once(rng):
    X, y = _binary_data(rng, n=300, d=5)
    k = ConstantKernel(3.0) * SquaredExponential(1.5)
    K = k(X)
    ys = 2.0 * y - 1
    a = inf.laplace_binary(K, ys, np.zeros(300), Logistic(), solver="cholesky")
    b = inf.laplace_binary(K, ys, np.zeros(300), Logistic(), solver="cg")
    assert a.lml == pytest.approx(b.lml, rel=1e-9)
    np.testing.assert_allclose(a.f_hat, b.f_hat, atol=1e-6)
    assert a.n_factorisations == a.n_newton + 1
    assert b.n_factorisations == 1


#: the cap's warning says how far from the stopping rule the last step was
_STALL = r"after 1 Newton iterations .*\(last step: objective gain \d.*, largest latent change \d"


def test_newton_cap_warns(rng):
    X, y = _binary_data(rng, n=50)
    with pytest.warns(ConvergenceWarning, match=_STALL):
        GPClassifier(optimizer=None, max_iter_newton=1).fit(X, y)


def test_sparse_newton_cap_warns(rng):
    X, y = _binary_data(rng, n=60)
    with pytest.warns(ConvergenceWarning, match="sparse Laplace mode finding stopped " + _STALL):
        GPClassifier(optimizer=None, max_iter_newton=1, n_inducing=20).fit(X, y)


def test_newton_line_search_handles_extreme_prior(rng):
    # A huge prior variance makes plain Newton overshoot; the line search keeps Psi rising.
    X, y = _binary_data(rng, n=80)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        clf = GPClassifier(kernel=ConstantKernel(1e4) * SquaredExponential(0.3), optimizer=None,
                           likelihood="probit").fit(X, y)
    assert np.isfinite(clf.log_marginal_likelihood_value_)


def test_multiclass_probabilities_mc_and_qmc(rng):
    X = rng.normal(size=(90, 2))
    yc = np.digitize(X[:, 0], [-0.5, 0.5])
    Xs = rng.normal(size=(12, 2))
    k = ConstantKernel(2.0) * SquaredExponential(1.0)
    mc = GPClassifier(kernel=k, optimizer=None, proba_method="mc", n_samples=20000,
                      random_state=3).fit(X, yc).predict_proba(Xs)
    qmc = GPClassifier(kernel=k, optimizer=None, proba_method="qmc",
                       n_samples=4096).fit(X, yc).predict_proba(Xs)
    np.testing.assert_allclose(mc.sum(axis=1), 1.0)
    np.testing.assert_allclose(qmc.sum(axis=1), 1.0)
    assert np.max(np.abs(mc - qmc)) < 0.02
    again = GPClassifier(kernel=k, optimizer=None, proba_method="mc", n_samples=20000,
                         random_state=3).fit(X, yc).predict_proba(Xs)
    np.testing.assert_array_equal(mc, again)  # seeded


def test_lml_optimisation_improves_lml(rng):
    X, y = _binary_data(rng, n=80)
    fixed = GPClassifier(kernel=ConstantKernel(1.0) * SquaredExponential(1.0),
                         optimizer=None).fit(X, y)
    opt = GPClassifier(kernel=ConstantKernel(1.0) * SquaredExponential(1.0),
                       n_restarts_optimizer=1, random_state=0).fit(X, y)
    assert opt.log_marginal_likelihood_value_ >= fixed.log_marginal_likelihood_value_
    r = GPRegressor(n_restarts_optimizer=1, random_state=0).fit(X, X[:, 0] ** 2)
    r0 = GPRegressor(optimizer=None).fit(X, X[:, 0] ** 2)
    assert r.log_marginal_likelihood_value_ >= r0.log_marginal_likelihood_value_
