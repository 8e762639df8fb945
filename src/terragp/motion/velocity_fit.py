"""Fitting the velocity models of :mod:`terragp.motion.velocity` per terrain: seed 001's
independent GPs (``kind="gp"``), the SVR baseline, and the hierarchical models of issue 9 (a
pooled GP of all terrains and each terrain's residual GP over it), which degrade gracefully: a
terrain with little data gets what all terrains share.

(Re-exported by :mod:`terragp.motion.velocity`; the model classes are imported there lazily.)
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from terragp._rng import RNGLike, as_generator
from terragp.errors import InputError

if TYPE_CHECKING:
    from terragp.motion.velocity import GPVelocityModel, SVRVelocityModel

__all__ = ["MIN_CASES", "fit_hierarchical_models", "fit_pooled_model", "fit_terrain_models"]

#: Fewest training cases a terrain needs for a model of its own (fewer: the pooled model).
MIN_CASES = 10


def fit_terrain_models(
    datasets: dict[str, tuple[np.ndarray, np.ndarray]],
    kind: str = "hierarchical",
    n_max: int = 1500,
    n_hyper: int | None = None,
    random_state: RNGLike = 0,
    n_restarts: int | None = None,
    maxiter: int = 40,
    kernel: str = "se",
    n_inducing: int | None = None,
) -> dict[str, GPVelocityModel | SVRVelocityModel]:
    """Fit one velocity model per terrain from ``{terrain: (X, Y)}``.

    Parameters
    ----------
    datasets : dict of str to (X, Y)
        Eq. (10) inputs (N, 6) and targets (N, 2) per terrain.
    kind : {"hierarchical", "gp", "svr"}
        ``"hierarchical"`` (the default): a pooled GP model on the cases of all terrains
        (:func:`fit_pooled_model`), and per terrain a GP of the residual over it
        (``GPVelocityModel(prior=pooled)``); a terrain with fewer than :data:`MIN_CASES` cases
        gets the pooled model itself (with a warning). ``"gp"``: one independent GP model per
        terrain (seed 001); ``"svr"``: the SVR baseline. Both need :data:`MIN_CASES` cases per
        terrain.
    n_max : int
        Training cases per model (a random subsample beyond).
    n_hyper : int, optional
        Cases of the hyperparameter search (default: 500 for ``"hierarchical"``, 200, seed
        001's setting here, for ``"gp"``).
    random_state : int, numpy Generator or None
    n_restarts : int, optional
        Extra random starts of each GP's hyperparameter search (default: 2 for
        ``"hierarchical"``, 0 for ``"gp"``).
    maxiter : int
        L-BFGS-B iterations per start.
    kernel : {"se", "linear"}
        Covariance of the GPs (:class:`GPVelocityModel`).
    n_inducing : int, optional
        Sparse GPs with this many inducing inputs (:class:`GPVelocityModel`); None: exact.

    Raises
    ------
    InputError
        No data; an unknown ``kind``; ``"gp"`` or ``"svr"`` with a terrain of too few cases;
        ``"hierarchical"`` with fewer than :data:`MIN_CASES` cases in all.
    """
    if not datasets:
        raise InputError("no terrain training data given")
    if kind not in ("hierarchical", "gp", "svr"):
        raise InputError(f"unknown velocity model kind {kind!r}; use 'hierarchical', 'gp' or "
                         "'svr'")
    small = [k for k, (X, _) in datasets.items() if np.asarray(X).shape[0] < MIN_CASES]
    if small and kind != "hierarchical":
        raise InputError(
            f"terrain(s) {small} have no (or fewer than {MIN_CASES}) training cases; record a "
            "training drive on each terrain or drop it from the terrain list"
        )
    from terragp._progress import progress
    from terragp.motion.velocity import GPVelocityModel, SVRVelocityModel

    if kind == "hierarchical":
        return dict(fit_hierarchical_models(datasets, n_max=n_max, n_hyper=n_hyper,
                                            random_state=random_state, n_restarts=n_restarts,
                                            maxiter=maxiter, kernel=kernel,
                                            n_inducing=n_inducing)[1])
    gen = as_generator(random_state)
    out: dict[str, GPVelocityModel | SVRVelocityModel] = {}
    settings: dict[str, Any] = {"n_max": n_max, "maxiter": maxiter, "kernel": kernel,
                "n_inducing": n_inducing,
                "n_hyper": 200 if n_hyper is None else int(n_hyper),
                "n_restarts": 0 if n_restarts is None else int(n_restarts)}
    for name, (X, Y) in progress(list(datasets.items()), f"fit {kind} velocity models"):
        seed = int(gen.integers(2**31))
        if kind == "svr":
            out[name] = SVRVelocityModel(name, n_max=n_max, random_state=seed).fit(X, Y)
        else:
            out[name] = GPVelocityModel(name, random_state=seed, **settings).fit(X, Y)
    return out


def fit_hierarchical_models(
    datasets: dict[str, tuple[np.ndarray, np.ndarray]], n_max: int = 1500,
    n_hyper: int | None = None, random_state: RNGLike = 0, n_restarts: int | None = None,
    maxiter: int = 40, kernel: str = "se", n_inducing: int | None = None,
) -> tuple[GPVelocityModel, dict[str, GPVelocityModel]]:
    """The pooled model of all terrains and each terrain's residual model over it.

    What :func:`fit_terrain_models` fits with ``kind="hierarchical"`` (same parameters; the
    defaults ``n_hyper=500``, ``n_restarts=2``), also returning the pooled model. A terrain with
    fewer than :data:`MIN_CASES` cases gets the pooled model itself, with a warning; any other
    gets the residual GP over the pooled model (offsets: the pooled model's leave-one-out
    predictions at the cases it was trained on) unless an independent GP explains its data
    better (a higher marginal likelihood of the same cases): the pooled model is a prior its
    data can overrule, never forced on a terrain it does not fit.

    Returns
    -------
    pooled : GPVelocityModel
    models : dict of str to GPVelocityModel
    """
    if not datasets:
        raise InputError("no terrain training data given")
    settings: dict[str, Any] = {"n_max": n_max, "maxiter": maxiter, "kernel": kernel,
                "n_inducing": n_inducing,
                "n_hyper": 500 if n_hyper is None else int(n_hyper),
                "n_restarts": 2 if n_restarts is None else int(n_restarts)}
    gen = as_generator(random_state)
    pooled = fit_pooled_model(datasets, random_state=int(gen.integers(2**31)), **settings)
    # the offset of each terrain's residual: the pooled model's prediction, leave-one-out (RW
    # eq. 5.12) at the cases it was trained on (else a residual over a model that has seen the
    # same cases is shrunk towards zero: its training residuals are not its errors)
    X_all = np.vstack([np.asarray(X, dtype=float).reshape(-1, 6) for X, _ in datasets.values()])
    offset = np.asarray(pooled.predict(X_all, check_range=False))
    offset[pooled.train_index_] = pooled.loo_mean()
    ends = np.cumsum([0] + [np.asarray(X).shape[0] for X, _ in datasets.values()])
    small = [k for k, (X, _) in datasets.items() if np.asarray(X).shape[0] < MIN_CASES]
    if small:
        warnings.warn(f"terrain(s) {small} have fewer than {MIN_CASES} training cases: they get "
                      "the pooled model of all terrains", UserWarning, stacklevel=2)
    from terragp._progress import progress
    from terragp.motion.velocity import GPVelocityModel

    out: dict[str, GPVelocityModel] = {}
    for i, (name, (X, Y)) in enumerate(progress(list(datasets.items()),
                                                "fit terrain velocity models")):
        seed = int(gen.integers(2**31))
        if name in small:
            out[name] = pooled
            continue
        res = GPVelocityModel(name, random_state=seed, prior=pooled, **settings).fit(
            X, Y, offset=offset[ends[i]:ends[i + 1]])
        own = GPVelocityModel(name, random_state=seed, **settings).fit(X, Y)
        # Bayesian model choice (RW Sec. 5.2): the residual over the pooled model, or an
        # independent GP where the terrain's own data are better explained without the pooled
        # model (both condition on the same cases: the same seed draws the same subsample)
        out[name] = res if res.lml_ >= own.lml_ else own
    return pooled, out


def fit_pooled_model(datasets: dict[str, tuple[np.ndarray, np.ndarray]], n_max: int = 1500,
                     n_hyper: int = 500, random_state: RNGLike = 0, n_restarts: int = 2,
                     maxiter: int = 40, name: str = "pooled", kernel: str = "se",
                     n_inducing: int | None = None) -> GPVelocityModel:
    """One GP velocity model on the cases of all terrains together (what they share); an
    :class:`InputError` when they hold fewer than :data:`MIN_CASES` cases in all."""
    from terragp.motion.velocity import GPVelocityModel

    parts = [(np.asarray(X, dtype=float), np.asarray(Y, dtype=float))
             for X, Y in datasets.values() if np.asarray(X).shape[0] > 0]
    n = sum(X.shape[0] for X, _ in parts)
    if n < MIN_CASES:
        raise InputError(f"the terrains hold {n} training cases in all; at least {MIN_CASES} are "
                         "needed: record training drives")
    return GPVelocityModel(name, n_max=n_max, n_hyper=n_hyper, maxiter=maxiter, kernel=kernel,
                           n_restarts=n_restarts, random_state=random_state,
                           n_inducing=n_inducing).fit(
        np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts]))
