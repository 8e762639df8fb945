"""Estimator behaviour: scikit-learn compatibility, multi-output, serialisation, bad input."""

import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GridSearchCV, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from terragp.errors import InputError, NotPositiveDefiniteError
from terragp.gp import (
    ConstantKernel,
    GPClassifier,
    GPRegressor,
    LogMean,
    SquaredExponential,
    berczi_kernel,
)
from terragp.gp.kernels import Kernel
from terragp.gp.serialize import estimator_from_state, estimator_to_state


@pytest.fixture
def data(rng):
    X = rng.normal(size=(60, 2))
    y = (X[:, 0] + 0.5 * rng.normal(size=60) > 0).astype(int)
    return X, y


def test_sklearn_tools_work(data):
    X, y = data
    est = GPClassifier(kernel=ConstantKernel(1.0) * SquaredExponential(1.0), optimizer=None)
    c = clone(est)
    assert c.get_params()["kernel__k2__length_scale"] == 1.0
    assert len(cross_val_score(est, X, y, cv=3)) == 3
    gs = GridSearchCV(est, {"kernel__k2__length_scale": [0.3, 1.0, 3.0]}, cv=3,
                      scoring="roc_auc").fit(X, y)
    assert gs.best_params_["kernel__k2__length_scale"] in (0.3, 1.0, 3.0)
    pipe = make_pipeline(StandardScaler(), GPClassifier(optimizer=None)).fit(X, y)
    assert pipe.score(X, y) > 0.7
    reg = make_pipeline(StandardScaler(), GPRegressor(optimizer=None)).fit(X, X[:, 0])
    assert reg.score(X, X[:, 0]) > 0.9


def test_multiclass_follows_from_labels(rng):
    X = rng.normal(size=(70, 2))
    y = np.array(["sand", "grass", "asphalt"])[np.digitize(X[:, 0], [-0.4, 0.4])]
    clf = GPClassifier(optimizer=None, random_state=0).fit(X, y)
    assert list(clf.classes_) == ["asphalt", "grass", "sand"]
    p = clf.predict_proba(X[:5])
    assert p.shape == (5, 3)
    mu, cov = clf.latent_mean_and_variance(X[:5])
    assert mu.shape == (5, 3) and cov.shape == (5, 3, 3)
    assert np.mean(clf.predict(X) == y) > 0.8


def test_regression_multi_output_independent(rng):
    X = rng.normal(size=(50, 1))
    Y = np.c_[np.sin(X[:, 0]), 5.0 * np.cos(X[:, 0])]
    r = GPRegressor(random_state=0).fit(X, Y)
    m, sd = r.predict(X[:4], return_std=True)
    assert m.shape == (4, 2) and sd.shape == (4, 2)
    assert r.outputs_[0].kernel.theta[0] != pytest.approx(r.outputs_[1].kernel.theta[0])
    single = GPRegressor(random_state=0).fit(X, Y[:, 1])
    np.testing.assert_allclose(single.predict(X[:4]), m[:, 1], rtol=1e-6)


def test_variance_grows_away_from_data(rng):
    X = rng.uniform(-1, 1, size=(40, 1))
    r = GPRegressor(optimizer=None).fit(X, np.sin(X[:, 0]))
    _, sd = r.predict(np.array([[0.0], [3.0], [10.0]]), return_std=True)
    assert sd[0] < sd[1] < sd[2]


@pytest.mark.parametrize("est", [
    GPClassifier(kernel=berczi_kernel(2.0, 1.0), mean=LogMean(0.5, 1.0), optimizer=None),
    GPClassifier(optimizer=None),
    GPRegressor(optimizer=None, normalize_y=True),
])
def test_state_roundtrip(est, rng):
    X = rng.normal(size=(40, 3))
    y = np.digitize(X[:, 0], [0.0]) if isinstance(est, GPClassifier) else X[:, 0] ** 2
    if isinstance(est, GPClassifier) and est.mean is None:
        y = np.digitize(X[:, 0], [-0.5, 0.5])
    est.fit(X, y)
    arrays, meta = estimator_to_state(est)
    import json

    json.dumps(meta)
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
    back = estimator_from_state(arrays, meta)
    Xs = rng.normal(size=(7, 3))
    if isinstance(est, GPClassifier):
        np.testing.assert_allclose(back.predict_proba(Xs), est.predict_proba(Xs), atol=1e-10)
    else:
        np.testing.assert_allclose(back.predict(Xs), est.predict(Xs), rtol=1e-10)


# ---- bad input ---------------------------------------------------------------------------
def test_nan_inf_shapes_lengths_classes(data):
    X, y = data
    Xn = X.copy()
    Xn[3, 1] = np.nan
    with pytest.raises(InputError, match="contains NaN values in 1 row.*row 3"):
        GPClassifier().fit(Xn, y)
    Xi = X.copy()
    Xi[5, 0] = np.inf
    with pytest.raises(InputError, match="infinite"):
        GPRegressor().fit(Xi, y.astype(float))
    with pytest.raises(InputError, match="must be 2-D"):
        GPClassifier().fit(X[:, 0], y)
    with pytest.raises(InputError, match="mismatched lengths: X has 60 samples, y has 59"):
        GPClassifier().fit(X, y[:-1])
    with pytest.raises(InputError, match="at least two classes"):
        GPClassifier().fit(X, np.zeros(60))
    with pytest.raises(InputError, match="y contains NaN"):
        GPRegressor().fit(X, np.full(60, np.nan))
    clf = GPClassifier(optimizer=None).fit(X, y)
    with pytest.raises(InputError, match="has 3 features, but the model was fitted with 2"):
        clf.predict(np.ones((2, 3)))


def test_predict_before_fit():
    with pytest.raises(NotFittedError, match="not fitted yet: call fit"):
        GPClassifier().predict(np.ones((2, 2)))
    with pytest.raises(NotFittedError, match="not fitted yet"):
        GPRegressor().predict(np.ones((2, 2)))


class _Indefinite(Kernel):
    """A user kernel that is not positive definite (negative eigenvalues)."""

    def _hyperparameters(self):
        return []

    def _K(self, X, Y):
        Y = X if Y is None else Y
        return -(X @ Y.T) - 1.0

    def _gradient(self, X):
        return iter(())

    def diag(self, X):
        return -np.sum(X * X, axis=1) - 1.0


def test_not_positive_definite_beyond_jitter(data):
    X, y = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(NotPositiveDefiniteError, match="not positive definite even with"):
            GPRegressor(kernel=_Indefinite(), noise_variance=1e-6, optimizer=None).fit(
                X, y.astype(float))


def test_foreign_kernel_rejected(data):
    from sklearn.gaussian_process.kernels import RBF

    X, y = data
    with pytest.raises(TypeError, match="terragp.gp.kernels.Kernel"):
        GPClassifier(kernel=RBF()).fit(X, y)


def test_warm_start_reuses_the_mode(rng):
    X = rng.normal(size=(60, 2))
    y = np.digitize(X[:, 0], [-0.5, 0.5])
    clf = GPClassifier(optimizer=None, warm_start=True).fit(X, y)
    cold_lml, cold_iters = clf.log_marginal_likelihood_value_, clf.n_newton_
    clf.fit(X, y)
    assert clf.n_newton_ < cold_iters
    assert clf.log_marginal_likelihood_value_ == pytest.approx(cold_lml, rel=1e-10)
    clf.fit(X, (X[:, 0] > 0).astype(int))  # binary now: the 3-class mode is not reused
    assert clf.posterior_.a.shape == (60,)
