"""Training a traversability model: one fit for every training path.

:func:`fit_traversability` is the one way terragp trains a traversability classifier on a
labelled set: choose the hyperparameters (:func:`terragp.terrain.selection.select_hyperparameters`,
grid search on validation ROC AUC or the guarded Laplace LML) unless they are given, draw a
stratified subsample of at most ``max_train`` patches (GPC cost is O(n^3)), and fit
:class:`~terragp.terrain.classifiers.TraversabilityClassifier` on it, with one BLAS thread.
It serves

* the patch-set path, :func:`train_traversability_from_patches` (``terragp traversability train
  --patches``);
* the bag path, :func:`terragp.terrain.from_bag.train_traversability_from_bag` (``train --bag``);
* the reproduction's map model (:mod:`terragp.evaluation.traversability_reproduce`, given
  hyperparameters).

Both training paths write the same ``terragp-model`` file of kind ``"traversability"``
(:func:`terragp.terrain.model.save_traversability_model`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import check_output_file, output_lock
from terragp._rng import as_generator
from terragp._threads import limit_blas_threads
from terragp.config import LabelConfig, PatchConfig
from terragp.errors import InputError
from terragp.terrain.classifiers import REPRESENTATION, TraversabilityClassifier, check_method
from terragp.terrain.model import save_traversability_model
from terragp.terrain.patches import PatchSet
from terragp.terrain.patches import half_turn as half_turn_patches
from terragp.terrain.selection import (
    check_selection,
    select_hyperparameters,
    stratified_subsample,
)

__all__ = ["TraversabilityFit", "fit_traversability", "train_traversability_from_patches"]


@dataclass(frozen=True)
class TraversabilityFit:
    """What :func:`fit_traversability` returns.

    Attributes
    ----------
    classifier : TraversabilityClassifier
        Fitted on ``X[train_index]``.
    params : dict
        The hyperparameters it was fitted with (chosen or given).
    selection : dict
        How they were chosen (:func:`~terragp.terrain.selection.select_hyperparameters`'s info;
        ``{"selection": "given"}`` for given ones).
    train_index : ndarray of int
        The stratified subsample the classifier was fitted on (sorted indices into ``X``).
    select_s, train_s : float
        Wall-clock seconds of the selection and of the final fit.
    """

    classifier: TraversabilityClassifier
    params: dict
    selection: dict = field(default_factory=dict)
    train_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    select_s: float = 0.0
    train_s: float = 0.0


def _check_request(method: str, params: dict | None, selection: str, n_select: int) -> None:
    check_method(method)
    if params is None:
        check_selection(method, selection)
    if n_select < 20:
        raise InputError(f"n_select={n_select} is too small to score a grid point; use >= 20")


def fit_traversability(X: np.ndarray, y: np.ndarray, method: str = "gpc_height", *,
                       params: dict | None = None, selection: str = "grid",
                       max_train: int | None = 2000, n_select: int = 400,
                       random_state: int = 0, blas_threads: int | None = 1,
                       selection_config=None, half_turn: bool = False,
                       scheduler: Any = None) -> TraversabilityFit:
    """Choose hyperparameters (unless given) and fit one method on a labelled set.

    Parameters
    ----------
    X : ndarray of shape (N, D)
        Features of the method's representation (cell heights or GESTALT statistics).
    y : ndarray of shape (N,) of {0, 1}
        1 = untraversable.
    method : str
        One of :data:`terragp.terrain.classifiers.METHODS`.
    params : dict, optional
        Fixed hyperparameters (GPC: ``theta1..theta4``; SVM: ``C``, ``gamma``; heuristic:
        ``slope_max_deg``, ``roughness_max_m``, ``step_max_m``); skips the selection.
    selection : {"grid", "lml"}
        Without ``params``: the grid search on validation ROC AUC of a stratified split, or (GPC
        only) the Laplace-LML optimisation with the length-scale guard.
    max_train : int or None
        Stratified subsample the final model is fitted on; None: all.
    n_select : int
        Patches that score each grid point (or feed the LML optimisation); at least 20.
    random_state : int
        Seeds the split, the subsamples and the fits (an int: each stage draws from its own
        generator made from it, as the seed-000 protocol does).
    blas_threads : int or None
        BLAS threads during the selection and the fit (None: the library default).
    selection_config : SelectionConfig, optional
        Grids and LML settings (default :class:`terragp.terrain.selection.SelectionConfig`).
    half_turn : bool
        Cell heights only: fit the final model on the subsample and on its half-turns (each
        patch with both axes reversed, :func:`terragp.terrain.patches.half_turn`, label kept):
        what a demonstration's label says of a pose it says of the pose turned by pi when the
        robot's footprint is symmetric front to back (exact for the simulated robot:
        tests/terrain/test_headings.py). Twice the points (8 x the O(n^3) fit); GESTALT
        statistics do not change under a half turn, so there it would only duplicate points and
        is refused. ``train_index`` stays the subsample.
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the grid search's fits run (:func:`terragp.terrain.selection.select_grid`: the
        same choice wherever; default here, serial).

    Returns
    -------
    TraversabilityFit

    Raises
    ------
    InputError
        Unknown method or selection, ``"lml"`` for a non-GPC method, ``n_select < 20``, or one
        class only.
    """
    _check_request(method, params, selection, int(n_select))
    if half_turn and REPRESENTATION[method] != "height":
        raise InputError(f"half_turn is for the cell-height methods; {method}'s GESTALT "
                         "statistics do not change under a half turn")
    X = np.asarray(X, dtype=float)
    y = np.asarray(y).astype(np.int64)
    seed = int(random_state)
    with limit_blas_threads(blas_threads):
        t0 = time.perf_counter()
        if params is None:
            params, info = select_hyperparameters(method, X, y, selection=selection,
                                                  random_state=seed, n_select=int(n_select),
                                                  cfg=selection_config, scheduler=scheduler)
        else:
            params, info = dict(params), {"selection": "given"}
        select_s = time.perf_counter() - t0
        idx = stratified_subsample(np.arange(y.size), y, max_train, as_generator(seed))
        Xf, yf = X[idx], y[idx]
        if half_turn:
            Xf, yf = np.vstack([Xf, half_turn_patches(Xf)]), np.concatenate([yf, yf])
        t0 = time.perf_counter()
        clf = TraversabilityClassifier(method, params, random_state=seed).fit(Xf, yf)
        train_s = time.perf_counter() - t0
    return TraversabilityFit(clf, dict(params), dict(info), idx, select_s, train_s)


def train_traversability_from_patches(patches_path: str | Path, out_path: str | Path,
                                      method: str = "gpc_height", params: dict | None = None,
                                      max_train: int | None = 2000, random_state: int = 0,
                                      force: bool = False, n_select: int = 400,
                                      selection: str = "grid", scheduler: Any = None) -> dict:
    """Train one method on a patch set file and write the model file.

    The model file is a ``terragp-model`` of kind ``"traversability"``
    (:func:`terragp.terrain.model.save_traversability_model`), the same as
    :func:`terragp.terrain.from_bag.train_traversability_from_bag` writes: it maps a log or a bag.

    Parameters
    ----------
    patches_path : str or Path
        Patch set (``terragp traversability patches``).
    out_path : str or Path
        Model file to write (``.npz``, no pickle).
    method : str
        One of :data:`terragp.terrain.classifiers.METHODS`.
    params : dict, optional
        Fixed hyperparameters; skips the selection.
    max_train : int or None
        Stratified subsample the final model is fitted on (GPC cost is O(n^3)); None: all.
    random_state : int
        Seeds the selection, the subsample and the fit (``--seed``).
    force : bool
        Overwrite ``out_path``.
    n_select : int
        Patches that score each grid point (or feed the LML optimisation).
    selection : {"grid", "lml"}
        See :func:`fit_traversability`.
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the grid search's fits run (see :func:`fit_traversability`).

    Returns
    -------
    dict
        ``method``, ``params``, ``selection``, ``n_train``, ``train_s``, ``select_s``, ``path``,
        ``training_data_sha256``.

    Raises
    ------
    OutputExistsError
        ``out_path`` exists and ``force`` is false (checked before reading the patch set).
    OutputLockedError
        Another process is writing ``out_path``.
    """
    _check_request(method, params, selection, int(n_select))
    with output_lock(out_path):  # a second command writing this model fails at once
        check_output_file(out_path, force)
        return _train_from_patches(patches_path, out_path, method, params, max_train,
                                   random_state, force, n_select, selection, scheduler)


def _train_from_patches(patches_path: str | Path, out_path: str | Path, method: str,
                        params: dict | None, max_train: int | None, random_state: int,
                        force: bool, n_select: int, selection: str,
                        scheduler: Any = None) -> dict:
    ps = PatchSet.load(patches_path)
    X, y = ps.features(REPRESENTATION[method]), ps.y
    fit = fit_traversability(X, y, method, params=params, selection=selection,
                             max_train=max_train, n_select=n_select, random_state=random_state,
                             scheduler=scheduler)
    idx = fit.train_index
    training = {"source": "patch set", "patch_set": str(patches_path), "n_patches": len(ps),
                "n_untraversable": int(ps.untraversable.sum()), "counts": ps.counts,
                "log_source": ps.meta.get("log_source"), "train_s": fit.train_s}
    _, sha = save_traversability_model(
        out_path, fit.classifier, X[idx], y[idx],
        patch_config=PatchConfig(**ps.config.get("patch", {})),
        label_config=LabelConfig(**ps.config.get("label", {})), selection=fit.selection,
        training=training, force=force)
    return {"method": method, "params": fit.params, "selection": fit.selection.get("selection"),
            "n_train": int(idx.size), "train_s": fit.train_s, "select_s": fit.select_s,
            "path": str(out_path), "training_data_sha256": sha}
