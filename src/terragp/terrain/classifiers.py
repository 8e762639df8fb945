"""The five terrain-assessment methods of seed 000 (Sec. III-C, V), and two robust variants,
behind one interface.

=====================  ==================  ==============================================
method                 representation      model
=====================  ==================  ==============================================
``gpc_height``         25 cell heights     GPC, log mean + SE-times-dot-product kernel
``gpc_gestalt``        slope, rough, step  the same GPC
``svm_height``         25 cell heights     RBF SVM, Platt probabilities
``svm_gestalt``        slope, rough, step  RBF SVM, Platt probabilities
``heuristic_gestalt``  slope, rough, step  GESTALT thresholds (found by grid search)
``gpc_height_robust``  25 cell heights     GPC, robust likelihood, fitted log mean
``gpc_gestalt_robust`` slope, rough, step  GPC, robust likelihood, fitted log mean
=====================  ==================  ==============================================

The last two are not the paper's (issue 10): the same prior kernel, an epsilon-contaminated
logistic likelihood (:class:`terragp.gp.RobustLogistic`, ``epsilon`` = ``params["epsilon"]``,
default :data:`DEFAULT_ROBUST_EPSILON`) that knows some labels are wrong, and the log mean's
``theta1, theta2`` fitted to the labels (:func:`fit_log_mean`) unless ``params`` gives them; the
grid searches ``theta3, theta4`` only. Their ``predict_proba`` is the probability of the
terrain's class, not of a (noisy) label.

The GPC prior (Sec. III-C): ``m(x) = theta1 log(theta2 ||x||^2)`` and
``k(xi, xj) = theta3 exp(-||xi - xj||^2 / (2 theta4)) xi.T xj`` make flat terrain (the origin)
certainly traversable and rough terrain uncertain. Because both depend on the distance from the
origin, inputs are scaled without centring: cell heights by one scalar (keeping the patch's
geometry), GESTALT statistics per column, so that the training set's median ``||x||^2`` is 1.
The SVMs use ``CalibratedClassifierCV(SVC(), ensemble=False)``: one RBF SVC on all the training
data with a sigmoid fitted to cross-validated decision values (scikit-learn 1.9's replacement of
the deprecated ``SVC(probability=True)``, the same Platt scaling). The heuristic scores a patch
by ``s = max(slope / slope_max, step / step_max, roughness / roughness_max)`` and reports
``p = clip(s / 2, 0, 1)``: untraversable (p > 0.5) exactly when a statistic exceeds its threshold,
with GESTALT's linear "goodness" ramp in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from terragp.errors import InputError

__all__ = [
    "DEFAULT_ROBUST_EPSILON",
    "METHODS",
    "PAPER_METHODS",
    "REPRESENTATION",
    "HeuristicGestalt",
    "OriginScaler",
    "ProbabilisticClassifier",
    "TraversabilityClassifier",
    "check_method",
    "fit_log_mean",
    "make_estimator",
    "with_inducing",
]

METHODS = ("gpc_height", "gpc_gestalt", "svm_height", "svm_gestalt", "heuristic_gestalt",
           "gpc_height_robust", "gpc_gestalt_robust")
REPRESENTATION = {"gpc_height": "height", "gpc_gestalt": "gestalt", "svm_height": "height",
                  "svm_gestalt": "gestalt", "heuristic_gestalt": "gestalt",
                  "gpc_height_robust": "height", "gpc_gestalt_robust": "gestalt"}
#: The paper's five methods (seed 000, Fig. 9), in its order.
PAPER_METHODS = METHODS[:5]
#: Share of uninformative labels of the ``*_robust`` methods' likelihood when ``params`` has no
#: ``epsilon`` (:class:`terragp.gp.RobustLogistic`).
DEFAULT_ROBUST_EPSILON = 0.1


def check_method(method: str) -> str:
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    return method


class ProbabilisticClassifier(Protocol):
    """What :class:`TraversabilityClassifier` needs of its estimator (see :func:`make_estimator`).

    ``predict_proba`` returns (N, 2) probabilities, column 1 the untraversable class.
    """

    def fit(self, X: np.ndarray, y: np.ndarray) -> Any: ...

    def predict_proba(self, X: np.ndarray) -> np.ndarray: ...


@dataclass
class OriginScaler:
    """Scale inputs without centring so that the median squared norm is 1.

    ``per_feature=False`` divides by one scalar (cell heights keep their shape);
    ``per_feature=True`` first gives every column unit RMS about zero (GESTALT units differ).
    """

    per_feature: bool = False
    scale_: np.ndarray | None = None

    def fit(self, X: np.ndarray) -> OriginScaler:
        X = np.asarray(X, dtype=float)
        s = np.sqrt(np.mean(X**2, axis=0)) if self.per_feature else np.ones(X.shape[1])
        s = np.where(s > 0, s, 1.0)
        med = np.median(np.sum((X / s) ** 2, axis=1))
        self.scale_ = s * np.sqrt(med if med > 0 else 1.0)
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        if self.scale_ is None:
            raise InputError("OriginScaler is not fitted")
        return np.asarray(X, dtype=float) / self.scale_


class HeuristicGestalt:
    """GESTALT's thresholds on slope (deg), roughness (m) and step (m) (seed 000, Sec. V).

    ``p(untraversable) = clip(max_i(f_i / t_i) / 2, 0, 1)``.
    """

    def __init__(self, slope_max_deg: float = 20.0, roughness_max_m: float = 0.05,
                 step_max_m: float = 0.25) -> None:
        self.slope_max_deg = slope_max_deg
        self.roughness_max_m = roughness_max_m
        self.step_max_m = step_max_m

    def thresholds(self) -> np.ndarray:
        return np.array([self.slope_max_deg, self.roughness_max_m, self.step_max_m])

    def fit(self, X: np.ndarray, y: np.ndarray) -> HeuristicGestalt:
        """Nothing to fit: the thresholds are chosen outside (grid search)."""
        return self

    def score(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise InputError(f"the heuristic takes GESTALT statistics (N, 3), got {X.shape}")
        return np.max(X / self.thresholds(), axis=1)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        p = np.clip(0.5 * self.score(X), 0.0, 1.0)
        return np.stack([1 - p, p], axis=1)


def make_estimator(method: str, params: dict, random_state: int = 0,
                   lml: bool = False) -> ProbabilisticClassifier:
    """An unfitted estimator of ``method`` with hyperparameters ``params``.

    GPC ``params``: ``theta1..theta4`` (natural units, on origin-scaled inputs); with ``lml=True``
    they are the optimiser's start and ``bounds`` (dict of (low, high)) its box; ``n_inducing``
    (optional) makes it the sparse FITC-Laplace GPC of the same prior with that many inducing
    inputs (k-means++ of the training inputs, :class:`terragp.gp.GPClassifier`). SVM: ``C``,
    ``gamma`` (on standardised inputs). Heuristic: ``slope_max_deg``, ``roughness_max_m``,
    ``step_max_m``.
    """
    check_method(method)
    if method.startswith("gpc"):
        from terragp.gp import GPClassifier, LogMean, berczi_kernel, bounded_lbfgs

        b = params.get("bounds", {}) if lml else {}
        fixed = "fixed"
        kern = berczi_kernel(params["theta3"], params["theta4"],
                             theta3_bounds=tuple(b.get("theta3", (1e-5, 1e5))) if lml else fixed,
                             theta4_bounds=tuple(b.get("theta4", (1e-6, 1e6))) if lml else fixed)
        mean = LogMean(params["theta1"], params["theta2"],
                       theta1_bounds=tuple(b.get("theta1", (1e-4, 1e3))) if lml else fixed,
                       theta2_bounds=tuple(b.get("theta2", (1e-6, 1e6))) if lml else fixed)
        opt = bounded_lbfgs(int(params.get("maxiter", 50))) if lml else None
        lik = "logistic"
        if method.endswith("_robust"):
            lik = f"robust_logistic:{float(params.get('epsilon', DEFAULT_ROBUST_EPSILON)):.17g}"
        n_ind = params.get("n_inducing")
        return GPClassifier(kernel=kern, mean=mean, likelihood=lik, optimizer=opt,
                            random_state=random_state,
                            n_inducing=None if n_ind is None else int(n_ind))
    if method.startswith("svm"):
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        svc = make_pipeline(StandardScaler(),
                            SVC(kernel="rbf", C=params["C"], gamma=params["gamma"]))
        return CalibratedClassifierCV(svc, method="sigmoid", cv=5, ensemble=False)
    return HeuristicGestalt(params["slope_max_deg"], params["roughness_max_m"],
                            params["step_max_m"])


def with_inducing(method: str, params: dict, n_fit: int, n_inducing: int | None) -> dict:
    """``params`` of ``method``, made sparse when a GPC trains on more than ``n_inducing`` patches.

    The exact GPC is O(n^3); above ``n_inducing`` training patches the fit becomes the sparse
    FITC-Laplace GPC of the same prior with ``n_inducing`` inducing inputs
    (``params["n_inducing"]``, :func:`make_estimator`). Other methods, smaller sets and
    ``n_inducing=None`` leave ``params`` as they are. Every final fit of the protocol and of the
    maps goes through this one rule.
    """
    if method.startswith("gpc") and n_inducing and n_fit > n_inducing:
        return dict(params, n_inducing=int(n_inducing))
    return params


def fit_log_mean(Z: np.ndarray, y: np.ndarray, sq_norm: np.ndarray | None = None
                 ) -> tuple[float, float]:
    """``theta1, theta2`` of the log mean fitted to the labels: the ``*_robust`` methods' prior.

    The seed-000 mean ``m(x) = theta1 log(theta2 ||x||^2) = theta1 log ||x||^2 + theta1 log
    theta2`` is a logistic regression of the label on ``log ||x||^2`` (slope ``theta1``,
    intercept ``theta1 log theta2``). Fitted so (maximum likelihood, scikit-learn's
    ``LogisticRegression`` without penalty) it is what the labels say about roughness alone; the
    GP models what is left, and far from the training patches, where the labels give no
    evidence, the prediction goes back to it (the grid's ``theta2 <= 0.1`` puts ``m = 0`` at
    ``||x||^2 >= 10``, beyond most labelled hazards, so unseen rough patches came out near
    p = 0.5). The slope is floored at 1e-3 (``theta1 > 0``: rougher never means safer).

    Parameters
    ----------
    Z : ndarray of shape (N, D)
        Origin-scaled inputs (:class:`OriginScaler`).
    y : ndarray of shape (N,) of {0, 1}
    sq_norm : ndarray of shape (N,), optional
        The squared "norm" the mean is taken over, when not ``||z||^2`` (an experiment's
        mean over another score of the patch); ``Z`` is then not read.

    Returns
    -------
    theta1, theta2 : float
    """
    from sklearn.linear_model import LogisticRegression

    sq = np.einsum("ij,ij->i", Z, Z) if sq_norm is None else np.asarray(sq_norm, dtype=float)
    u = np.log(np.maximum(sq, 1e-6))[:, None]
    lr = LogisticRegression(C=np.inf, max_iter=1000).fit(u, np.asarray(y).astype(np.int64))
    th1 = max(float(lr.coef_[0, 0]), 1e-3)
    th2 = float(np.clip(np.exp(float(lr.intercept_[0]) / th1), 1e-6, 1e6))
    return th1, th2


def gpc_hyperparameters(est) -> dict:
    """``theta1..theta4`` of a fitted :class:`terragp.gp.GPClassifier` with the seed-000 prior
    (and ``epsilon`` with the robust likelihood)."""
    k = est.kernel_
    out = {"theta1": float(est.mean_.theta1), "theta2": float(est.mean_.theta2),
           "theta3": float(k.k1.k1.constant_value), "theta4": float(k.k1.k2.length_scale) ** 2}
    eps = getattr(est.likelihood_, "epsilon", None)
    if eps is not None:
        out["epsilon"] = float(eps)
    return out


@dataclass
class TraversabilityClassifier:
    """One method with its input scaling: ``fit(X, y)``, ``predict_proba(X) -> p(untraversable)``.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    params : dict
        Hyperparameters (see :func:`make_estimator`).
    lml : bool
        GPC only: optimise the hyperparameters by the Laplace LML from ``params``.
    """

    method: str
    params: dict
    lml: bool = False
    random_state: int = 0
    scaler_: OriginScaler | None = None
    estimator_: ProbabilisticClassifier | None = None
    fitted_params_: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_method(self.method)

    @property
    def representation(self) -> str:
        return REPRESENTATION[self.method]

    def _prep(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or not np.all(np.isfinite(X)):
            raise InputError(f"{self.method} needs finite (N, D) features, got shape {X.shape}")
        if self.method.startswith("gpc"):
            if self.scaler_ is None:
                raise InputError(f"the {self.method} classifier has no input scaling; "
                                 "call fit first")
            return self.scaler_.transform(X)
        return X

    def fit(self, X: np.ndarray, y: np.ndarray) -> TraversabilityClassifier:
        X = np.asarray(X, dtype=float)
        y = np.asarray(y).astype(np.int64)
        if np.unique(y).size < 2:
            raise InputError(f"{self.method} needs both traversable and untraversable examples "
                             "to train; the data holds one class only")
        if self.method.startswith("gpc"):
            self.scaler_ = OriginScaler(per_feature=self.representation == "gestalt").fit(X)
            if self.method.endswith("_robust") and not ({"theta1", "theta2"} <= set(self.params)):
                th1, th2 = fit_log_mean(self.scaler_.transform(X), y)
                self.params = dict(self.params, theta1=th1, theta2=th2)
        self.estimator_ = make_estimator(self.method, self.params, self.random_state, self.lml)
        self.estimator_.fit(self._prep(X), y)
        self.fitted_params_ = (gpc_hyperparameters(self.estimator_) if self.method.startswith("gpc")
                               else dict(self.params))
        return self

    def update(self, X: np.ndarray, y: np.ndarray) -> TraversabilityClassifier:
        """Add labelled patches to a trained classifier.

        A GPC updates its posterior in place (:meth:`terragp.gp.GPClassifier.update`: the
        hyperparameters, log mean, input scaling and inducing inputs unchanged, Newton started
        from the previous mode); an SVM or the heuristic has no incremental form and is refitted
        on the union of its training data and ``X``, which only a GPC remembers, so those raise.

        Returns
        -------
        self
        """
        if self.estimator_ is None:
            raise InputError(f"the {self.method} classifier is not trained; call fit first")
        if not self.method.startswith("gpc"):
            raise InputError(f"{self.method} has no incremental update; refit it on the union "
                             "of its training patches and the new ones")
        X = np.asarray(X, dtype=float)
        y = np.asarray(y).astype(np.int64).ravel()
        if X.shape[0] != y.size:
            raise InputError(f"{X.shape[0]} patches but {y.size} labels")
        if y.size:
            self.estimator_.update(self._prep(X), y)  # type: ignore[attr-defined]
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Probability of untraversable, (N,)."""
        if self.estimator_ is None:
            raise InputError(f"the {self.method} classifier is not trained; call fit first")
        return np.asarray(self.estimator_.predict_proba(self._prep(X)))[:, 1]
