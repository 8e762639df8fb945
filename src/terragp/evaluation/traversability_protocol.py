"""Seed 000's protocol: 10-fold cross-validation of the five methods and its summaries.

Protocol (Berczi et al. 2015, Sec. V): ``k = 10`` stratified folds; for fold ``i`` the test fold is
``i``, the validation fold ``i + 1 (mod 10)`` and the other 8 train. Hyperparameters are chosen on
the validation fold by ROC AUC over a grid (as the paper did); for the GPCs the Laplace LML
optimisation is run too, as the faster alternative, with a guard against the length-scale collapse
(``theta4`` bounded below by a fraction of the median squared distance between training inputs,
and the result flagged when the bound is active). The selection functions are those of
:mod:`terragp.terrain.selection`, shared with every training path. Results are averaged over the
10 test folds; curves pool the 10 test folds (every patch is tested once).

Compute budget (2 cores): a GPC fit costs O(n^3), so each grid point is scored by a fit on a
stratified subsample of ``n_select`` training patches. Every final model (every method, the same
data) is trained on all patches of the 8 training folds (or a stratified subsample of at most
``max_train``); a GPC on more than ``n_inducing`` of them is the sparse FITC-Laplace GPC of the
same prior with that many inducing inputs (:func:`terragp.terrain.classifiers.with_inducing`).
The sizes are in the report.

* :class:`ExperimentConfig`, :func:`cross_validate`: the protocol;
* :func:`summarize_folds`, :func:`summarize_lml`, :func:`median_hyperparameters`,
  :func:`patch_set_summary`: what ``metrics.json`` reports of it.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple, TypedDict

import numpy as np
from sklearn.metrics import roc_auc_score
from sklearn.model_selection import StratifiedKFold

from terragp._rng import as_generator
from terragp._scheduler import TaskRunner, task_runner
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.evaluation.classification import classification_summary
from terragp.terrain.classifiers import (
    METHODS,
    REPRESENTATION,
    TraversabilityClassifier,
    check_method,
    with_inducing,
)
from terragp.terrain.patches import PatchSet
from terragp.terrain.selection import (
    SelectionConfig,
    choose_grid_point,
    grid_chunks,
    hyperparameter_grid,
    roc_auc_or_nan,
    score_grid_points,
    select_lml,
    stratified_subsample,
)
from terragp.terrain.uncertainty import normalized_entropy

__all__ = [
    "ExperimentConfig",
    "cross_validate",
    "median_hyperparameters",
    "patch_set_summary",
    "summarize_folds",
    "summarize_lml",
]


@dataclass(frozen=True)
class ExperimentConfig(SelectionConfig):
    """Settings of the cross-validated comparison.

    The hyperparameter-selection settings (``gpc_grid``, ``svm_grid``, ``heuristic_quantiles``,
    ``lml_maxiter``, ``lml_theta4_floor``) are those of
    :class:`terragp.terrain.selection.SelectionConfig`, which this extends.

    Attributes
    ----------
    n_folds : int
    methods : tuple of str
    max_train : int or None
        Stratified subsample of the training folds for every final fit (None: all of them).
    n_inducing : int or None
        A fold's final GPC trained on more patches than this is the sparse FITC-Laplace GPC of
        the same prior with this many inducing inputs (None: always exact).
    n_select : int
        Stratified subsample of the training folds that scores each grid point.
    lml_folds : int
        Folds on which the LML selection is also run (0 to skip).
    map_resolution_m : float
        Cell size of the reproduction's traversability map (m).
    map_patches : {"visit", "all"}
        How the map's patches are cut: each cell from the clouds of its last visit, as the
        training patches are (:func:`terragp.terrain.maps.map_patches_by_visit`, the default),
        or from all clouds at once (``"all"``, :func:`terragp.terrain.maps.map_patches`).
    map_max_train : int or None
        Stratified subsample of the whole patch set for each map model's fit (None: all of
        them; ``max_train`` is the folds').
    map_n_inducing : int or None
        A GPC map model trained on more patches than this is the sparse FITC-Laplace GPC of the
        same prior with this many inducing inputs (``params["n_inducing"]``; None: exact).
    blas_threads : int or None
        BLAS threads during the fits (None: the library default).
    validation_headings : int
        With ``K > 1`` the reproduction cuts every labelled patch at ``K`` headings too (the
        map's rule, 8 there) and the protocol predicts them out of fold, so that the
        recommendation judges a method by the worst heading, as the map shows it. The default
        1 judges it at the labelled heading only: on simulator seeds 0-3 the worst-heading rule
        chose ``gpc_gestalt_robust`` everywhere, which won seed 0 (map ROC AUC 0.987 against
        0.975) but lost seed 1 (0.945 against 0.957) and gained nothing from asking for help on
        seeds 1 and 3 (docs/traversability.md); it also costs about 8 times the patch cutting.
    """

    n_folds: int = 10
    methods: tuple[str, ...] = METHODS
    max_train: int | None = None
    n_inducing: int | None = 1000
    n_select: int = 400
    lml_folds: int = 10
    map_resolution_m: float = 0.5
    map_patches: str = "visit"
    map_max_train: int | None = None
    map_n_inducing: int | None = 1000
    blas_threads: int | None = 1
    validation_headings: int = 1

    def __post_init__(self) -> None:
        for m in self.methods:
            check_method(m)
        if self.map_patches not in ("visit", "all"):
            raise InputError(f"map_patches={self.map_patches!r}; expected 'visit' or 'all'")
        if self.n_folds < 3:
            raise InputError(f"n_folds={self.n_folds} must be >= 3 (train, validate, test)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["methods"] = list(self.methods)
        d["heuristic_quantiles"] = list(self.heuristic_quantiles)
        return d


def cross_validate(ps: PatchSet, cfg: ExperimentConfig | None = None, random_state: int = 0,
                   show_progress: bool = True, scheduler: Any = None) -> dict:
    """Run the 10-fold protocol on a patch set.

    Parameters
    ----------
    ps : PatchSet
        Labelled patches; with the simulator's ground truth (``gt_untraversable``) the folds
        are also scored against it.
    cfg : ExperimentConfig, optional
    random_state : int
        Seeds the folds, the subsamples and the fits (an int: the folds and the fits draw from
        their own generators made from it).
    show_progress : bool
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the fits run (:mod:`terragp._scheduler`): ``None`` (or ``"serial"``) here, one
        after the other; ``"local"`` / ``"local:N"`` a Dask LocalCluster of this machine (2
        worker processes by default); ``"tcp://HOST:PORT"`` a running Dask cluster; or a
        ``dask.distributed.Client``. The tasks are the folds x grid points of every method (on a
        cluster a few consecutive grid points of one fold per task, about 8 tasks per worker
        thread and method, so that each is long next to Dask's round trip), then the folds x
        methods' final fits and the LML selections; each takes its seed from
        ``random_state`` and its subsamples from the plan drawn here first, so the result is
        the serial one, number for number (only the times differ).

    Returns
    -------
    dict
        ``per_method[m]``: per-fold summaries, pooled test ``y``/``p``, chosen hyperparameters,
        times; ``lml[m]``: the LML selection on the first ``lml_folds`` folds; ``folds``.
        ``select_s`` is the summed time of a fold's grid-point fits, wherever they ran.

    Raises
    ------
    InputError
        Fewer patches of a class than folds, or an unknown scheduler (or Dask missing).
    """
    cfg = cfg or ExperimentConfig()
    with limit_blas_threads(cfg.blas_threads), task_runner(scheduler, cfg.blas_threads) as run:
        return _cross_validate(ps, cfg, int(random_state), show_progress, run)


class _MethodResult(TypedDict, total=False):
    """One method's cross-validation record: per-fold summaries and the pooled test fold
    (``p_headings``, (K, N): the same test patches turned to every heading, when the patch
    set has them)."""

    folds: list[dict]
    y: np.ndarray
    p: np.ndarray
    fold_id: np.ndarray
    p_headings: np.ndarray


#: Suffix of a representation's key in the tasks' shared features for its turned patches.
_TURNED = "@headings"


class _Fold(NamedTuple):
    """One fold's index sets, drawn before any fit (so no task's draw depends on another's)."""

    test: np.ndarray
    val: np.ndarray
    fit_idx: np.ndarray
    sel_idx: np.ndarray


def _plan(y: np.ndarray, cfg: ExperimentConfig, seed: int) -> tuple[list[np.ndarray],
                                                                    list[_Fold]]:
    """The stratified folds and, fold by fold, the final fit's and the grid's subsamples."""
    n_pos = int(y.sum())
    if n_pos < cfg.n_folds or (y.size - n_pos) < cfg.n_folds:
        raise InputError(f"{cfg.n_folds} stratified folds need at least {cfg.n_folds} patches of "
                         f"each class; the set holds {n_pos} untraversable and {y.size - n_pos} "
                         "traversable (demonstrate more button presses or lower n_folds)")
    rng = as_generator(seed)
    skf = StratifiedKFold(n_splits=cfg.n_folds, shuffle=True, random_state=seed)
    folds = [te for _, te in skf.split(np.zeros(y.size), y)]
    K = cfg.n_folds
    plan = []
    for i in range(K):
        test, val = folds[i], folds[(i + 1) % K]
        train = np.sort(np.concatenate([folds[j] for j in range(K) if j not in (i, (i + 1) % K)]))
        fit_idx = stratified_subsample(train, y, cfg.max_train, rng)
        sel_idx = stratified_subsample(train, y, cfg.n_select, rng)
        plan.append(_Fold(test, val, fit_idx, sel_idx))
    return folds, plan


def _cross_validate(ps: PatchSet, cfg: ExperimentConfig, seed: int, show_progress: bool,
                    run: TaskRunner) -> dict:
    y = ps.y
    folds, plan = _plan(y, cfg, seed)
    K = cfg.n_folds
    reps = sorted({REPRESENTATION[m] for m in cfg.methods})
    feats = {rep: ps.features(rep) for rep in reps}
    for rep in reps:  # the patches turned to every heading, when the set has them
        turned = ps.features_at_headings(rep)
        if turned is not None:
            feats[f"{rep}{_TURNED}"] = turned
    gt = ps.gt_untraversable
    # 1. the grid search: every method's folds x grid points, one task per grid point
    chosen: dict[tuple[int, str], tuple[dict, float, float]] = {}
    for m in cfg.methods:
        X = feats[REPRESENTATION[m]]
        grids = [hyperparameter_grid(m, cfg, X[f.sel_idx]) for f in plan]
        size = run.chunk_size(sum(len(g) for g in grids))  # 1 here; on a cluster, tasks >> RTT
        tasks, owner = [], []
        for i, f in enumerate(plan):
            for c in grid_chunks(m, grids[i], size):
                tasks.append((m, c, f.sel_idx, f.val, seed))
                owner.append(i)
        res = run.map(score_grid_points, tasks, shared={"X": X, "y": y},
                      desc=f"{m} grid points ({K} folds)" if show_progress else None,
                      unit="fit")
        for i in range(K):
            mine = [r for r, o in zip(res, owner, strict=True) if o == i]
            params, val_auc = choose_grid_point(m, grids[i], [s for sc, _ in mine for s in sc])
            chosen[(i, m)] = (params, val_auc, float(sum(t for _, t in mine)))
    # 2. every fold's final models and, on the first lml_folds folds, the LML selections
    keys = [(i, m) for i in range(K) for m in cfg.methods]
    fits = run.map(_fit_and_test, [(m, with_inducing(m, chosen[(i, m)][0], plan[i].fit_idx.size,
                                                     cfg.n_inducing),
                                    plan[i].fit_idx, plan[i].test, seed)
                                   for i, m in keys], shared={"y": y, **feats},
                   desc="cross-validation (folds x methods)" if show_progress else None,
                   unit="fit")
    lml_keys = [(i, m, guard) for i in range(min(K, cfg.lml_folds)) for m in cfg.methods
                if m.startswith("gpc") for guard in ((True, False) if i == 0 else (True,))]
    lml_rows = run.map(_lml_task, [(m, plan[i], cfg, seed, guard) for i, m, guard in lml_keys],
                       shared={"y": y, **feats},
                       desc="LML selection (folds)" if show_progress and lml_keys else None,
                       unit="fit")
    res_m: dict[str, _MethodResult] = {
        m: {"folds": [], "y": np.zeros(0, int), "p": np.zeros(0), "fold_id": np.zeros(0, int)}
        for m in cfg.methods}
    for (i, m), (p, p_turned, fitted, train_s, predict_s) in zip(keys, fits, strict=True):
        test = plan[i].test
        params, val_auc, select_s = chosen[(i, m)]
        summ = classification_summary(y[test], p)
        summ.update({"fold": i, "params": params, "val_auc_grid": val_auc,
                     "select_s": select_s, "train_s": train_s, "predict_s": predict_s,
                     "n_train": int(plan[i].fit_idx.size), "n_test": int(test.size),
                     "fitted_params": fitted})
        if gt.size and np.all(gt[test] >= 0) and np.unique(gt[test]).size == 2:
            summ["roc_auc_vs_ground_truth"] = float(roc_auc_score(gt[test], p))
        r = res_m[m]
        r["folds"].append(summ)
        r["y"] = np.concatenate([r["y"], y[test]])
        r["p"] = np.concatenate([r["p"], p])
        r["fold_id"] = np.concatenate([r["fold_id"], np.full(test.size, i)])
        if p_turned is not None:
            r["p_headings"] = (p_turned if "p_headings" not in r
                               else np.concatenate([r["p_headings"], p_turned], axis=1))
    lml: dict = {m: [] for m in cfg.methods if m.startswith("gpc")}
    for (i, m, guard), row in zip(lml_keys, lml_rows, strict=True):
        params, val_auc, select_s = chosen[(i, m)]
        va, ta = row.pop("val_auc"), row.pop("test_auc")  # the serial protocol's key order
        row.update({"fold": i, "guard": guard, "val_auc": va, "test_auc": ta,
                    "grid_val_auc": val_auc,
                    "grid_test_auc": res_m[m]["folds"][i]["roc_auc"],
                    "grid_select_s": select_s})
        lml[m].append(row)
    return {"per_method": res_m, "lml": lml, "folds": [f.tolist() for f in folds]}


def _features(m: str, feats: dict) -> np.ndarray:
    return feats[REPRESENTATION[m]]


def _fit_and_test(m: str, params: dict, fit_idx: np.ndarray, test: np.ndarray, seed: int, *,
                  y: np.ndarray, **feats: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray | None, dict, float, float]:
    """Task: one fold's final model of method ``m``; its test probabilities, those of the test
    patches turned to every heading (``(K, n_test)``, NaN where a turned patch is incomplete;
    None without turned patches), fitted parameters and the fit's and the prediction's
    seconds."""
    X = _features(m, feats)
    t0 = time.perf_counter()
    clf = TraversabilityClassifier(m, params, random_state=seed).fit(X[fit_idx], y[fit_idx])
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = clf.predict_proba(X[test])
    predict_s = time.perf_counter() - t0
    turned = feats.get(f"{REPRESENTATION[m]}{_TURNED}")
    p_turned = None
    if turned is not None:
        T = turned[:, test]
        p_turned = np.full(T.shape[:2], np.nan)
        ok = np.all(np.isfinite(T), axis=2)
        p_turned[ok] = clf.predict_proba(T[ok])
    return p, p_turned, clf.fitted_params_, train_s, predict_s


def _lml_task(m: str, fold: _Fold, cfg: ExperimentConfig, seed: int, guard: bool, *,
              y: np.ndarray, **feats: np.ndarray) -> dict:
    """Task: the LML selection on one fold, scored as the grid's choice is."""
    X = _features(m, feats)
    sel = select_lml(m, X, y, fold.sel_idx, cfg, seed, guard=guard)
    fixed = with_inducing(m, {k: sel[k] for k in ("theta1", "theta2", "theta3", "theta4")},
                          fold.fit_idx.size, cfg.n_inducing)
    c2 = TraversabilityClassifier(m, fixed, random_state=seed).fit(X[fold.fit_idx],
                                                                  y[fold.fit_idx])
    sel.update({"val_auc": roc_auc_or_nan(y[fold.val], c2.predict_proba(X[fold.val])),
                "test_auc": roc_auc_or_nan(y[fold.test], c2.predict_proba(X[fold.test]))})
    return sel


def summarize_folds(cv: dict) -> dict:
    """Per method: mean and spread of the test-fold scores, pooled entropies, times, params.

    Parameters
    ----------
    cv : dict
        :func:`cross_validate`'s result.

    Returns
    -------
    dict
        ``m -> {"roc_auc", "roc_auc_std", "average_precision", ..., "params_per_fold"}``.
    """
    out = {}
    for m, r in cv["per_method"].items():
        f = r["folds"]
        h = normalized_entropy(r["p"])
        ok = (r["p"] > 0.5).astype(int) == r["y"]
        out[m] = {
            "roc_auc": float(np.mean([x["roc_auc"] for x in f])),
            "roc_auc_std": float(np.std([x["roc_auc"] for x in f])),
            "average_precision": float(np.mean([x["average_precision"] for x in f])),
            "average_precision_std": float(np.std([x["average_precision"] for x in f])),
            "median_entropy_correct": float(np.median(h[ok])) if ok.any() else float("nan"),
            "median_entropy_wrong": float(np.median(h[~ok])) if (~ok).any() else float("nan"),
            "misclassification_rate": float(1 - ok.mean()),
            "train_s": float(np.mean([x["train_s"] for x in f])),
            "predict_s": float(np.mean([x["predict_s"] for x in f])),
            "select_s": float(np.mean([x["select_s"] for x in f])),
            "n_train": int(np.mean([x["n_train"] for x in f])),
            "n_test": int(np.mean([x["n_test"] for x in f])),
            "selection": "grid search on validation ROC AUC",
            "params_per_fold": [x["params"] for x in f],
        }
        gt = [x["roc_auc_vs_ground_truth"] for x in f if "roc_auc_vs_ground_truth" in x]
        if gt:
            out[m]["roc_auc_vs_ground_truth"] = float(np.mean(gt))
    return out


def summarize_lml(cv: dict) -> dict:
    """Per GPC method: the guarded LML selection against the grid on the same folds, and what
    the unguarded optimisation does on fold 0."""
    out = {}
    for m, rows in cv["lml"].items():
        if not rows:
            continue
        g = [r for r in rows if r["guard"]]
        u = [r for r in rows if not r["guard"]]
        out[m] = {
            "selection": "LML optimisation (L-BFGS-B, theta4 guarded)",
            "folds": [r["fold"] for r in g],
            "roc_auc": float(np.mean([r["test_auc"] for r in g])),
            "grid_roc_auc_same_folds": float(np.mean([r["grid_test_auc"] for r in g])),
            "val_auc": float(np.mean([r["val_auc"] for r in g])),
            "grid_val_auc": float(np.mean([r["grid_val_auc"] for r in g])),
            "lml_s": float(np.mean([r["lml_s"] for r in g])),
            "grid_select_s": float(np.mean([r["grid_select_s"] for r in g])),
            "guard_active_folds": int(sum(r["guard_active"] for r in g)),
            "theta": [{k: r[k] for k in ("fold", "theta1", "theta2", "theta3", "theta4",
                                         "theta4_floor", "test_auc", "guard_active")}
                      for r in g],
            "unguarded": [{k: r[k] for k in ("fold", "theta1", "theta2", "theta3", "theta4",
                                             "test_auc", "val_auc", "lml", "median_sq_dist")}
                          for r in u],
        }
    return out


def median_hyperparameters(per_fold: list[dict]) -> dict:
    """Median over folds of each hyperparameter: geometric (``exp(median(log))``) for positive
    numbers, arithmetic for other numbers, the most frequent value (first seen on ties) for
    anything else (a string or a flag a method may take)."""
    out: dict = {}
    for k in per_fold[0]:
        vals = [p[k] for p in per_fold]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            a = np.asarray(vals, dtype=float)
            out[k] = float(np.exp(np.median(np.log(a))) if np.all(a > 0) else np.median(a))
        else:
            out[k] = max(vals, key=lambda v: sum(w == v for w in vals))
    return out


def patch_set_summary(ps: PatchSet) -> dict:
    """Counts of a patch set and, with the simulator's ground truth, its label noise."""
    gt = ps.gt_untraversable
    d = {"n_patches": len(ps), "n_untraversable": int(ps.untraversable.sum()),
         "counts": ps.counts, "frames_per_s": ps.meta.get("frames_per_s"),
         "skipped_presses": ps.meta.get("skipped_presses", []),
         "presses_without_patches": ps.meta.get("presses_without_patches", []),
         "kept_per_press": ps.meta.get("kept_per_press", [])}
    if gt.size and np.all(gt >= 0):
        u = ps.untraversable
        d["label_noise"] = {
            "driven_but_untraversable": float(gt[~u].mean()) if (~u).any() else float("nan"),
            "button_but_traversable": float(1 - gt[u].mean()) if u.any() else float("nan"),
        }
    return d
