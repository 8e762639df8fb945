"""Hyperparameter selection of the traversability methods, shared by every training path.

Seed 000 (Berczi et al. 2015, Sec. V) chooses hyperparameters by **grid search on validation
ROC AUC**; the Laplace **LML optimisation** is the faster alternative, with a guard against the
length-scale collapse seen when all four hyperparameters of the log-mean GPC follow the marginal
likelihood alone: ``theta4`` (the squared length scale, on origin-scaled inputs) is bounded below
by ``lml_theta4_floor`` x the median squared distance between training inputs.

The same functions serve the 10-fold protocol
(:func:`terragp.evaluation.traversability_protocol.cross_validate`) and every training path
(:func:`terragp.terrain.training.fit_traversability`: ``terragp traversability train --patches``
and ``train --bag``):

* :func:`select_hyperparameters`: one call, ``"grid"`` or ``"lml"`` (always guarded), on a
  stratified split of one labelled set;
* :func:`select_grid`, :func:`select_lml`: the two selections on given index sets; the grid
  search's points are independent tasks (:func:`score_grid_points`, chosen among by
  :func:`choose_grid_point`) that run here or on a Dask cluster (``scheduler=``,
  :mod:`terragp._scheduler`) with the same result;
* :func:`hyperparameter_grid`, :func:`stratified_subsample`, :func:`median_sq_dist`,
  :func:`roc_auc_or_nan`, their building blocks (BLAS threads are capped by
  :func:`terragp._threads.limit_blas_threads`).

Settings come from a :class:`SelectionConfig`, or any object with its attributes
(:class:`~terragp.evaluation.traversability_protocol.ExperimentConfig` has them all).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.metrics import roc_auc_score

from terragp._rng import RNGLike, as_generator
from terragp._scheduler import task_runner
from terragp.errors import InputError
from terragp.terrain.classifiers import (
    REPRESENTATION,
    HeuristicGestalt,
    OriginScaler,
    TraversabilityClassifier,
    check_method,
)

__all__ = [
    "DEFAULT_GPC_GRID",
    "DEFAULT_HEURISTIC_QUANTILES",
    "DEFAULT_SVM_GRID",
    "SELECTIONS",
    "SelectionConfig",
    "check_selection",
    "choose_grid_point",
    "grid_chunks",
    "hyperparameter_grid",
    "median_sq_dist",
    "roc_auc_or_nan",
    "select_grid",
    "select_hyperparameters",
    "select_lml",
    "score_grid_points",
    "stratified_subsample",
]

#: GPC grid (``theta1..theta4`` on origin-scaled inputs, median ||x||^2 = 1): 81 points.
DEFAULT_GPC_GRID: dict[str, list[float]] = {
    "theta1": [0.3, 1.0, 3.0], "theta2": [0.01, 0.03, 0.1], "theta3": [3.0, 30.0, 300.0],
    "theta4": [0.3, 1.0, 3.0]}
#: SVM grid: ``C`` and ``gamma_factor`` (gamma = factor / n_features on standardised inputs).
DEFAULT_SVM_GRID: dict[str, list[float]] = {"C": [1.0, 10.0, 100.0],
                                            "gamma_factor": [0.3, 1.0, 3.0]}
#: Heuristic thresholds: these quantiles of each GESTALT statistic (7^3 triples).
DEFAULT_HEURISTIC_QUANTILES: tuple[float, ...] = (0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.99)
#: Names accepted by :func:`select_hyperparameters`.
SELECTIONS = ("grid", "lml")


@dataclass(frozen=True)
class SelectionConfig:
    """Settings of the hyperparameter selection.

    Attributes
    ----------
    gpc_grid : dict
        Values of ``theta1..theta4`` (on origin-scaled inputs, median ||x||^2 = 1).
    svm_grid : dict
        ``C`` and ``gamma_factor`` (gamma = factor / n_features on standardised inputs).
    heuristic_quantiles : tuple of float
        Candidate thresholds: these quantiles of each GESTALT statistic of the training inputs.
    lml_maxiter : int
        L-BFGS-B iterations of the LML optimisation.
    lml_theta4_floor : float
        Guard: ``theta4 >= lml_theta4_floor * median squared distance`` between training inputs.
    """

    gpc_grid: dict = field(default_factory=lambda: {k: list(v)
                                                    for k, v in DEFAULT_GPC_GRID.items()})
    svm_grid: dict = field(default_factory=lambda: {k: list(v)
                                                    for k, v in DEFAULT_SVM_GRID.items()})
    heuristic_quantiles: tuple[float, ...] = DEFAULT_HEURISTIC_QUANTILES
    lml_maxiter: int = 20
    lml_theta4_floor: float = 0.25


def stratified_subsample(idx: np.ndarray, y: np.ndarray, n: int | None,
                         random_state: RNGLike = None) -> np.ndarray:
    """At most about ``n`` of the indices ``idx``, keeping the class proportions of ``y[idx]``.

    Parameters
    ----------
    idx : ndarray of int
        Candidate indices into ``y``.
    y : ndarray of {0, 1}
        Labels of the whole set.
    n : int or None
        Target size; ``None`` or ``n >= idx.size`` returns ``idx`` unchanged.
    random_state : numpy.random.Generator, int or None
        Draws the members (a Generator is used, and advanced, as given).

    Returns
    -------
    ndarray of int
        Sorted indices; each class keeps at least one member.
    """
    if n is None or idx.size <= n:
        return idx
    rng = as_generator(random_state)
    out = []
    for c in (0, 1):
        ic = idx[y[idx] == c]
        k = max(1, round(n * ic.size / idx.size))
        out.append(rng.choice(ic, size=min(k, ic.size), replace=False))
    return np.sort(np.concatenate(out))


def roc_auc_or_nan(y: np.ndarray, p: np.ndarray) -> float:
    """ROC AUC of scores ``p`` for labels ``y``; NaN when ``y`` holds one class only.

    The validation score of every selection here and of the protocol's LML comparison.
    """
    return float(roc_auc_score(y, p)) if np.unique(y).size == 2 else float("nan")


def hyperparameter_grid(method: str, cfg: Any, X: np.ndarray) -> list[dict]:
    """The grid points of ``method``.

    Parameters
    ----------
    method : str
        One of :data:`terragp.terrain.classifiers.METHODS`.
    cfg : SelectionConfig or ExperimentConfig
    X : ndarray (N, D)
        Training inputs (the SVM's gamma scales with D; the heuristic's thresholds are
        quantiles of X).

    Returns
    -------
    list of dict
        GPC: ``theta1..theta4``; SVM: ``C``, ``gamma``; heuristic: ``slope_max_deg``,
        ``roughness_max_m``, ``step_max_m``.
    """
    check_method(method)
    if method.endswith("_robust"):  # theta1, theta2: the fitted log mean (classifiers.py)
        g = cfg.gpc_grid
        return [{"theta3": t3, "theta4": t4}
                for t3, t4 in itertools.product(g["theta3"], g["theta4"])]
    if method.startswith("gpc"):
        g = cfg.gpc_grid
        return [dict(zip(("theta1", "theta2", "theta3", "theta4"), v, strict=True))
                for v in itertools.product(g["theta1"], g["theta2"], g["theta3"], g["theta4"])]
    if method.startswith("svm"):
        d = X.shape[1]
        return [{"C": c, "gamma": gf / d}
                for c, gf in itertools.product(cfg.svm_grid["C"], cfg.svm_grid["gamma_factor"])]
    q = np.quantile(X, cfg.heuristic_quantiles, axis=0)  # (Q, 3)
    return [{"slope_max_deg": float(a), "roughness_max_m": float(b), "step_max_m": float(c)}
            for a, b, c in itertools.product(q[:, 0], q[:, 1], q[:, 2])]


def select_grid(method: str, X: np.ndarray, y: np.ndarray, sel: np.ndarray, val: np.ndarray,
                cfg: Any, random_state: int = 0, scheduler: Any = None) -> tuple[dict, float]:
    """The grid point with the best validation ROC AUC (seed 000, Sec. V).

    Parameters
    ----------
    method : str
    X : ndarray (N, D)
    y : ndarray (N,) of {0, 1}
    sel : ndarray of int
        Indices each grid point is fitted on.
    val : ndarray of int
        Indices each fit is scored on.
    cfg : SelectionConfig or ExperimentConfig
    random_state : int
        The GPC fits' ``random_state``.
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the grid points' fits run (:mod:`terragp._scheduler`: ``None`` here, one after
        the other; ``"local"``, ``"tcp://HOST:PORT"`` or a client: one Dask task per grid
        point). The choice is the same wherever they run.

    Returns
    -------
    params : dict
    val_auc : float
        Its validation ROC AUC.

    Notes
    -----
    The ``*_robust`` methods are chosen by validation **log loss** of the label probability
    ``eps / 2 + (1 - eps) p`` (:meth:`terragp.gp.RobustLogistic.label_proba`, a proper score for
    the noisy labels) instead: ROC AUC ranks and cannot see calibration, and the kernel's
    amplitude ``theta3 x.x'`` sets how far rough patches' probabilities stay from 0 and 1 (a
    large ``theta3`` keeps their latent variance large, so ``p`` stays near 0.5 whatever the
    latent mean; issue 10).
    """
    grid = hyperparameter_grid(method, cfg, X[sel])
    with task_runner(scheduler, blas_threads=None if scheduler is None else 1) as run:
        chunks = grid_chunks(method, grid, run.chunk_size(len(grid)))
        res = run.map(score_grid_points, [(method, c, sel, val, random_state) for c in chunks],
                      shared={"X": X, "y": y},
                      desc=None if method == "heuristic_gestalt" else f"{method} grid points",
                      unit="fit")
    return choose_grid_point(method, grid, [s for scores, _ in res for s in scores])


def grid_chunks(method: str, grid: list[dict], size: int = 1) -> list[list[dict]]:
    """The grid cut into tasks of ``size`` consecutive grid points (fits) each, or the
    heuristic's whole grid in one task (its points only threshold the validation patches).
    How the grid is cut changes nothing in the choice (:func:`choose_grid_point`)."""
    if method == "heuristic_gestalt":
        return [grid]
    size = max(1, int(size))
    return [grid[i:i + size] for i in range(0, len(grid), size)]


def score_grid_points(method: str, points: list[dict], sel: np.ndarray, val: np.ndarray,
                      random_state: int, *, X: np.ndarray,
                      y: np.ndarray) -> tuple[list[tuple[float, float]], float]:
    """Validation scores of some grid points: the task of :func:`select_grid`.

    Each point is fitted on ``X[sel]`` (the GPC with ``random_state``) and scored on ``X[val]``;
    nothing depends on which points share the call or in which order calls run.

    Parameters
    ----------
    method : str
    points : list of dict
        Grid points (from :func:`hyperparameter_grid`).
    sel, val : ndarray of int
        Fitting and validation indices.
    random_state : int
    X : ndarray (N, D)
    y : ndarray (N,) of {0, 1}

    Returns
    -------
    scores : list of (float, float)
        Per point: ``(roc_auc, accuracy)`` for the heuristic, ``(log_loss, roc_auc)`` for the
        ``*_robust`` methods (see :func:`select_grid`), ``(roc_auc, nan)`` otherwise.
    seconds : float
        Wall-clock time of the call.
    """
    t0 = time.perf_counter()
    out = []
    for params in points:
        if method == "heuristic_gestalt":
            p = HeuristicGestalt(**params).predict_proba(X[val])[:, 1]
            out.append((roc_auc_or_nan(y[val], p), float(np.mean((p > 0.5) == y[val]))))
        elif method.startswith("svm"):
            from sklearn.pipeline import make_pipeline
            from sklearn.preprocessing import StandardScaler
            from sklearn.svm import SVC

            # AUC needs only a ranking: the decision function ranks as the calibrated sigmoid does
            svc = make_pipeline(StandardScaler(), SVC(C=params["C"], gamma=params["gamma"]))
            svc.fit(X[sel], y[sel])
            out.append((roc_auc_or_nan(y[val], svc.decision_function(X[val])), float("nan")))
        else:
            clf = TraversabilityClassifier(method, params, random_state=random_state).fit(
                X[sel], y[sel])
            p = clf.predict_proba(X[val])
            if method.endswith("_robust"):
                eps = float(clf.fitted_params_.get("epsilon", 0.0))
                q = np.clip(0.5 * eps + (1.0 - eps) * p, 1e-12, 1.0 - 1e-12)
                yv = y[val]
                loss = -float(np.mean(yv * np.log(q) + (1 - yv) * np.log1p(-q)))
                out.append((loss, roc_auc_or_nan(yv, p)))
            else:
                out.append((roc_auc_or_nan(y[val], p), float("nan")))
    return out, time.perf_counter() - t0


def choose_grid_point(method: str, grid: list[dict],
                      scores: list[tuple[float, float]]) -> tuple[dict, float]:
    """The winner of :func:`select_grid` among ``grid`` scored by :func:`score_grid_points`.

    The best validation ROC AUC, the first in grid order on ties (NaN never wins); the
    heuristic breaks ties (within 1e-12) by accuracy; the ``*_robust`` methods take the least
    log loss. Returns the winner and its validation ROC AUC.
    """
    if len(scores) != len(grid):
        raise ValueError(f"{len(scores)} scores for {len(grid)} grid points")
    best = grid[0]
    if method.endswith("_robust"):
        best_loss, best_auc = np.inf, float("nan")
        for params, (loss, auc) in zip(grid, scores, strict=True):
            if loss < best_loss:
                best, best_loss, best_auc = params, loss, auc
        return best, best_auc
    best_auc, best_acc = -np.inf, -np.inf
    for params, (auc, acc) in zip(grid, scores, strict=True):
        if method == "heuristic_gestalt":
            if auc > best_auc + 1e-12 or (abs(auc - best_auc) <= 1e-12 and acc > best_acc):
                best, best_auc, best_acc = params, auc, acc
        elif auc > best_auc:
            best, best_auc = params, auc
    return best, best_auc


def median_sq_dist(Xs: np.ndarray, random_state: RNGLike = None, n: int = 400) -> float:
    """Median squared Euclidean distance between pairs of (at most ``n`` sampled) rows of Xs.

    ``random_state`` (Generator, int or None) draws the sampled rows.
    """
    i = as_generator(random_state).choice(Xs.shape[0], size=min(n, Xs.shape[0]), replace=False)
    A = Xs[i]
    d2 = np.sum((A[:, None, :] - A[None, :, :]) ** 2, axis=-1)
    return float(np.median(d2[np.triu_indices(len(i), 1)]))


def select_lml(method: str, X: np.ndarray, y: np.ndarray, sel: np.ndarray, cfg: Any,
               random_state: int = 0, guard: bool = True) -> dict:
    """Maximise the Laplace LML over ``theta1..theta4`` from the grid's centre (GPC only).

    Parameters
    ----------
    method : {"gpc_height", "gpc_gestalt"}
    X, y : ndarray
    sel : ndarray of int
        Indices the optimisation is fitted on.
    cfg : SelectionConfig or ExperimentConfig
        ``gpc_grid`` (start: geometric centre), ``lml_maxiter``, ``lml_theta4_floor``.
    random_state : int
        Seeds the pairs of the median distance and the fit.
    guard : bool
        Bound ``theta4`` below by ``lml_theta4_floor`` x the median squared distance between
        the (origin-scaled) training inputs. Every training path keeps it on
        (:func:`select_hyperparameters`); ``False`` only serves the protocol's report of what
        the unguarded optimisation does.

    Returns
    -------
    dict
        ``theta1..theta4``, ``lml_s``, ``theta4_floor``, ``median_sq_dist``, ``guard_active``
        (theta4 ended at the bound), ``lml`` (the log marginal likelihood).
    """
    if not method.startswith("gpc"):
        raise InputError(f"LML selection is for the GPC methods, not {method!r}; use the grid")
    g = cfg.gpc_grid
    start = {k: float(np.exp(np.mean(np.log(g[k]))))
             for k in ("theta1", "theta2", "theta3", "theta4")}
    scaler = OriginScaler(per_feature=REPRESENTATION[method] == "gestalt").fit(X[sel])
    d2 = median_sq_dist(scaler.transform(X[sel]), np.random.default_rng(random_state))
    floor = cfg.lml_theta4_floor * d2 if guard else 1e-6
    bounds = {"theta1": (1e-2, 1e2), "theta2": (1e-4, 1e2), "theta3": (1e-3, 1e4),
              "theta4": (floor, 1e4)}
    params = dict(start, theta4=max(start["theta4"], 1.01 * floor), bounds=bounds,
                  maxiter=cfg.lml_maxiter)
    t0 = time.perf_counter()
    clf = TraversabilityClassifier(method, params, lml=True, random_state=random_state).fit(
        X[sel], y[sel])
    out = dict(clf.fitted_params_)
    out["lml_s"] = time.perf_counter() - t0
    out["theta4_floor"] = floor
    out["median_sq_dist"] = d2
    out["guard_active"] = bool(guard and out["theta4"] <= 1.02 * floor)
    from terragp.gp import GPClassifier

    if not isinstance(clf.estimator_, GPClassifier):  # make_estimator builds one for every gpc_*
        raise TypeError(f"{method} was fitted with a {type(clf.estimator_).__name__}, expected a "
                        "terragp.gp.GPClassifier")
    out["lml"] = float(clf.estimator_.log_marginal_likelihood_value_)
    return out


def check_selection(method: str, selection: str) -> str:
    """``selection`` if it is valid for ``method``, else an :class:`~terragp.errors.InputError`.

    Parameters
    ----------
    method : str
    selection : {"grid", "lml"}
        ``"lml"`` is for the GPC methods only.

    Returns
    -------
    str
    """
    check_method(method)
    if selection not in SELECTIONS:
        raise InputError(f"unknown selection {selection!r}; expected 'grid' or 'lml'")
    if selection == "lml" and not method.startswith("gpc"):
        raise InputError(f"selection 'lml' is for the GPC methods, not {method!r}; use "
                         "selection 'grid'")
    return selection


def select_hyperparameters(method: str, X: np.ndarray, y: np.ndarray, *,
                           selection: str = "grid", random_state: int = 0, n_select: int = 400,
                           cfg: Any = None, scheduler: Any = None) -> tuple[dict, dict]:
    """Hyperparameters of ``method`` for one labelled set, as every training path chooses them.

    ``"grid"``: the first split of ``min(10, smallest class)`` stratified folds validates, a
    stratified subsample of ``n_select`` of the rest fits each grid point, the best validation
    ROC AUC wins (:func:`select_grid`). ``"lml"`` (GPC only): the Laplace-LML optimisation on a
    stratified subsample of ``n_select`` patches, **always with the length-scale guard**
    (:func:`select_lml` with ``guard=True``).

    Parameters
    ----------
    method : str
    X : ndarray (N, D)
    y : ndarray (N,) of {0, 1}
    selection : {"grid", "lml"}
    random_state : int
        Seeds the split, the subsample and the fits.
    n_select : int
        Patches per grid-point fit (or for the LML optimisation); at least 20.
    cfg : SelectionConfig or ExperimentConfig, optional
        Defaults to ``SelectionConfig()``.
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the grid search's fits run (:func:`select_grid`; the same choice wherever).

    Returns
    -------
    params : dict
        Hyperparameters for :class:`~terragp.terrain.classifiers.TraversabilityClassifier`.
    info : dict
        ``selection`` (a sentence), ``n_select`` and, for the grid, ``validation_roc_auc``,
        ``n_validation``; for LML ``theta4_floor``, ``median_sq_dist``, ``guard_active``, ``lml``.

    Raises
    ------
    InputError
        Unknown selection, ``"lml"`` for a non-GPC method, too few patches of a class, or
        ``n_select < 20``.
    """
    from sklearn.model_selection import StratifiedKFold

    check_selection(method, selection)
    cfg = cfg if cfg is not None else SelectionConfig()
    if int(n_select) < 20:
        raise InputError(f"n_select={n_select} is too small to score a grid point; use >= 20")
    y = np.asarray(y).astype(np.int64)
    n_pos, n_neg = int(np.sum(y == 1)), int(np.sum(y == 0))
    if selection == "lml":
        sel = stratified_subsample(np.arange(y.size), y, int(n_select), as_generator(random_state))
        out = select_lml(method, X, y, sel, cfg, random_state, guard=True)
        params = {k: float(out[k]) for k in ("theta1", "theta2", "theta3", "theta4")}
        return params, {"selection": "Laplace LML (L-BFGS-B), theta4 guarded",
                        "theta4_floor": float(out["theta4_floor"]),
                        "median_sq_dist": float(out["median_sq_dist"]),
                        "guard_active": bool(out["guard_active"]), "lml": float(out["lml"]),
                        "n_select": int(sel.size)}
    if min(n_pos, n_neg) < 2:
        raise InputError(
            f"the grid search needs at least 2 patches of each class; the data hold {n_pos} "
            f"untraversable and {n_neg} traversable (demonstrate more button presses, or give "
            "fixed hyperparameters)")
    skf = StratifiedKFold(n_splits=int(min(10, n_pos, n_neg)), shuffle=True,
                          random_state=random_state)
    tr, val = next(iter(skf.split(np.zeros(y.size), y)))
    sel = stratified_subsample(tr, y, int(n_select), as_generator(random_state))
    params, val_auc = select_grid(method, X, y, sel, val, cfg, random_state, scheduler)
    how = ("grid search on validation log loss of the label probability"
           if method.endswith("_robust") else "grid search on validation ROC AUC")
    return dict(params), {"selection": how,
                          "validation_roc_auc": float(val_auc), "n_select": int(sel.size),
                          "n_validation": int(val.size)}
