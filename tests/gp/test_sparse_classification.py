"""Sparse (FITC-Laplace) GP classification against the exact estimator and finite differences."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.gp import GPClassifier, LogMean, berczi_kernel, bounded_lbfgs
from terragp.gp import sparse_classification as sc
from terragp.gp._validation import shapes_of
from terragp.gp.serialize import check_estimator_state, estimator_from_state

LIKELIHOODS = ["logistic", "probit", "robust_logistic:0.05"]


def _binary(n=50, d=3, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = (X[:, 0] + 0.4 * rng.normal(size=n) > 0).astype(int)
    return X, y, rng.normal(size=(11, d))


def _multiclass(n=45, d=3, seed=1):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = np.argmax(X + 0.3 * rng.normal(size=(n, d)), axis=1)
    return X, y, rng.normal(size=(7, d))


def _clf(**kw):
    kw.setdefault("optimizer", None)
    return GPClassifier(kernel=berczi_kernel(2.0, 3.0), mean=LogMean(0.5, 0.3), **kw)


@pytest.mark.parametrize("likelihood", LIKELIHOODS)
def test_binary_with_all_inputs_inducing_equals_exact(likelihood):
    X, y, Xs = _binary()
    ex = _clf(likelihood=likelihood).fit(X, y)
    sp = _clf(likelihood=likelihood, n_inducing=len(X)).fit(X, y)
    np.testing.assert_array_equal(sp.inducing_inputs_, X)
    assert sp.log_marginal_likelihood_value_ == pytest.approx(
        ex.log_marginal_likelihood_value_, rel=1e-9)
    (me, ve), (ms, vs) = ex.latent_mean_and_variance(Xs), sp.latent_mean_and_variance(Xs)
    np.testing.assert_allclose(ms, me, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(vs, ve, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sp.predict_proba(Xs), ex.predict_proba(Xs), atol=1e-6)
    np.testing.assert_array_equal(sp.predict(Xs), ex.predict(Xs))
    # and the LML gradient at the fitted hyperparameters
    _, ge = ex.log_marginal_likelihood(eval_gradient=True)
    _, gs = sp.log_marginal_likelihood(eval_gradient=True)
    np.testing.assert_allclose(gs, ge, rtol=1e-5, atol=1e-6)


def test_multiclass_with_all_inputs_inducing_equals_exact():
    X, y, Xs = _multiclass()
    ex = _clf(proba_method="qmc").fit(X, y)
    sp = _clf(proba_method="qmc", n_inducing=len(X)).fit(X, y)
    assert sp.log_marginal_likelihood_value_ == pytest.approx(
        ex.log_marginal_likelihood_value_, rel=1e-9)
    (me, ce), (ms, cs) = ex.latent_mean_and_variance(Xs), sp.latent_mean_and_variance(Xs)
    np.testing.assert_allclose(ms, me, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(cs, ce, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sp.predict_proba(Xs), ex.predict_proba(Xs), atol=1e-6)
    _, ge = ex.log_marginal_likelihood(eval_gradient=True)
    _, gs = sp.log_marginal_likelihood(eval_gradient=True)
    np.testing.assert_allclose(gs, ge, rtol=1e-5, atol=1e-6)


def _fd_check(est, h=1e-5, rtol=1e-5, atol=1e-6):
    theta = np.concatenate([est.kernel_.theta, est.mean_.theta])
    _, g = est.log_marginal_likelihood(theta, eval_gradient=True)
    fd = np.array([(est.log_marginal_likelihood(theta + e) - est.log_marginal_likelihood(theta - e))
                   / (2 * h) for e in h * np.eye(theta.size)])
    np.testing.assert_allclose(g, fd, rtol=rtol, atol=atol)
    assert np.any(np.abs(g) > 1e-2)  # a real check: the gradient is not zero here


@pytest.mark.parametrize("likelihood", LIKELIHOODS)
def test_binary_lml_gradient_matches_finite_differences(likelihood):
    X, y, _ = _binary(n=40)
    est = _clf(likelihood=likelihood, n_inducing=9, newton_tol=1e-14, max_iter_newton=300,
               random_state=3).fit(X, y)
    assert not np.any(est.posterior_.W == 0.0)  # no W+ clipping: the LML is smooth here
    _fd_check(est)


def test_multiclass_lml_gradient_matches_finite_differences():
    X, y, _ = _multiclass(n=40)
    est = _clf(n_inducing=8, newton_tol=1e-14, max_iter_newton=300, random_state=2).fit(X, y)
    _fd_check(est)


def test_optimised_hyperparameters_match_exact_with_all_inputs_inducing():
    X, y, Xs = _binary(n=30)
    kw = dict(kernel=berczi_kernel(2.0, 3.0), mean=LogMean(0.5, 0.3),
              optimizer=bounded_lbfgs(15))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ex = GPClassifier(**kw).fit(X, y)
        sp = GPClassifier(**kw, n_inducing=len(X)).fit(X, y)
    assert sp.log_marginal_likelihood_value_ == pytest.approx(
        ex.log_marginal_likelihood_value_, abs=1e-4)
    np.testing.assert_allclose(sp.predict_proba(Xs), ex.predict_proba(Xs), atol=1e-3)


def test_optimiser_improves_the_sparse_lml():
    X, y, _ = _binary(n=60, seed=4)
    fixed = _clf(n_inducing=12, random_state=0).fit(X, y)
    fitted = _clf(n_inducing=12, random_state=0, optimizer=bounded_lbfgs(10)).fit(X, y)
    np.testing.assert_array_equal(fitted.inducing_inputs_, fixed.inducing_inputs_)
    assert fitted.log_marginal_likelihood_value_ > fixed.log_marginal_likelihood_value_ + 1e-3


@pytest.mark.parametrize("inducing", ["kmeans++", "pivoted_cholesky"])
def test_few_inducing_inputs_separate_a_toy_problem(inducing):
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, size=(300, 2)) + np.array([2.0, 2.0])  # away from the origin
    y = (X[:, 0] > X[:, 1]).astype(int)
    Xt = rng.uniform(-1, 1, size=(300, 2)) + np.array([2.0, 2.0])
    yt = (Xt[:, 0] > Xt[:, 1]).astype(int)
    est = GPClassifier(kernel=berczi_kernel(1.0, 0.5), n_inducing=25, inducing=inducing,
                       random_state=0).fit(X, y)
    assert est.inducing_inputs_.shape == (25, 2)
    assert est.score(Xt, yt) > 0.95


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "10", [5]])
def test_bad_n_inducing_is_a_clear_input_error(bad):
    X, y, _ = _binary(n=20)
    with pytest.raises(InputError, match="n_inducing must be None .* or an integer >= 1"):
        _clf(n_inducing=bad).fit(X, y)


def test_bad_inducing_method_is_a_clear_input_error():
    X, y, _ = _binary(n=20)
    with pytest.raises(InputError, match="inducing must be one of"):
        _clf(n_inducing=5, inducing="random").fit(X, y)


def test_n_inducing_above_n_uses_every_input():
    X, y, Xs = _binary(n=20)
    sp = _clf(n_inducing=500).fit(X, y)
    np.testing.assert_array_equal(sp.inducing_inputs_, X)


@pytest.mark.parametrize("multiclass", [False, True])
def test_state_round_trip_predicts_exactly_the_same(multiclass):
    X, y, Xs = _multiclass() if multiclass else _binary()
    est = _clf(n_inducing=12, random_state=1, proba_method="qmc" if multiclass else "auto",
               likelihood="probit").fit(X, y)
    arrays, meta = est.to_state()
    assert set(arrays) >= {"Z", "X_train", "a", "f_hat"}
    check_estimator_state(shapes_of(arrays), meta)
    back = estimator_from_state(arrays, meta)
    assert isinstance(back, GPClassifier) and back.n_inducing == 12
    np.testing.assert_array_equal(back.predict_proba(Xs), est.predict_proba(Xs))
    np.testing.assert_array_equal(back.latent_mean_and_variance(Xs)[1],
                                  est.latent_mean_and_variance(Xs)[1])
    assert back.log_marginal_likelihood_value_ == est.log_marginal_likelihood_value_


def test_state_of_a_sparse_model_without_its_inducing_inputs_is_refused():
    X, y, _ = _binary()
    arrays, meta = _clf(n_inducing=5).fit(X, y).to_state()
    del arrays["Z"]
    with pytest.raises(InputError, match="array 'Z' is missing"):
        GPClassifier.from_state(arrays, meta)


def test_exact_state_still_has_no_inducing_inputs():
    X, y, Xs = _binary()
    est = _clf().fit(X, y)
    arrays, meta = est.to_state()
    assert "Z" not in arrays and meta["params"]["n_inducing"] is None
    np.testing.assert_array_equal(GPClassifier.from_state(arrays, meta).predict_proba(Xs),
                                  est.predict_proba(Xs))


def _refit_on_union(est, X_all, y_all):
    """The sparse posterior on the union with the same hyperparameters and inducing inputs."""
    prior = sc.make_prior(est.kernel_, X_all, est.inducing_inputs_)
    return sc.sparse_posterior(prior, y_all, est.mean_(X_all), est.likelihood_, a0=None,
                               tol=est.newton_tol, max_iter=est.max_iter_newton), prior


@pytest.mark.parametrize("likelihood", ["logistic", "robust_logistic:0.1"])
def test_binary_update_equals_refit_on_union(likelihood):
    X, y, Xs = _binary(n=90, seed=7)
    est = _clf(likelihood=likelihood, n_inducing=15, random_state=0,
               newton_tol=1e-13).fit(X[:60], y[:60])
    out = est.update(X[60:], y[60:])
    assert out is est and est.X_train_.shape == (90, 3)
    ref, prior = _refit_on_union(est, X, np.where(y == 1, 1.0, -1.0))
    np.testing.assert_allclose(est.posterior_.f_hat, ref.f_hat, atol=1e-6)
    assert est.log_marginal_likelihood_value_ == pytest.approx(ref.lml, abs=1e-8)
    m_ref, v_ref = sc.predict_latent(ref, prior, est.kernel_, est.mean_, est.inducing_inputs_,
                                     Xs)
    m_up, v_up = est.latent_mean_and_variance(Xs)
    np.testing.assert_allclose(m_up, m_ref, atol=1e-6)
    np.testing.assert_allclose(v_up, v_ref, atol=1e-8)


def test_multiclass_update_equals_refit_on_union():
    X, y, Xs = _multiclass(n=60, seed=3)
    est = _clf(n_inducing=10, random_state=0, proba_method="qmc",
               newton_tol=1e-13).fit(X[:40], y[:40])
    est.update(X[40:], y[40:])
    ref, _ = _refit_on_union(est, X, np.eye(3)[y])
    np.testing.assert_allclose(est.posterior_.f_hat, ref.f_hat, atol=1e-6)
    assert est.log_marginal_likelihood_value_ == pytest.approx(ref.lml, abs=1e-8)


def test_update_refuses_a_new_class_and_an_unfitted_model():
    X, y, _ = _binary()
    est = _clf(n_inducing=5).fit(X, y)
    with pytest.raises(InputError, match="cannot add classes"):
        est.update(X[:3], [0, 1, 7])
    with pytest.raises(Exception, match="not fitted"):
        _clf(n_inducing=5).update(X, y)


@pytest.mark.parametrize("multiclass", [False, True])
def test_sparse_fit_never_evaluates_an_n_by_n_kernel(monkeypatch, multiclass):
    from terragp.gp.kernels import Kernel

    X, y, Xs = _multiclass(n=300) if multiclass else _binary(n=300)
    n = len(X)
    seen = []
    call, grad = Kernel.__call__, Kernel.gradient

    def spy_call(self, A, B=None, **kw):
        out = call(self, A, B, **kw)
        seen.append(np.shape(out)[:2])
        return out

    def spy_grad(self, A):
        for dK in grad(self, A):
            seen.append(dK.shape)
            yield dK

    monkeypatch.setattr(Kernel, "__call__", spy_call)
    monkeypatch.setattr(Kernel, "gradient", spy_grad)
    est = GPClassifier(kernel=berczi_kernel(2.0, 3.0), mean=LogMean(0.5, 0.3), n_inducing=10,
                       optimizer=bounded_lbfgs(2), proba_method="qmc" if multiclass else "auto",
                       random_state=0).fit(X, y)
    est.update(Xs, est.predict(Xs))
    est.predict_proba(Xs)
    assert seen and all(min(s) < n // 2 for s in seen)  # K_nu, K_uu and 74 x 74 blocks only


def test_lml_gradient_with_ard_and_white_kernels_matches_finite_differences():
    from terragp.gp import ConstantKernel, SquaredExponential, WhiteKernel

    X, y, _ = _binary(n=40)
    kern = ConstantKernel(2.0) * SquaredExponential(np.array([1.0, 2.0, 0.7])) + WhiteKernel(0.3)
    est = GPClassifier(kernel=kern, optimizer=None, n_inducing=7, newton_tol=1e-14,
                       max_iter_newton=300, random_state=0).fit(X, y)
    assert est.kernel_.n_dims == 5
    _fd_check(est)


@pytest.mark.parametrize("likelihood", LIKELIHOODS)
@pytest.mark.parametrize("rtol", [1e-2, 1e-4, None])
def test_inexact_cg_newton_steps_reach_the_same_mode(monkeypatch, likelihood, rtol):
    # Newton steps after the first are CG solves formed from the gradient; however loose the
    # solve, Newton stops at the mode of tight solves within the stopping rule's tolerance
    # (latent change 1e-5): the exact step at the end must pass the rule too. With the
    # default relative residual it is the same mode to round-off.
    from terragp.gp import sparse_inference as si

    X, y, Xs = _binary(n=400, d=4, seed=3)
    monkeypatch.setattr(si, "_CG_RTOL", 1e-13)
    ref = _clf(likelihood=likelihood, n_inducing=40, random_state=0).fit(X, y)
    if rtol is not None:
        monkeypatch.setattr(si, "_CG_RTOL", rtol)
    else:
        monkeypatch.undo()
    loose = _clf(likelihood=likelihood, n_inducing=40, random_state=0).fit(X, y)
    lml_tol, p_tol = (1e-4, 1e-5) if rtol is not None else (1e-9, 1e-9)
    assert loose.log_marginal_likelihood_value_ == pytest.approx(
        ref.log_marginal_likelihood_value_, abs=lml_tol)
    np.testing.assert_allclose(loose.predict_proba(Xs), ref.predict_proba(Xs), atol=p_tol)
    np.testing.assert_allclose(loose.posterior_.f_hat, ref.posterior_.f_hat, atol=1e-4)
    # and the certificate is what holds it: the exact step at the returned mode is tiny
    assert si._at_mode(loose.posterior_, loose.fitc_prior_, 1e-10)
