"""Adding labels to a trained traversability classifier (issue 10 item 4, issue 12 item 2)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from terragp.errors import InputError
from terragp.terrain.ask import add_answers, can_update
from terragp.terrain.classifiers import TraversabilityClassifier


def _gestalt(n: int, seed: int):
    rng = np.random.default_rng(seed)
    X = np.abs(rng.normal(size=(n, 3))) * [5.0, 0.02, 0.05]
    y = ((X[:, 0] > 6) | (X[:, 2] > 0.08)).astype(int)
    return X, y


@pytest.mark.parametrize("method", ["gpc_gestalt", "gpc_gestalt_robust"])
def test_sparse_update_equals_a_fit_on_the_union_with_the_same_state(method):
    X, y = _gestalt(400, 0)
    params = {"theta1": 0.5, "theta2": 0.1, "theta3": 1.0, "theta4": 1.0, "n_inducing": 60}
    a = TraversabilityClassifier(method, dict(params)).fit(X[:350], y[:350])
    assert can_update(a)
    a.update(X[350:], y[350:])
    # the same prior, scaling and inducing inputs, fitted on the union at once
    est = a.estimator_
    b = TraversabilityClassifier(method, dict(params))
    b.scaler_ = a.scaler_
    b.estimator_ = clone(est)
    Z = b._prep(X)
    b.estimator_.set_params(optimizer=None)
    b.estimator_.fit(Z, y)
    Xt, _ = _gestalt(200, 1)
    # the refit draws its own inducing inputs from the union: agree closely, not exactly
    assert np.max(np.abs(a.predict_proba(Xt) - b.predict_proba(Xt))) < 0.05


def test_non_gp_classifiers_say_what_they_cannot():
    X, y = _gestalt(200, 0)
    svm = TraversabilityClassifier("svm_gestalt", {"C": 1.0, "gamma": 1.0}).fit(X, y)
    assert not can_update(svm)
    with pytest.raises(InputError, match="no incremental update"):
        svm.update(X[:5], y[:5])
    with pytest.raises(InputError, match="not trained"):
        TraversabilityClassifier("gpc_gestalt", {"theta1": 1, "theta2": 1, "theta3": 1,
                                                 "theta4": 1}).update(X[:5], y[:5])


def test_add_answers_updates_a_sparse_gpc_and_leaves_the_original():
    X, y = _gestalt(300, 2)
    params = {"theta3": 1.0, "theta4": 1.0, "n_inducing": 50}
    clf = TraversabilityClassifier("gpc_gestalt_robust", dict(params)).fit(X, y)
    before = clf.predict_proba(X[:20]).copy()
    pts = np.zeros((0, 3))
    from terragp.terrain.maps import MapPatches
    from terragp.terrain.patches import PatchConfig
    cfg = PatchConfig()
    rng = np.random.default_rng(0)
    H = np.zeros((1, 4, cfg.n_cells ** 2))
    H[0, 2:] = rng.uniform(0.2, 0.5, size=(2, cfg.n_cells ** 2))  # two rough cells
    grid = MapPatches(np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.zeros(1), H, cfg, 0)
    qs = [{"ix": 1, "iy": 0, "heading_index": 0, "x_m": 1.0, "y_m": 0.0, "yaw_rad": 0.0},
          {"ix": 1, "iy": 1, "heading_index": 0, "x_m": 1.0, "y_m": 1.0, "yaw_rad": 0.0}]
    new, Xu, yu = add_answers(clf, X, y, pts, qs, np.array([1, 1]), cfg, patches=grid)
    assert new is not clf and Xu.shape[0] == 302 and yu[-2:].tolist() == [1, 1]
    np.testing.assert_array_equal(clf.predict_proba(X[:20]), before)
    assert new.estimator_.posterior_ is not None
    refit, _, _ = add_answers(clf, X, y, pts, qs, np.array([1, 1]), cfg, patches=grid,
                              incremental=False)
    assert np.max(np.abs(new.predict_proba(Xu) - refit.predict_proba(Xu))) < 0.1
