"""Terrain classification from vibration features: the multi-class Laplace GPC of the core with
the 2-step Bayes filter (seed 001, Sec. 4.2), and the k-NN alternative of Sec. 5.2.

Both classifiers share one shell: features are log-magnitudes, standardised on the training set;
cross validation on the training data (folds by group, e.g. by run, when groups are given) gives
the calibration and the observation model the Bayes filter of eq. (13) needs (issue 9); the
final model is fitted on all data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np

from terragp._rng import RNGLike, as_generator
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.filters import bayes
from terragp.gp import bounded_lbfgs

__all__ = [
    "GPTerrainClassifier",
    "KNNTerrainClassifier",
    "TerrainClassifier",
    "confusion_counts",
]


def confusion_counts(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """``M[i, j]`` = number of samples of true class ``i`` predicted as ``j`` (class indices)."""
    M = np.zeros((n_classes, n_classes))
    np.add.at(M, (np.asarray(y_true, dtype=int), np.asarray(y_pred, dtype=int)), 1.0)
    return M


def _log_features(F: np.ndarray) -> np.ndarray:
    return np.log(np.asarray(F, dtype=float) + 1e-3)


class TerrainClassifier:
    """Shared shell: preprocessing, class bookkeeping, calibration, the Bayes filter.

    Fitting (``fit``): the run-grouped ``cv_folds``-fold cross validation classifies every
    training window once by a model that did not see its run. Those held-out outputs give

    1. the temperature of :func:`terragp.filters.bayes.calibrate` (log loss minimised,
       :func:`~terragp.filters.bayes.fit_temperature`; with ``class_bias`` also class biases,
       :func:`~terragp.filters.bayes.fit_temperature_bias`): :meth:`predict_proba` returns
       these *calibrated* probabilities (with temperature only, the argmax of the raw model).
       Temperature scaling is chosen because it has one parameter (the held-out outputs come
       from a few runs: they are few independent samples) and keeps the raw decision;
    2. the observation model of eq. (13): by default (``observation="scaled"``) the scaled
       likelihood ``q(x | z) / p(x)`` with ``p(x)`` (``prior_``) the class shares of the very
       windows the calibration was fitted on, the outputs first mixed with ``prior_`` by a
       Dirichlet pseudo-count ``pseudo_count`` per class; ``observation="confusion"`` uses the
       soft held-out confusion (:func:`~terragp.filters.bayes.soft_confusion`) and its row
       shares instead (see :mod:`terragp.filters.bayes` for the derivation of both);
    3. the safeguard: the filter strength. Candidate stay probabilities (the learned one and two
       weaker ones: change probability x4 and x16) and "no filter" are run over each training
       run's held-out outputs in time order; the strongest balanced accuracy wins among those
       with a balanced accuracy no lower than the raw argmax and no class recall more than
       ``max_recall_drop`` below its raw value. "No filter" always qualifies.

    The stay probability is learned from the training runs' terrain durations
    (:func:`~terragp.filters.bayes.stay_probability`) unless ``p_stay`` is given.

    What is guaranteed: on the training cross-validation outputs, by construction, the filter
    :meth:`filter_sequence` applies does not lower the balanced accuracy and lowers no class's
    recall by more than ``max_recall_drop`` (the raw decision is a candidate). On new data this
    is an estimate from the training runs, not a certainty: no filter that changes any decision
    can promise it for every possible data set. What the filter itself guarantees is weaker
    and exact: with the consistent prior the observation factor has prior-weighted mean 1 for
    every output (no class drifts up or down on uninformative outputs), and no factor is zero
    (the pseudo-count), so a belief can always come back.

    Parameters
    ----------
    n_max : int
        At most this many training windows (a random subsample, stratified by class).
    cv_folds : int
        Folds of the held-out cross validation (by group when groups are given; a class with
        fewer groups than folds has its windows cut into contiguous blocks instead). 0 disables
        it: no calibration (temperature 1), the filter then trusts the classifier and always
        runs with the learned (or given) stay probability.
    p_stay : float or None
        Stay probability of the transition tensor (:func:`terragp.filters.bayes.
        transition_tensor`); ``None`` (default) learns it from the terrain durations.
    pseudo_count : float
        Dirichlet pseudo-count (per class of the scaled likelihood, per cell of the soft
        confusion).
    safeguard : bool
        Choose the filter strength (or no filter) on the cross-validation outputs, see above;
        ``False`` always filters with the stay probability.
    max_recall_drop : float
        The per-class recall loss the safeguard tolerates.
    observation : {"scaled", "confusion"}
        The observation model of eq. (13), see above.
    class_bias : bool
        Calibrate with class biases as well as the temperature.
    random_state : numpy Generator, int or None

    Attributes
    ----------
    temperature_, bias_ : float, ndarray (C,)
        The calibration (1 and zeros without cross validation).
    prior_ : ndarray (C,)
        ``p(x)`` of the scaled likelihood: class shares of the calibration windows.
    p_stay_ : float
        The stay probability in use (learned, given, or the safeguard's weaker choice).
    filter_enabled_ : bool
        False when the safeguard chose "no filter": beliefs are then the outputs.
    filter_info_ : dict
        The learned stay probability and the safeguard's held-out scores per candidate.
    confusion_ : ndarray (C, C) or None
        Hard held-out counts (true class rows, argmax columns), a diagnostic.
    obs_confusion_ : ndarray (C, C) or None
        The filter's soft confusion (``observation="confusion"`` only).
    cv_proba_, cv_ok_ : ndarray
        The held-out outputs and which rows hold one (diagnostics, not saved).
    """

    def __init__(self, n_max: int = 1500, cv_folds: int = 3, p_stay: float | None = None,
                 pseudo_count: float = 1.0, safeguard: bool = True,
                 max_recall_drop: float = 0.1, observation: str = "scaled",
                 class_bias: bool = False, random_state: RNGLike = 0) -> None:
        if observation not in ("scaled", "confusion"):
            raise InputError(f"observation must be 'scaled' or 'confusion', got {observation!r}")
        self.observation = observation
        self.class_bias = bool(class_bias)
        self.n_max = int(n_max)
        self.cv_folds = int(cv_folds)
        self.p_stay = None if p_stay is None else float(p_stay)
        self.pseudo_count = float(pseudo_count)
        self.safeguard = bool(safeguard)
        self.max_recall_drop = float(max_recall_drop)
        self.random_state = random_state

    # -- to implement in subclasses -------------------------------------------------------
    def _fit_model(self, X: np.ndarray, y: np.ndarray, gen: np.random.Generator, final: bool):
        raise NotImplementedError

    def _proba(self, model, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -------------------------------------------------------------------------------------
    def fit(self, features: np.ndarray, labels: Sequence[str] | np.ndarray,
            groups: np.ndarray | None = None) -> Self:
        """Fit on vibration features (N, D) with terrain names (N,); ``groups`` (N,) keeps
        correlated windows (one run) together in the cross-validation folds, each group's
        windows in time order (``None``: all windows one sequence in the order given)."""
        if self.p_stay is not None and not 0.0 < self.p_stay < 1.0:
            raise InputError(f"p_stay must be in (0, 1) or None, got {self.p_stay}")
        if not self.pseudo_count > 0:
            raise InputError(f"pseudo_count must be positive, got {self.pseudo_count}")
        with limit_blas_threads(1):
            return self._fit(features, labels, groups)

    def _fit(self, features, labels, groups) -> Self:
        F = np.asarray(features, dtype=float)
        lab = np.asarray(labels).astype(str)
        if F.ndim != 2 or F.shape[0] != lab.size or F.shape[1] < 1:
            raise InputError(f"features must be (N, D) with N labels; got {F.shape} and "
                             f"{lab.shape}")
        if not np.all(np.isfinite(F)):
            raise InputError("vibration features contain NaN or inf")
        if groups is not None and np.asarray(groups).shape != lab.shape:
            raise InputError(f"groups must be (N,) with N = {lab.size}, got "
                             f"{np.asarray(groups).shape}")
        self.classes_ = np.unique(lab)
        if self.classes_.size < 2:
            raise InputError(f"need training windows of at least 2 terrains, got "
                             f"{list(self.classes_)}")
        gen = as_generator(self.random_state)
        self.__dict__.pop("kernel_fitted_", None)  # a refit learns its hyperparameters anew
        y = np.searchsorted(self.classes_, lab)
        learned = bayes.stay_probability(y, groups)  # durations of all given windows
        self.p_stay_ = learned if self.p_stay is None else self.p_stay
        idx = self._subsample(y, gen)
        F, y = F[idx], y[idx]
        g = None if groups is None else np.asarray(groups)[idx]
        X = _log_features(F)
        self.mu_, sd = X.mean(axis=0), X.std(axis=0)
        self.sd_ = np.where(sd > 1e-9, sd, 1.0)
        X = (X - self.mu_) / self.sd_
        C = self.classes_.size
        self.confusion_ = None  # hard held-out counts, a diagnostic
        self.obs_confusion_: np.ndarray | None = None  # the filter's (observation="confusion")
        self.temperature_ = 1.0
        self.bias_ = np.zeros(C)
        self.smoothing_ = 0.0
        self.filter_enabled_ = True
        self.filter_info_: dict = {"p_stay_learned": learned}
        self.prior_ = np.bincount(y, minlength=C) / y.size
        if self.cv_folds >= 2:
            Pcv, ok = self._cross_validate(X, y, g, gen)
            self.cv_proba_, self.cv_ok_ = Pcv, ok  # diagnostics; not part of the saved state
            if ok.sum() > 0 and np.unique(y[ok]).size >= 2:
                yk = y[ok]
                self.confusion_ = confusion_counts(yk, np.argmax(Pcv[ok], axis=1), C)
                if self.class_bias:
                    self.temperature_, self.bias_ = bayes.fit_temperature_bias(Pcv[ok], yk)
                else:
                    self.temperature_ = bayes.fit_temperature(Pcv[ok], yk)
                Q = bayes.calibrate(Pcv[ok], self.temperature_, self.bias_)
                # the prior the calibrated outputs were fitted under (the scaled likelihood's)
                self.prior_ = np.bincount(yk, minlength=C) / yk.size
                if self.observation == "confusion":
                    self.obs_confusion_ = bayes.soft_confusion(Q, yk, C, self.pseudo_count)
                else:  # Dirichlet pseudo-count per class, in probability space
                    self.smoothing_ = C * self.pseudo_count / (yk.size + C * self.pseudo_count)
                if self.safeguard:
                    self._choose_filter(self._smooth(Q), yk, None if g is None else g[ok])
        self.model_ = self._fit_model(X, y, gen, final=True)
        self.transition_ = bayes.transition_tensor(C, self.p_stay_)
        return self

    def _smooth(self, Q: np.ndarray) -> np.ndarray:
        """The filter's input: ``(1 - s) q + s prior`` (``s = smoothing_``), so that the scaled
        likelihood ``q / prior`` is never below ``s``."""
        if self.smoothing_ == 0.0:
            return Q
        return (1.0 - self.smoothing_) * np.asarray(Q, dtype=float) + self.smoothing_ * self.prior_

    def _cross_validate(self, X, y, g, gen) -> tuple[np.ndarray, np.ndarray]:
        """Held-out probabilities (N, C) and which rows hold one (a window whose class is
        missing from its fold's training part has none: its output says nothing about it)."""
        from terragp._progress import progress

        C = self.classes_.size
        folds = self._folds(y, g, gen)
        Pcv = np.zeros((y.size, C))
        ok = np.zeros(y.size, dtype=bool)
        for f in progress(range(self.cv_folds), "confusion cross-validation"):
            te = np.flatnonzero(folds == f)
            tr = np.flatnonzero(folds != f)
            seen = np.unique(y[tr])
            if te.size == 0 or seen.size < 2:
                continue
            m = self._fit_model(X[tr], y[tr], gen, final=False)
            P = np.clip(np.asarray(self._proba(m, X[te]), dtype=float), 0.0, None)
            Pcv[te] = P / P.sum(axis=1, keepdims=True)
            ok[te] = np.isin(y[te], seen)
        return Pcv, ok

    def _choose_filter(self, Q: np.ndarray, y: np.ndarray, g: np.ndarray | None) -> None:
        """The safeguard (class docstring, :func:`terragp.filters.bayes.
        select_stay_probability`): filter strength by held-out balanced accuracy."""
        q = 1.0 - self.p_stay_
        cands = [self.p_stay_] if self.p_stay is not None else sorted(
            {self.p_stay_, max(0.5, 1.0 - 4.0 * q), max(0.5, 1.0 - 16.0 * q)}, reverse=True)
        best, info = bayes.select_stay_probability(
            Q, y, g, cands, self.obs_confusion_,
            None if self.obs_confusion_ is not None else self.prior_,
            max_recall_drop=self.max_recall_drop)
        self.filter_info_.update(info, chosen=best)
        self.filter_enabled_ = best is not None
        if best is not None:
            self.p_stay_ = best

    def _subsample(self, y: np.ndarray, gen: np.random.Generator) -> np.ndarray:
        if y.size <= self.n_max:
            return np.arange(y.size)
        C = int(y.max()) + 1
        per = self.n_max // C
        parts = []
        for c in range(C):
            ic = np.flatnonzero(y == c)
            parts.append(gen.choice(ic, min(per, ic.size), replace=False))
        return np.sort(np.concatenate(parts))

    def _folds(self, y: np.ndarray, g: np.ndarray | None, gen: np.random.Generator) -> np.ndarray:
        """Fold index per sample: groups (or single samples) dealt to folds class by class.

        A class with fewer groups than folds has its windows (in the order given) cut into
        ``cv_folds`` contiguous blocks instead, so that it is held out in every fold it can
        be (fewer windows than folds: some folds lack it; its windows there have no output).
        """
        k = self.cv_folds
        folds = np.empty(y.size, dtype=int)
        for c in np.unique(y):
            ic = np.flatnonzero(y == c)
            keys = np.arange(ic.size) if g is None else g[ic]
            uniq = np.unique(keys)
            if uniq.size < k:
                start = int(gen.integers(k))
                folds[ic] = (start + (np.arange(ic.size) * k) // ic.size) % k
                continue
            order = gen.permutation(uniq.size)
            fold_of = {u: int(i % k) for i, u in enumerate(uniq[order])}
            folds[ic] = [fold_of[kk] for kk in keys]
        return folds

    def transform(self, features: np.ndarray) -> np.ndarray:
        """The classifier's inputs for vibration features (N, D): standardised log magnitudes."""
        F = np.atleast_2d(np.asarray(features, dtype=float))
        if F.shape[1] != self.mu_.size:
            raise InputError(f"expected {self.mu_.size} vibration features per window, got "
                             f"{F.shape[1]}")
        if not np.all(np.isfinite(F)):
            raise InputError("vibration features contain NaN or inf")
        return (_log_features(F) - self.mu_) / self.sd_

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Calibrated class probabilities (N, C) in the order of ``classes_``: the model's
        output with the temperature learned on the cross validation (``temperature_``;
        :func:`terragp.filters.bayes.calibrate`). The argmax is the raw model's."""
        P = np.asarray(self._proba(self.model_, self.transform(features)), dtype=float)
        P = np.maximum(P, 0.0)  # (np.clip's numbers, NaN kept)
        P /= P.sum(axis=1, keepdims=True)
        if self.temperature_ == 1.0 and not self.bias_.any():
            return P
        return bayes.calibrate(P, self.temperature_, self.bias_)

    def predict(self, features: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(features), axis=1)]

    def index_of(self, terrain: str) -> int:
        """Index of a terrain name in ``classes_``; a clear error for an unknown name."""
        hit = np.flatnonzero(self.classes_ == terrain)
        if hit.size == 0:
            raise InputError(f"unknown terrain {terrain!r}; the classifier knows "
                             f"{list(self.classes_)}")
        return int(hit[0])

    def filter_step(self, state: bayes.BeliefState, proba: np.ndarray) -> bayes.BeliefState:
        """One step of the 2-step Bayes filter (eqs. 12-13) with this classifier's soft
        confusion and its consistent prior (without a confusion: the scaled likelihood
        ``q / prior_``). When the safeguard turned the filter off, the belief is ``proba``."""
        if not self.filter_enabled_:
            p = np.clip(np.asarray(proba, dtype=float), 0.0, None)
            return bayes.BeliefState(belief=p / p.sum(), previous=state.belief)
        return bayes.step(state, self._smooth(proba), self.transition_, self.obs_confusion_,
                          None if self.obs_confusion_ is not None else self.prior_)

    def filter_sequence(self, probas: np.ndarray) -> np.ndarray:
        """Beliefs (N, C) over one run's :meth:`predict_proba` outputs (N, C) in time order."""
        P = np.asarray(probas, dtype=float)
        if not self.filter_enabled_:
            if P.ndim != 2 or P.shape[1] != self.classes_.size:
                raise InputError(f"probas must be (N, {self.classes_.size}), got {P.shape}")
            return P / P.sum(axis=1, keepdims=True)
        return bayes.filter_sequence(self._smooth(P), self.transition_, self.obs_confusion_,
                                     None if self.obs_confusion_ is not None else self.prior_)


class GPTerrainClassifier(TerrainClassifier):
    """The multi-class Laplace GP classifier of the core (softmax likelihood, RW2006 Sec. 3.5)
    on standardised log FFT magnitudes, squared-exponential kernel.

    Hyperparameters maximise the approximate log marginal likelihood on a subsample of
    ``n_hyper`` windows; the held-out and final fits reuse them with the optimiser off.

    ``cov_inducing=m`` (issue 12, the fast streaming path) keeps the exact posterior and the
    exact latent mean but projects the test cross-covariances of the predictive covariance on
    ``m`` pivoted-Cholesky inducing inputs (:mod:`terragp.motion.classifier_fast`, precomputed
    once per fitted model) and integrates the softmax by Gauss-Hermite
    (:mod:`terragp.gp.softmax_quadrature`): at N = 1036, m = 400 the latent prediction of a
    window is about 20x cheaper and a whole classification in the pipeline 6-9x, with the
    same decisions on held-out windows (docs/performance.md). ``None`` (default) is the exact
    predictor with ``proba_method``. With two terrains (a binary GPC) it has no effect.
    """

    def __init__(self, n_max: int = 1500, n_hyper: int = 200, maxiter: int = 25,
                 cv_folds: int = 3, p_stay: float | None = None, proba_method: str = "auto",
                 pseudo_count: float = 1.0, safeguard: bool = True,
                 max_recall_drop: float = 0.1, observation: str = "scaled",
                 class_bias: bool = False, random_state: RNGLike = 0,
                 cov_inducing: int | None = None) -> None:
        super().__init__(n_max=n_max, cv_folds=cv_folds, p_stay=p_stay,
                         pseudo_count=pseudo_count, safeguard=safeguard,
                         max_recall_drop=max_recall_drop, observation=observation,
                         class_bias=class_bias, random_state=random_state)
        self.maxiter = int(maxiter)
        self.n_hyper = int(n_hyper)
        self.proba_method = proba_method
        if cov_inducing is not None and int(cov_inducing) < 1:
            raise InputError(f"cov_inducing must be None or at least 1, got {cov_inducing}")
        self.cov_inducing = None if cov_inducing is None else int(cov_inducing)

    def to_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """The fitted classifier as plain arrays and JSON-able metadata (no pickle).

        The core GPC goes through :meth:`terragp.gp.GPClassifier.to_state`.

        Returns
        -------
        arrays : dict of str to ndarray
            ``gp__<key>`` (the multi-class GPC), ``classes`` (terrain names), ``mu``, ``sd``
            (standardisation of the log features), ``prior`` (class shares),
            ``transition`` (the Bayes filter's tensor), ``bias`` (the calibration's class
            biases), when cross-validated ``confusion`` (hard held-out counts, a diagnostic)
            and, with ``observation="confusion"``, ``soft_confusion`` (the filter's table).
        meta : dict
            ``estimator`` (``"GPTerrainClassifier"``), ``gp`` (the GPC metadata), the
            constructor settings (``n_max``, ``n_hyper``, ``maxiter``, ``cv_folds``,
            ``proba_method``, ``pseudo_count``, ``safeguard``, ``max_recall_drop``,
            ``cov_inducing``),
            ``p_stay`` (the stay probability in use, learned or given), ``p_stay_given``
            (whether it was given), ``temperature`` (the calibration), ``filter_enabled``
            (the safeguard's choice), ``observation``, ``class_bias``, ``smoothing`` (the
            filter input's pseudo-count weight), ``kernel`` (readable) and ``features``. A
            state written before issue 9 (none of these, no ``bias``) loads as it was
            written: temperature 1, its hard-count confusion, the filter on with its
            ``p_stay``.

        Raises
        ------
        ValueError
            The classifier is not fitted.
        """
        if not hasattr(self, "model_"):
            raise ValueError("the terrain classifier is not fitted: nothing to save")
        a, m = self.model_.to_state()
        arrays = {f"gp__{k}": v for k, v in a.items()}
        arrays.update({"classes": np.asarray(self.classes_).astype(str),
                       "mu": np.asarray(self.mu_, dtype=float),
                       "sd": np.asarray(self.sd_, dtype=float),
                       "prior": np.asarray(self.prior_, dtype=float),
                       "transition": np.asarray(self.transition_, dtype=float),
                       "bias": np.asarray(self.bias_, dtype=float)})
        if self.confusion_ is not None:
            arrays["confusion"] = np.asarray(self.confusion_, dtype=float)
        if self.obs_confusion_ is not None:
            arrays["soft_confusion"] = np.asarray(self.obs_confusion_, dtype=float)
        meta = {"estimator": "GPTerrainClassifier", "gp": m, "n_max": self.n_max,
                "n_hyper": self.n_hyper, "maxiter": self.maxiter, "cv_folds": self.cv_folds,
                "p_stay": float(self.p_stay_), "p_stay_given": self.p_stay is not None,
                "proba_method": self.proba_method, "pseudo_count": self.pseudo_count,
                "safeguard": self.safeguard, "max_recall_drop": self.max_recall_drop,
                "temperature": float(self.temperature_),
                "filter_enabled": bool(self.filter_enabled_),
                "observation": self.observation, "class_bias": self.class_bias,
                "smoothing": float(self.smoothing_),
                "cov_inducing": self.cov_inducing,
                "kernel": str(self.kernel_fitted_),
                "features": "log(|rfft(a_z)|[:64] + 1e-3), standardised by mu and sd"}
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict) -> GPTerrainClassifier:
        """Rebuild a fitted classifier from :meth:`to_state` output (nothing is executed).

        Raises
        ------
        ValueError
            ``meta`` is not a terrain classifier's state, or a key is missing.
        """
        from terragp.gp import GPClassifier

        kind = meta.get("estimator", "GPTerrainClassifier")
        if kind != "GPTerrainClassifier":
            raise ValueError(f"not a GPTerrainClassifier state (estimator {kind!r})")
        try:
            p_stay = float(meta["p_stay"])
            given = bool(meta.get("p_stay_given", True))
            clf = cls(n_max=int(meta["n_max"]), n_hyper=int(meta["n_hyper"]),
                      maxiter=int(meta["maxiter"]), cv_folds=int(meta["cv_folds"]),
                      p_stay=p_stay if given else None, proba_method=meta["proba_method"],
                      pseudo_count=float(meta.get("pseudo_count", 1.0)),
                      safeguard=bool(meta.get("safeguard", True)),
                      max_recall_drop=float(meta.get("max_recall_drop", 0.1)),
                      observation=meta.get("observation", "confusion"),
                      class_bias=bool(meta.get("class_bias", False)),
                      cov_inducing=meta.get("cov_inducing"))
            clf.p_stay_ = p_stay
            clf.temperature_ = float(meta.get("temperature", 1.0))
            clf.filter_enabled_ = bool(meta.get("filter_enabled", True))
            clf.smoothing_ = float(meta.get("smoothing", 0.0))
            bias = arrays.get("bias")
            clf.bias_ = (np.zeros(np.asarray(arrays["classes"]).size) if bias is None
                         else np.asarray(bias, dtype=float))
            if not (np.isfinite(clf.temperature_) and clf.temperature_ > 0):
                raise ValueError(f"temperature must be positive, got {clf.temperature_}")
            clf.model_ = GPClassifier.from_state(
                {k[4:]: v for k, v in arrays.items() if k.startswith("gp__")}, meta["gp"])
            clf.classes_ = np.asarray(arrays["classes"]).astype(str)
            clf.mu_ = np.asarray(arrays["mu"], dtype=float)
            clf.sd_ = np.asarray(arrays["sd"], dtype=float)
            clf.prior_ = np.asarray(arrays["prior"], dtype=float)
            clf.transition_ = np.asarray(arrays["transition"], dtype=float)
        except KeyError as err:
            raise ValueError(f"incomplete terrain classifier state: missing {err}") from err
        clf.kernel_fitted_ = clf.model_.kernel_
        conf = arrays.get("confusion")
        clf.confusion_ = None if conf is None else np.asarray(conf, dtype=float)
        soft = arrays.get("soft_confusion")
        if "observation" not in meta:  # written before issue 9: its filter used the counts
            clf.obs_confusion_ = clf.confusion_
        else:
            clf.obs_confusion_ = None if soft is None else np.asarray(soft, dtype=float)
        return clf

    def _fit_model(self, X, y, gen, final):
        from terragp.gp import GPClassifier
        from terragp.gp.kernels import ConstantKernel, SquaredExponential

        if not hasattr(self, "kernel_fitted_"):
            sub = np.arange(y.size)
            if sub.size > self.n_hyper:
                sub = np.sort(gen.choice(sub, self.n_hyper, replace=False))
            d = X.shape[1]
            hyper = GPClassifier(kernel=ConstantKernel(4.0) * SquaredExponential(float(np.sqrt(d))),
                                 optimizer=bounded_lbfgs(self.maxiter), random_state=0,
                                 proba_method=self.proba_method)
            hyper.fit(X[sub], y[sub])
            self.kernel_fitted_ = hyper.kernel_
        clf = GPClassifier(kernel=self.kernel_fitted_, optimizer=None, random_state=0,
                           proba_method=self.proba_method)
        return clf.fit(X, y)

    def _proba(self, model, X):
        fast = self._projected(model)
        P = np.asarray(model.predict_proba(X) if fast is None else fast.proba(X))
        # the core orders columns by model.classes_ (class indices here); map to all classes
        out = np.zeros((X.shape[0], self.classes_.size))
        out[:, np.asarray(model.classes_, dtype=int)] = P
        return out


    def _projected(self, model):
        """The fast predictor of ``model`` (``cov_inducing``), compiled once per model."""
        cache = self.__dict__.get("_projected_cache")
        if (cache is not None and cache[0] is model
                and cache[1] == getattr(self, "cov_inducing", None)):
            return cache[2]  # every window after the first
        from terragp.gp.inference import MulticlassPosterior
        from terragp.motion.classifier_fast import compile_latent

        if (getattr(self, "cov_inducing", None) is None
                or not isinstance(getattr(model, "posterior_", None), MulticlassPosterior)):
            return None
        cache = (model, self.cov_inducing, compile_latent(model, self.cov_inducing))
        self._projected_cache = cache
        return cache[2]


class KNNTerrainClassifier(TerrainClassifier):
    """k-nearest neighbours (k = 8, seed 001 Sec. 5.2): class probabilities are vote shares."""

    def __init__(self, k: int = 8, n_max: int = 1500, cv_folds: int = 3,
                 p_stay: float | None = None, pseudo_count: float = 1.0, safeguard: bool = True,
                 max_recall_drop: float = 0.1, observation: str = "scaled",
                 class_bias: bool = False, random_state: RNGLike = 0) -> None:
        super().__init__(n_max=n_max, cv_folds=cv_folds, p_stay=p_stay,
                         pseudo_count=pseudo_count, safeguard=safeguard,
                         max_recall_drop=max_recall_drop, observation=observation,
                         class_bias=class_bias, random_state=random_state)
        self.k = int(k)

    def _fit_model(self, X, y, gen, final):
        from sklearn.neighbors import KNeighborsClassifier

        return KNeighborsClassifier(n_neighbors=min(self.k, y.size)).fit(X, y)

    def _proba(self, model, X):
        P = model.predict_proba(X)  # uniform weights: votes / k
        out = np.zeros((X.shape[0], self.classes_.size))
        out[:, model.classes_.astype(int)] = P
        return out
