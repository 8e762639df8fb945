"""Incremental updates of the exact GPs (issue 12 item 2): ``update(X, y)`` against a refit on
the union with the same hyperparameters, and the block Cholesky extension they rest on."""

from __future__ import annotations

import numpy as np
import pytest

from terragp._linalg import assemble_lower, cho_inverse, cholesky, cholesky_append, mirror_lower
from terragp.errors import InputError
from terragp.gp import GPClassifier, GPRegressor, LogMean, berczi_kernel
from terragp.gp.kernels import ConstantKernel, SquaredExponential
from terragp.gp.means import ConstantMean
from terragp.gp.serialize import estimator_from_state, estimator_to_state


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T / n + np.eye(n)


def test_cholesky_append_is_the_factor_of_the_whole_matrix(rng):
    A = _spd(rng, 40)
    L11, _ = cholesky(A[:30, :30])
    L21, L22, jit = cholesky_append(L11, A[30:, :30], A[30:, 30:])
    L = assemble_lower(L11, L21, L22)
    assert jit == 0.0
    np.testing.assert_allclose(L, np.linalg.cholesky(A), atol=1e-12)
    assert L.flags.f_contiguous


def test_cho_inverse_mirrors_in_place(rng):
    A = _spd(rng, 300)  # more than one 256-column block
    L, _ = cholesky(A)
    np.testing.assert_allclose(cho_inverse(L), np.linalg.inv(A), atol=1e-10)
    B = np.tril(rng.normal(size=(5, 5)))
    np.testing.assert_array_equal(mirror_lower(B.copy(), block=2), np.tril(B) + np.tril(B, -1).T)


def _reg_data(rng, n=90):
    X = rng.normal(size=(n, 2))
    y = np.sin(2 * X[:, 0]) + 0.5 * X[:, 1] + 0.1 * rng.normal(size=n)
    return X, y


def _refit_reg(r, X, y):
    return GPRegressor(kernel=r.kernel_, mean=r.mean_, noise_variance=r.noise_variance_,
                       optimizer=None, normalize_y=r.normalize_y).fit(X, y)


@pytest.mark.parametrize("normalize_y", [False, True])
def test_regressor_update_equals_refit_on_the_union(rng, normalize_y):
    X, y = _reg_data(rng)
    r = GPRegressor(kernel=ConstantKernel(1.0) * SquaredExponential(1.0),
                    mean=ConstantMean(0.3), normalize_y=normalize_y).fit(X[:70], y[:70])
    theta = r.kernel_.theta.copy()
    assert r.update(X[70:], y[70:]) is r
    np.testing.assert_array_equal(r.kernel_.theta, theta)  # hyperparameters unchanged
    ref = _refit_reg(r, X, y)
    Xs = rng.normal(size=(25, 2))
    m1, s1 = r.predict(Xs, return_std=True)
    m2, s2 = ref.predict(Xs, return_std=True)
    np.testing.assert_allclose(m1, m2, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(s1, s2, rtol=1e-9, atol=1e-10)
    assert r.log_marginal_likelihood_value_ == pytest.approx(
        ref.log_marginal_likelihood_value_, rel=1e-10)
    np.testing.assert_array_equal(r.X_train_, X)
    # a saved updated model predicts the same after loading
    back = estimator_from_state(*estimator_to_state(r))
    np.testing.assert_allclose(back.predict(Xs), m1, rtol=1e-9, atol=1e-10)


def test_regressor_update_multi_output_and_twice(rng):
    X, y = _reg_data(rng)
    Y = np.column_stack([y, np.cos(X[:, 1])])
    r = GPRegressor(kernel=ConstantKernel(1.0) * SquaredExponential(1.0),
                    noise_variance=0.05, optimizer=None).fit(X[:60], Y[:60])
    r.update(X[60:75], Y[60:75]).update(X[75:], Y[75:])
    Xs = rng.normal(size=(10, 2))
    for j in range(2):
        o = r.outputs_[j]
        ref = GPRegressor(kernel=o.kernel, mean=o.mean, noise_variance=o.noise_variance,
                          optimizer=None).fit(X, Y[:, j])
        np.testing.assert_allclose(r.predict(Xs)[:, j], ref.predict(Xs), rtol=1e-9, atol=1e-10)


def test_regressor_update_bad_inputs(rng):
    X, y = _reg_data(rng, 30)
    with pytest.raises(Exception, match="not fitted"):
        GPRegressor().update(X, y)
    r = GPRegressor(optimizer=None).fit(X, y)
    with pytest.raises(InputError):
        r.update(X[:3, :1], y[:3])  # wrong number of features
    with pytest.raises(InputError, match="shape of the training targets"):
        r.update(X[:3], np.column_stack([y[:3], y[:3]]))
    with pytest.raises(InputError):
        r.update(X[:3], y[:2])


def _clf_data(rng, n=150):
    X = np.abs(rng.normal(size=(n, 3))) * 0.3
    y = (X[:, 0] - X[:, 1] + 0.1 * rng.normal(size=n) > 0.0).astype(int)
    return X, y


@pytest.mark.parametrize("likelihood", ["logistic", "probit", "robust_logistic:0.05"])
@pytest.mark.parametrize("solver", ["cholesky", "cg"])
def test_classifier_update_equals_refit_on_the_union(rng, likelihood, solver):
    X, y = _clf_data(rng)
    c = GPClassifier(kernel=berczi_kernel(2.0, 1.5), mean=LogMean(0.4, 2.0),
                     likelihood=likelihood, optimizer=None, solver=solver).fit(X[:120], y[:120])
    assert c.update(X[120:], y[120:]) is c
    ref = GPClassifier(kernel=c.kernel_, mean=c.mean_, likelihood=likelihood, optimizer=None,
                       solver=solver).fit(X, y)
    scale = np.max(np.abs(ref.posterior_.f_hat))
    np.testing.assert_allclose(c.posterior_.f_hat, ref.posterior_.f_hat, atol=1e-6 * scale)
    assert c.log_marginal_likelihood_value_ == pytest.approx(
        ref.log_marginal_likelihood_value_, rel=1e-8)
    Xs = np.abs(rng.normal(size=(30, 3))) * 0.3
    p = c.predict_proba(Xs)
    np.testing.assert_allclose(p, ref.predict_proba(Xs), atol=1e-7)
    # warm-started from the fitted mode, Newton needs no more steps than from zero
    assert c.n_newton_ <= ref.n_newton_
    back = estimator_from_state(*estimator_to_state(c))
    np.testing.assert_allclose(back.predict_proba(Xs), p, rtol=1e-10, atol=1e-12)


def test_classifier_update_string_labels_and_errors(rng):
    X, y = _clf_data(rng, 80)
    labels = np.array(["go", "stop"])[y]
    c = GPClassifier(kernel=ConstantKernel(2.0) * SquaredExponential(1.0),
                     optimizer=None).fit(X[:60], labels[:60])
    c.update(X[60:], labels[60:])
    ref = GPClassifier(kernel=c.kernel_, optimizer=None).fit(X, labels)
    np.testing.assert_array_equal(c.predict(X), ref.predict(X))
    with pytest.raises(InputError, match="not fitted with"):
        c.update(X[:2], np.array(["go", "slow"]))
    with pytest.raises(InputError):
        c.update(X[:2, :2], labels[:2])
    with pytest.raises(Exception, match="not fitted"):
        GPClassifier().update(X, y)
    yc = np.digitize(X[:, 0], [0.15, 0.3])
    mc = GPClassifier(kernel=ConstantKernel(2.0) * SquaredExponential(1.0),
                      optimizer=None).fit(X, yc)
    with pytest.raises(InputError, match="binary classifiers only"):
        mc.update(X[:2], yc[:2])
