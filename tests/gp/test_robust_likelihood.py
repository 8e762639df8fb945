"""The epsilon-contaminated logistic (issue 10): derivatives, probabilities, Laplace with W < 0."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit

from terragp.gp import GPClassifier, LogMean, RobustLogistic, berczi_kernel
from terragp.gp import inference as inf
from terragp.gp.kernels import ConstantKernel, SquaredExponential
from terragp.gp.likelihoods import Logistic, Probit, get_likelihood
from terragp.gp.serialize import estimator_from_state, estimator_to_state

F = np.linspace(-25.0, 25.0, 201)


@pytest.mark.parametrize("eps", [1e-3, 0.1, 0.5, 0.9])
@pytest.mark.parametrize("y", [1.0, -1.0])
def test_log_likelihood_is_the_mixture(eps, y):
    lp = RobustLogistic(eps).derivatives(np.full_like(F, y), F)[0]
    np.testing.assert_allclose(np.exp(lp), eps / 2 + (1 - eps) * expit(y * F), rtol=1e-13)


@pytest.mark.parametrize("eps", [1e-3, 0.1, 0.5])
@pytest.mark.parametrize("y", [1.0, -1.0])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_derivatives_match_central_differences(eps, y, order):
    lik, h = RobustLogistic(eps), 1e-5
    yy = np.full_like(F, y)
    num = (lik.derivatives(yy, F + h)[order - 1] - lik.derivatives(yy, F - h)[order - 1]) / (2 * h)
    np.testing.assert_allclose(lik.derivatives(yy, F)[order], num, atol=2e-8)


def test_small_epsilon_is_the_logistic():
    f = np.linspace(-10.0, 10.0, 81)  # where sigma(y f) >> eps / 2
    y = np.where(np.arange(f.size) % 2, 1.0, -1.0)
    for a, b in zip(RobustLogistic(1e-13).derivatives(y, f), Logistic().derivatives(y, f),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8)


def test_outliers_have_negative_W_and_bounded_cost():
    d = RobustLogistic(0.1).derivatives(np.ones(3), np.array([-30.0, -3.0, 5.0]))
    assert d[2][0] > 0  # W = -d2 < 0: not log-concave where the latent contradicts the label
    assert d[0][0] == pytest.approx(np.log(0.05), rel=1e-9)  # a wrong label costs log(2 / eps)


def test_positive_W_is_a_no_op_for_log_concave_likelihoods():
    y = np.where(np.arange(F.size) % 3, 1.0, -1.0)
    _, _, d2, d3 = Logistic().derivatives(y, F)
    W, d3w = inf.positive_W(d2, d3)
    np.testing.assert_array_equal(W, -d2)
    np.testing.assert_array_equal(d3w, d3)
    _, _, d2, d3 = RobustLogistic(0.1).derivatives(y, F)
    W, d3w = inf.positive_W(d2, d3)
    assert np.all(W >= 0) and np.all(d3w[d2 > 0] == 0) and np.all(d3w[d2 <= 0] == d3[d2 <= 0])


def test_class_and_label_probabilities():
    lik = RobustLogistic(0.2)
    mu, var = np.array([-3.0, 0.0, 2.0]), np.array([0.5, 4.0, 9.0])
    p = lik.predict_proba(mu, var)
    np.testing.assert_allclose(p, Logistic().predict_proba(mu, var))
    np.testing.assert_allclose(lik.label_proba(mu, var), 0.1 + 0.8 * p)


@pytest.mark.parametrize("text,eps", [("robust_logistic", 0.1), ("robust_logistic:0.25", 0.25)])
def test_string_form(text, eps):
    lik = get_likelihood(text)
    assert isinstance(lik, RobustLogistic) and lik.epsilon == eps


@pytest.mark.parametrize("text", ["robust_logistic:", "robust_logistic:x", "robust_logistic0.1",
                                  "robust_logistic:1.5", "robust_logistic:0"])
def test_bad_string_forms_are_refused(text):
    with pytest.raises(ValueError, match="robust"):
        get_likelihood(text)


def _problem(n=60, seed=0, flip=0.15):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2))
    y = np.where(X[:, 0] + 0.5 * X[:, 1] > 0, 1.0, -1.0)
    y[rng.random(n) < flip] *= -1  # label noise: some points the latent will contradict
    return X, y


def test_laplace_mode_is_a_stationary_point_with_clipped_W():
    X, y = _problem()
    K = (ConstantKernel(9.0) * SquaredExponential(1.0))(X)
    lik = RobustLogistic(0.1)
    post = inf.laplace_binary(K, y, np.zeros(len(y)), lik, tol=1e-12, max_iter=200)
    assert post.converged
    d = lik.derivatives(y, post.f_hat)
    assert np.any(d[2] > 0)  # some W < 0 were clipped
    # RW eq. 3.17: f_hat = K grad log p(y | f_hat)
    np.testing.assert_allclose(post.f_hat, K @ d[1], atol=1e-6)
    assert np.all(post.W >= 0)


def test_robust_fit_is_less_moved_by_flipped_labels():
    X, y = _problem(n=80, flip=0.0)
    y2 = y.copy()
    y2[:8] *= -1
    Xt = np.array([[2.0, 0.0], [-2.0, 0.0]])

    def p(lik, labels):
        return GPClassifier(kernel=ConstantKernel(9.0) * SquaredExponential(1.0), likelihood=lik,
                            optimizer=None).fit(X, labels).predict_proba(Xt)[:, 1]

    shift_logistic = np.abs(p("logistic", y2) - p("logistic", y)).max()
    shift_robust = np.abs(p("robust_logistic:0.2", y2) - p("robust_logistic:0.2", y)).max()
    assert shift_robust < shift_logistic


def test_lml_gradient_matches_finite_differences_where_no_W_is_clipped():
    # With clipped W (W < 0 at the mode) the implicit term of RW Alg. 5.1 uses W+, not the exact
    # Hessian, and the gradient is that of an approximation; the *_robust traversability methods
    # choose their hyperparameters by grid search, not by this gradient.
    X, y = _problem(n=40, seed=1, flip=0.0)
    Z = X + 3.0  # away from the origin: the log mean is defined
    est = GPClassifier(kernel=berczi_kernel(3.0, 1.0), mean=LogMean(1.0, 0.3),
                       likelihood="robust_logistic:0.1", optimizer=None).fit(Z, y)
    assert np.all(est.likelihood_.derivatives(est.y_train_, est.posterior_.f_hat)[2] < 0)
    theta = np.concatenate([est.kernel_.theta, est.mean_.theta])
    lml, grad = est.log_marginal_likelihood(theta, eval_gradient=True)
    h = 1e-5
    for j in range(theta.size):
        e = np.zeros_like(theta)
        e[j] = h
        num = (est.log_marginal_likelihood(theta + e) - est.log_marginal_likelihood(theta - e))
        assert grad[j] == pytest.approx(num / (2 * h), rel=1e-3, abs=1e-4)


def test_state_round_trip_keeps_the_likelihood():
    X, y = _problem()
    y = (y > 0).astype(int)
    est = GPClassifier(kernel=ConstantKernel(4.0) * SquaredExponential(1.0),
                       likelihood="robust_logistic:0.05", optimizer=None).fit(X, y)
    back = estimator_from_state(*estimator_to_state(est))
    assert isinstance(back.likelihood_, RobustLogistic) and back.likelihood_.epsilon == 0.05
    np.testing.assert_allclose(back.predict_proba(X), est.predict_proba(X), rtol=1e-10)


@pytest.mark.parametrize("n_inducing", [None, 8])
@pytest.mark.parametrize("lik", [RobustLogistic(0.3), Probit()])
def test_state_round_trip_keeps_a_likelihood_object(lik, n_inducing):
    """A likelihood given as an object is saved as its string form (it was dropped, and the
    file reloaded as a logistic classifier)."""
    X, y = _problem()
    y = (y > 0).astype(int)
    est = GPClassifier(kernel=ConstantKernel(4.0) * SquaredExponential(1.0), likelihood=lik,
                       optimizer=None, n_inducing=n_inducing, random_state=0).fit(X, y)
    back = estimator_from_state(*estimator_to_state(est))
    assert type(back.likelihood_) is type(lik)
    assert getattr(back.likelihood_, "epsilon", None) == getattr(lik, "epsilon", None)
    np.testing.assert_allclose(back.predict_proba(X), est.predict_proba(X), rtol=1e-10)


class _Renamed(Logistic):
    name = "mine"


class _SameName(Logistic):  # keeps the name "logistic", changes nothing else: still not ours
    pass


class _RobustVariant(RobustLogistic):  # a subclass with its own maths, as a user might write
    def derivatives(self, y, f):
        return super().derivatives(y, 2.0 * f)


@pytest.mark.parametrize("make", [_Renamed, _SameName, lambda: _RobustVariant(0.2)])
def test_a_likelihood_without_a_string_form_is_refused_at_save(make):
    X, y = _problem()
    est = GPClassifier(kernel=ConstantKernel(4.0) * SquaredExponential(1.0), likelihood=make(),
                       optimizer=None).fit(X, (y > 0).astype(int))
    with pytest.raises(ValueError, match="cannot save .* likelihood"):
        estimator_to_state(est)
