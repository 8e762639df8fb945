"""The issue-10 methods gpc_height_robust / gpc_gestalt_robust: fitted log mean, robust
likelihood, grid over theta3 and theta4, and their model files."""

from __future__ import annotations

import numpy as np
import pytest

from terragp.config import PatchConfig
from terragp.gp import RobustLogistic
from terragp.terrain.classifiers import (
    DEFAULT_ROBUST_EPSILON,
    METHODS,
    PAPER_METHODS,
    REPRESENTATION,
    OriginScaler,
    TraversabilityClassifier,
    fit_log_mean,
)
from terragp.terrain.model import load_traversability_model, save_traversability_model
from terragp.terrain.selection import SelectionConfig, hyperparameter_grid
from terragp.terrain.training import fit_traversability
from tests.terrain.test_training import _synthetic


def test_the_paper_methods_are_unchanged_and_the_robust_ones_added():
    assert PAPER_METHODS == ("gpc_height", "gpc_gestalt", "svm_height", "svm_gestalt",
                             "heuristic_gestalt")
    assert METHODS[:5] == PAPER_METHODS
    assert {m: REPRESENTATION[m] for m in METHODS[5:]} == {"gpc_height_robust": "height",
                                                           "gpc_gestalt_robust": "gestalt"}


def test_log_mean_fit_recovers_a_logistic_trend():
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(4000, 3)) * rng.uniform(0.2, 3.0, (4000, 1))
    th1, th2 = 2.0, 0.25  # m = 2 log(0.25 ||x||^2): m = 0 at ||x||^2 = 4
    m = th1 * np.log(th2 * np.sum(Z**2, axis=1))
    y = rng.random(4000) < 1.0 / (1.0 + np.exp(-m))
    a, b = fit_log_mean(Z, y)
    assert a == pytest.approx(th1, rel=0.15) and b == pytest.approx(th2, rel=0.3)


def test_log_mean_slope_is_never_negative():
    rng = np.random.default_rng(1)
    Z = rng.normal(size=(300, 2)) * rng.uniform(0.2, 3.0, (300, 1))
    y = np.sum(Z**2, axis=1) < 1.0  # rougher = safer: nonsense for terrain, floored
    a, b = fit_log_mean(Z, y)
    assert a == 1e-3 and 1e-6 <= b <= 1e6


def test_robust_grid_searches_theta3_and_theta4_only():
    grid = hyperparameter_grid("gpc_gestalt_robust", SelectionConfig(), np.ones((5, 3)))
    assert len(grid) == 9 and all(set(g) == {"theta3", "theta4"} for g in grid)


@pytest.mark.parametrize("method", ["gpc_height_robust", "gpc_gestalt_robust"])
def test_robust_fit_fills_the_mean_and_uses_the_robust_likelihood(method):
    ps = _synthetic()
    X = ps.features(REPRESENTATION[method])
    clf = TraversabilityClassifier(method, {"theta3": 30.0, "theta4": 1.0}).fit(X, ps.y)
    scale = OriginScaler(per_feature=REPRESENTATION[method] == "gestalt").fit(X)
    th1, th2 = fit_log_mean(scale.transform(X), ps.y)
    assert clf.params == {"theta3": 30.0, "theta4": 1.0, "theta1": th1, "theta2": th2}
    lik = clf.estimator_.likelihood_
    assert isinstance(lik, RobustLogistic) and lik.epsilon == DEFAULT_ROBUST_EPSILON
    assert clf.fitted_params_["epsilon"] == DEFAULT_ROBUST_EPSILON
    p = clf.predict_proba(X)
    assert p[ps.y].min() > 0.5 > 0.1 > p[~ps.y].max()


def test_given_mean_and_epsilon_are_kept():
    ps = _synthetic()
    params = {"theta1": 1.0, "theta2": 0.1, "theta3": 30.0, "theta4": 1.0, "epsilon": 0.2}
    clf = TraversabilityClassifier("gpc_gestalt_robust", params).fit(ps.gestalt, ps.y)
    assert clf.params == params and clf.estimator_.likelihood_.epsilon == 0.2


def test_robust_model_file_round_trip(tmp_path):
    ps = _synthetic()
    fit = fit_traversability(ps.heights, ps.y, "gpc_height_robust", n_select=100, max_train=None)
    assert set(fit.params) == {"theta3", "theta4"}  # the grid's; the mean is fitted
    assert fit.train_index.size == len(ps)  # max_train=None: every patch
    f, _ = save_traversability_model(tmp_path / "m.npz", fit.classifier, ps.heights, ps.y,
                                  patch_config=PatchConfig())
    back = load_traversability_model(f)
    assert back.method == "gpc_height_robust"
    assert {"theta1", "theta2", "theta3", "theta4"} <= set(back.meta["params"])
    np.testing.assert_allclose(back.predict_proba(ps.heights),
                               fit.classifier.predict_proba(ps.heights), rtol=1e-9, atol=1e-12)
