"""Hierarchical velocity models (issue 9, item 4): each terrain's GP a residual over the pooled
model of all terrains, checked against closed forms."""

import json

import numpy as np
import pytest

from terragp.motion.velocity import (
    GPVelocityModel,
    KinematicVelocityModel,
    fit_hierarchical_models,
)

FAST = {"n_max": 120, "n_hyper": 120, "maxiter": 15}


def _residual(pooled, parts, i, **kw):
    """Terrain ``i``'s residual model over ``pooled`` as fit_hierarchical_models builds it."""
    X_all = np.vstack([X for X, _ in parts])
    offset = pooled.predict(X_all)
    offset[pooled.train_index_] = pooled.loo_mean()
    start = sum(X.shape[0] for X, _ in parts[:i])
    X, Y = parts[i]
    return GPVelocityModel("res", prior=pooled, random_state=0, **{**FAST, **kw}).fit(
        X, Y, offset=offset[start:start + X.shape[0]])


def _drive(n, gain, seed):
    """Eq. (10)-shaped toy data: v = gain * mean command, omega = gain/2 * command difference."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, 6))
    Y = np.column_stack([gain * 0.5 * (X[:, 1] + X[:, 3]), 0.5 * gain * (X[:, 3] - X[:, 1])])
    return X, Y + 0.02 * rng.standard_normal(Y.shape)


def test_no_terrain_data_is_the_pooled_model():
    X, Y = _drive(100, 0.8, 0)
    with pytest.warns(UserWarning, match="get the pooled model"):
        pooled, models = fit_hierarchical_models(
            {"grass": (X, Y), "lava": (X[:0], Y[:0])}, random_state=0, n_restarts=0, **FAST)
    assert models["lava"] is pooled
    Xt = _drive(15, 0.8, 1)[0]
    np.testing.assert_array_equal(models["lava"].predict(Xt), pooled.predict(Xt))


def test_terrain_with_the_pooled_data_predicts_the_pooled_model():
    # a residual over a pooled model fitted on the same data has nothing left to explain (its
    # offsets are the pooled model's leave-one-out predictions: what is left is noise)
    X, Y = _drive(100, 0.8, 0)
    pooled, _ = fit_hierarchical_models({"grass": (X, Y)}, random_state=0, n_restarts=1, **FAST)
    Xt = _drive(20, 0.8, 1)[0]
    mh, vh = _residual(pooled, [(X, Y)], 0, n_restarts=1).predict(Xt, return_var=True)
    mp, vp = pooled.predict(Xt, return_var=True)
    # the same up to a fraction of the noise (sd 0.02) the data carry
    assert np.sqrt(np.mean((mh - mp) ** 2)) < 0.005
    assert np.max(np.abs(mh - mp)) < 0.02
    # variance: pooled latent + residual latent + residual noise, where the residual's two parts
    # add up to about the leave-one-out error variance (noise + pooled latent): of the pooled
    # variance's size (the two-stage form counts the pooled latent variance about twice)
    assert np.all((vh > 0.5 * vp) & (vh < 2.0 * vp))


def test_terrain_with_little_data_borrows_from_the_pooled_model():
    # 15 cases of asphalt that behaves like grass: the residual over the pooled model wins the
    # marginal-likelihood choice and predicts better than a GP of the 15 cases alone
    Xg, Yg = _drive(120, 0.8, 0)
    Xa, Ya = _drive(15, 0.8, 1)
    pooled, models = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                             random_state=0, n_restarts=0, **FAST)
    assert models["asphalt"].prior is pooled
    own = GPVelocityModel("asphalt", random_state=0, **FAST).fit(Xa, Ya)
    Xt = _drive(40, 0.8, 2)[0]
    truth = np.column_stack([0.4 * (Xt[:, 1] + Xt[:, 3]), 0.4 * (Xt[:, 3] - Xt[:, 1])])
    err_h = np.sqrt(np.mean((models["asphalt"].predict(Xt, check_range=False) - truth) ** 2))
    err_own = np.sqrt(np.mean((own.predict(Xt, check_range=False) - truth) ** 2))
    assert err_h < 0.75 * err_own


def test_terrain_with_much_data_matches_its_own_gp():
    # the pooled model is dominated by another terrain (gain 1.0); asphalt's own data (gain 0.5)
    # decide: its residual model predicts what an independent GP on its data predicts
    Xg, Yg = _drive(120, 1.0, 0)
    Xa, Ya = _drive(120, 0.5, 1)
    pooled, models = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                             random_state=0, n_restarts=0, **FAST)
    own = GPVelocityModel("asphalt", random_state=0, **FAST).fit(Xa, Ya)
    Xt = _drive(40, 0.5, 2)[0]
    truth = np.column_stack([0.25 * (Xt[:, 1] + Xt[:, 3]), 0.25 * (Xt[:, 3] - Xt[:, 1])])
    mh, mo, mp = models["asphalt"].predict(Xt), own.predict(Xt), pooled.predict(Xt)
    assert np.sqrt(np.mean((mh - mo) ** 2)) < 0.02
    assert np.sqrt(np.mean((mh - truth) ** 2)) < 0.03
    assert np.sqrt(np.mean((mp - truth) ** 2)) > 0.05  # the pooled model alone is wrong here


def test_residual_mean_and_variance_closed_form():
    # RW eq. 2.23/2.24 with the prior's prediction as mean function (RW Sec. 2.7)
    Xg, Yg = _drive(80, 1.0, 0)
    Xa, Ya = _drive(60, 0.5, 1)
    pooled, models = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                             random_state=0, n_restarts=0, **FAST)
    m = _residual(pooled, [(Xg, Yg), (Xa, Ya)], 1)
    Xt = _drive(7, 0.5, 2)[0]
    mean, var = m.predict(Xt, return_var=True)
    pm, pv = pooled.predict(Xt, return_var=True)
    Xs, Xts = m.x_scaler_(Xa), m.x_scaler_(Xt)
    # the offsets: the pooled model's predictions, leave-one-out at its own training cases
    offset = pooled.predict(np.vstack([Xg, Xa]))
    offset[pooled.train_index_] = pooled.loo_mean()
    R = (Ya - offset[80:] - m.y_scaler_.mean) / m.y_scaler_.scale
    for k, reg in enumerate(m.models_):
        kern, noise = reg.kernel_, reg.noise_variance_
        A = kern(Xs) + noise * np.eye(len(Xs))
        Ks = kern(Xs, Xts)
        mu = Ks.T @ np.linalg.solve(A, R[:, k])
        vr = kern.diag(Xts) - np.sum(Ks * np.linalg.solve(A, Ks), axis=0)
        s = m.y_scaler_.scale[k]
        np.testing.assert_allclose(mean[:, k], pm[:, k] + mu * s + m.y_scaler_.mean[k],
                                   rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(var[:, k], pv[:, k] - pooled.noise_var_[k] + vr * s**2
                                   + noise * s**2, rtol=1e-7, atol=1e-12)
    # the streaming path and the core's predict agree with it
    fm, fv = m.predict_first_var(Xt)
    np.testing.assert_allclose(fm, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fv, var[0], rtol=1e-10, atol=1e-12)
    cm, cv = m.predict_core(Xt)
    np.testing.assert_allclose(cm, mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cv, var, rtol=1e-7, atol=1e-12)


def test_linear_kernel_is_bayesian_linear_regression():
    # k = c (sigma_0^2 + x . x'): the posterior mean is ridge regression on [x, sigma_0] with
    # penalty noise / c (RW eq. 2.11 with Sigma_p = c I)
    X, Y = _drive(90, 0.7, 3)
    m = GPVelocityModel("lin", kernel="linear", random_state=0, **FAST).fit(X, Y)
    Xt = _drive(10, 0.7, 4)[0]
    mean = m.predict(Xt)
    for k, reg in enumerate(m.models_):
        c = reg.kernel_.k1.constant_value
        s0 = reg.kernel_.k2.sigma_0
        Phi = np.column_stack([m.x_scaler_(X), np.full(len(X), s0)])
        Pt = np.column_stack([m.x_scaler_(Xt), np.full(len(Xt), s0)])
        y = (Y[:, k] - m.y_scaler_.mean[k]) / m.y_scaler_.scale[k]
        w = np.linalg.solve(Phi.T @ Phi + reg.noise_variance_ / c * np.eye(7), Phi.T @ y)
        np.testing.assert_allclose(mean[:, k], (Pt @ w) * m.y_scaler_.scale[k]
                                   + m.y_scaler_.mean[k], rtol=1e-7, atol=1e-9)


def test_restarts_never_lower_the_lml():
    X, Y = _drive(80, 0.9, 5)
    kw = {"n_max": 80, "n_hyper": 80, "maxiter": 10}
    one = GPVelocityModel("a", random_state=3, n_restarts=0, **kw).fit(X, Y)
    three = GPVelocityModel("a", random_state=3, n_restarts=2, **kw).fit(X, Y)
    for r1, r3 in zip(one.models_, three.models_, strict=True):
        assert r3.log_marginal_likelihood_value_ >= r1.log_marginal_likelihood_value_ - 1e-8


def test_streaming_cost_is_one_kernel_row_per_level(monkeypatch):
    # predict_first_var: one predict_f per output and level, the variance only at the first row,
    # so a step costs O(n_pooled + n_terrain), at most twice a single model's
    Xg, Yg = _drive(80, 1.0, 0)
    Xa, Ya = _drive(40, 0.5, 1)
    pooled, _ = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                        random_state=0, n_restarts=0, **FAST)
    m = _residual(pooled, [(Xg, Yg), (Xa, Ya)], 1)
    from terragp.gp import GPRegressor

    calls = []
    orig = GPRegressor.predict_f

    def counting(self, X, n_var=None, output=0, check_input=True):
        calls.append((self.X_train_.shape[0], X.shape[0], n_var))
        return orig(self, X, n_var=n_var, output=output, check_input=check_input)

    monkeypatch.setattr(GPRegressor, "predict_f", counting)
    m.predict_first_var(_drive(11, 0.5, 2)[0])
    assert sorted(calls) == sorted([(min(80 + 40, FAST["n_max"]), 11, 1)] * 2 + [(40, 11, 1)] * 2)


def test_hierarchical_state_round_trip_without_pickle():
    Xg, Yg = _drive(60, 1.0, 0)
    Xa, Ya = _drive(30, 0.5, 1)
    pooled, _ = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                        random_state=0, n_restarts=1, kernel="linear", **FAST)
    m = _residual(pooled, [(Xg, Yg), (Xa, Ya)], 1, kernel="linear")
    arrays, meta = m.to_state()
    assert {"prior__v__X_train", "prior__x_scale", "v__X_train"} <= set(arrays)
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
    back = GPVelocityModel.from_state(arrays, json.loads(json.dumps(meta)))
    assert back.kernel == "linear" and back.prior is not None and back.prior.name == "pooled"
    Xt = _drive(9, 0.5, 2)[0]
    for a, b in zip(m.predict(Xt, return_var=True), back.predict(Xt, return_var=True),
                    strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    # a kinematic prior round-trips too
    k = GPVelocityModel("k", prior=KinematicVelocityModel(0.9), random_state=0, **FAST).fit(Xa,
                                                                                         Ya)
    a2, m2 = k.to_state()
    back = GPVelocityModel.from_state(a2, json.loads(json.dumps(m2)))
    assert isinstance(back.prior, KinematicVelocityModel) and back.prior.track_width_m == 0.9
    np.testing.assert_allclose(back.predict(Xt), k.predict(Xt), rtol=1e-9, atol=1e-12)
    # a state written before priors existed loads as a model without one
    old = {key: v for key, v in meta.items() if key not in ("prior", "kernel", "n_restarts")}
    plain = GPVelocityModel.from_state({key: v for key, v in arrays.items()
                                        if not key.startswith("prior__")}, old)
    assert plain.prior is None and plain.kernel == "se" and plain.n_restarts == 0
    with pytest.raises(ValueError, match="prior is a 'SVR'"):
        GPVelocityModel.from_state(arrays, {**meta, "prior": {"estimator": "SVR"}})


def test_loo_mean_is_the_refit_without_the_case():
    # RW eq. 5.12 against the GP refitted without case i (same hyperparameters)
    X, Y = _drive(40, 0.8, 6)
    m = GPVelocityModel("a", random_state=0, **FAST).fit(X, Y)
    loo = m.loo_mean()
    from terragp.gp import GPRegressor

    for i in (0, 17):
        keep = np.arange(40) != i
        for k, reg in enumerate(m.models_):
            Xs = reg.X_train_
            refit = GPRegressor(kernel=reg.kernel_, noise_variance=reg.noise_variance_,
                                optimizer=None).fit(Xs[keep], reg.y_train_[keep])
            mu = refit.predict(Xs[i:i + 1])[0] * m.y_scaler_.scale[k] + m.y_scaler_.mean[k]
            assert loo[i, k] == pytest.approx(mu, rel=1e-7, abs=1e-10)
