"""Sparse (VFE, Titsias 2009) GP regression: equal to the exact GP when the inducing inputs are
the training inputs, exact gradients of the bound, accuracy with m << n, state round trip and the
incremental update against a refit on the union."""

import numpy as np
import pytest
from sklearn.base import clone

from terragp.errors import InputError
from terragp.gp import GPRegressor
from terragp.gp import sparse_regression as sp
from terragp.gp.kernels import ConstantKernel, DotProduct, SquaredExponential
from terragp.gp.means import ConstantMean, LogMean


def _data(rng, n=40, d=2, noise=0.1):
    X = rng.uniform(-3, 3, (n, d))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] + noise * rng.normal(size=n)
    return X, y


def _kernel():
    return ConstantKernel(1.3) * SquaredExponential([1.1, 0.8])


@pytest.mark.parametrize("mean", [ConstantMean(0.2), LogMean(0.5, 1.5)])
def test_inducing_equal_training_inputs_is_exact(rng, mean):
    X, y = _data(rng)
    kw = {"kernel": _kernel(), "mean": mean, "noise_variance": 0.05, "optimizer": None}
    ex = GPRegressor(**kw).fit(X, y)
    sv = GPRegressor(**kw, n_inducing=X.shape[0]).fit(X, y)
    assert sv.log_marginal_likelihood_value_ == pytest.approx(ex.log_marginal_likelihood_value_,
                                                              abs=1e-4)
    Xt = rng.uniform(-3, 3, (9, 2))
    me, ve = ex.predict(Xt, return_var=True)
    ms, vs = sv.predict(Xt, return_var=True)
    np.testing.assert_allclose(ms, me, atol=1e-5)
    np.testing.assert_allclose(vs, ve, atol=1e-5)
    fe, vfe = ex.predict_f(Xt, n_var=3)
    fs, vfs = sv.predict_f(Xt, n_var=3)
    np.testing.assert_allclose(fs, fe, atol=1e-5)
    np.testing.assert_allclose(vfs, vfe, atol=1e-5)
    # and the gradient of the bound is the exact LML gradient (RW eq. 5.9)
    _, ge = ex.log_marginal_likelihood(eval_gradient=True)
    _, gs = sv.log_marginal_likelihood(eval_gradient=True)
    np.testing.assert_allclose(gs, ge, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kernel", [_kernel(), ConstantKernel(0.7) * DotProduct(0.5)])
def test_bound_gradient_matches_finite_differences(rng, fd_gradient, kernel):
    X, y = _data(rng, n=60)
    # the linear kernel in 2-D has rank 3: more inducing inputs make K_uu singular (jitter)
    Z = X[::6] if isinstance(kernel.k2, SquaredExponential) else X[:3]
    mean = LogMean(0.5, 1.5)
    est = GPRegressor(kernel=kernel, mean=mean, noise_variance=0.05, n_inducing=Z.shape[0])
    theta = np.concatenate([kernel.theta, [np.log(0.05)], mean.theta])

    def F(t):
        k, mu, s2 = est._split(t, kernel, mean)
        return sp.sparse_lml_gradient(k, mu, X, y, Z, s2, True)

    _, g = F(theta)
    np.testing.assert_allclose(g, fd_gradient(lambda t: F(t)[0], theta, h=1e-6),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.filterwarnings("ignore::terragp.errors.ConvergenceWarning")  # flat near the optimum
def test_bound_is_below_exact_lml_and_accurate_with_few_inducing(rng):
    X, y = _data(rng, n=300)
    Xt = rng.uniform(-3, 3, (200, 2))
    truth = np.sin(Xt[:, 0]) + 0.3 * Xt[:, 1]
    ex = GPRegressor(kernel=_kernel(), noise_variance=0.05, random_state=0).fit(X, y)
    sv = GPRegressor(kernel=_kernel(), noise_variance=0.05, n_inducing=30,
                     random_state=0).fit(X, y)
    assert sv.outputs_[0].post.Z.shape == (30, 2)
    # Titsias (2009): the bound is below the exact LML at the same hyperparameters
    o = sv.outputs_[0]
    theta = np.concatenate([o.kernel.theta, [np.log(o.noise_variance)]])
    assert sv.log_marginal_likelihood_value_ <= ex.log_marginal_likelihood(theta) + 1e-9
    assert sv.log_marginal_likelihood_value_ > ex.log_marginal_likelihood(theta) - 5.0
    rmse_ex = np.sqrt(np.mean((ex.predict(Xt) - truth) ** 2))
    rmse_sv = np.sqrt(np.mean((sv.predict(Xt) - truth) ** 2))
    assert rmse_sv < 1.1 * rmse_ex + 0.01
    assert rmse_sv < 0.08  # noise sd 0.1: the latent function is recovered


def test_state_round_trip_and_clone(rng):
    X, y = _data(rng, n=80)
    Y = np.column_stack([y, -2 * y])
    est = GPRegressor(kernel=_kernel(), n_inducing=15, normalize_y=True, random_state=1,
                      inducing="pivoted_cholesky").fit(X, Y)
    arrays, meta = est.to_state()
    assert "X_train" not in arrays and meta["sparse"] is True
    back = GPRegressor.from_state(arrays, meta)
    Xt = rng.uniform(-3, 3, (5, 2))
    for a, b in zip(est.predict(Xt, return_std=True), back.predict(Xt, return_std=True),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    assert back.log_marginal_likelihood_value_ == pytest.approx(
        est.log_marginal_likelihood_value_)
    assert clone(est).get_params()["n_inducing"] == 15
    # exact states keep their former layout (no sparse parameters in it)
    _, m_ex = GPRegressor(kernel=_kernel(), optimizer=None).fit(X, y).to_state()
    assert "n_inducing" not in m_ex["params"]
    bad = dict(arrays)
    bad["Sw_0"] = bad["Sw_0"][:-1]
    with pytest.raises(InputError, match="inconsistent shapes"):
        GPRegressor.from_state(bad, meta)


def test_update_equals_refit_on_union(rng):
    X, y = _data(rng, n=120)
    Xa, ya, Xb, yb = X[:100], y[:100], X[100:], y[100:]
    est = GPRegressor(kernel=_kernel(), n_inducing=20, normalize_y=True,
                      random_state=0).fit(Xa, ya)
    o = est.outputs_[0]
    Z = o.post.Z
    est.update(Xb, yb)
    # a refit on the union with the same hyperparameters, inducing inputs and standardisation
    ref = GPRegressor(kernel=o.kernel, mean=o.mean, noise_variance=o.noise_variance,
                      optimizer=None, n_inducing=Z.shape[0], inducing=Z).fit(
        X, (y - o.y_shift) / o.y_scale)
    Xt = rng.uniform(-3, 3, (6, 2))
    mu, var = est.predict(Xt, return_var=True)
    mr, vr = ref.predict(Xt, return_var=True)
    np.testing.assert_allclose(mu, mr * o.y_scale + o.y_shift, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, vr * o.y_scale ** 2, rtol=1e-8, atol=1e-10)
    assert est.outputs_[0].post.n == 120 and est.X_train_.shape == (120, 2)
    # a loaded model updates too
    back = GPRegressor.from_state(*est.to_state()).update(Xb[:3], yb[:3])
    assert back.outputs_[0].post.n == 123


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "many"])
def test_bad_n_inducing_is_input_error(rng, bad):
    X, y = _data(rng, n=20)
    with pytest.raises(InputError, match="n_inducing"):
        GPRegressor(n_inducing=bad).fit(X, y)


def test_bad_inducing_is_input_error(rng):
    X, y = _data(rng, n=20)
    with pytest.raises(InputError, match="unknown inducing method"):
        GPRegressor(n_inducing=5, inducing="random").fit(X, y)
    with pytest.raises(InputError, match="features"):
        GPRegressor(n_inducing=5, inducing=np.zeros((5, 3))).fit(X, y)
    with pytest.raises(InputError, match="positive noise"):
        GPRegressor(n_inducing=5, noise_variance=0.0, noise_variance_bounds="fixed",
                    optimizer=None).fit(X, y)
