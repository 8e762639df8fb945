"""Velocity models of seed 001, eq. (10): ``(v_t, omega_t)`` from ``[l_{t-1}, l_t, r_{t-1}, r_t,
v_{t-1}, omega_{t-1}]`` (the data come from :mod:`terragp.motion.dataset`).

For each terrain two GP regressions (one per output; seed 001, footnote 2) learn how the drive
implements the side commands ``l``, ``r``. Run open loop from a standing start (``v = omega = 0``)
the predictions feed the next inputs, so no IMU is needed at prediction time (Sec. 4.1).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from terragp._rng import RNGLike, as_generator
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.gp import bounded_lbfgs
from terragp.motion.velocity_fit import (
    MIN_CASES,
    fit_hierarchical_models,
    fit_pooled_model,
    fit_terrain_models,
)

__all__ = [
    "GPVelocityModel",
    "KinematicVelocityModel",
    "OutOfRangeWarning",
    "SVRVelocityModel",
    "MIN_CASES",
    "fit_hierarchical_models",
    "fit_pooled_model",
    "fit_terrain_models",
]


#: Outputs of a velocity model, in column order (seed 001, footnote 2: one GP each).
_VELOCITY_OUTPUTS = ("v", "omega")


class OutOfRangeWarning(UserWarning):
    """Prediction inputs lie outside the range the model was trained on."""


def _check_inputs(X: np.ndarray) -> np.ndarray:
    """Eq. (10) inputs (N, 6), finite."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 6:
        raise InputError(f"velocity inputs must be (N, 6) as in eq. (10), got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError("velocity inputs contain NaN or inf")
    return X


def _check_xy(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Training data: eq. (10) inputs (N, 6) and targets ``[v, omega]`` (N, 2), finite."""
    X = _check_inputs(X)
    Y = np.asarray(Y, dtype=float)
    if Y.shape != (X.shape[0], 2):
        raise InputError(f"velocity targets must be (N, 2) = [v, omega], got {Y.shape}")
    if not np.all(np.isfinite(Y)):
        raise InputError("velocity targets contain NaN or inf")
    return X, Y


@dataclass
class _Scaler:
    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, A: np.ndarray) -> _Scaler:
        s = A.std(axis=0)
        return cls(A.mean(axis=0), np.where(s > 1e-9, s, 1.0))

    def __call__(self, A: np.ndarray) -> np.ndarray:
        return (A - self.mean) / self.scale


@dataclass
class _RangeCheck:
    lo: np.ndarray
    hi: np.ndarray
    margin: float = 0.05
    warned: bool = field(default=False)
    # commands_outside's bounds with the lo, hi and margin they were computed from
    _bounds: tuple[np.ndarray, np.ndarray, float, list[tuple[float, float]]] | None = field(
        default=None, init=False, repr=False, compare=False)

    def check(self, X: np.ndarray, name: str, warn: bool = True) -> bool:
        span = self.hi - self.lo
        cmd = X[:, :4]
        out = np.any((cmd < (self.lo - self.margin * span)[:4]) |
                     (cmd > (self.hi + self.margin * span)[:4]))
        if out and warn and not self.warned:
            warnings.warn(
                f"commands outside the training range of the {name!r} velocity model "
                f"(side speeds trained on [{self.lo[:4].min():.2f}, {self.hi[:4].max():.2f}] m/s): "
                "predictions extrapolate and their GP variance grows; record training drives that "
                "cover these commands",
                OutOfRangeWarning,
                stacklevel=3,
            )
            self.warned = True
        return bool(out)

    def commands_outside(self, cmd: np.ndarray) -> bool:
        """What :meth:`check` says (without a warning) for one step's commands ``[l_{t-1},
        l_t, r_{t-1}, r_t]`` (4,): the same bounds in Python floats, computed once for these
        ``lo``, ``hi`` and ``margin`` (the streaming pipeline checks every command step)."""
        b = self._bounds
        if b is None or b[0] is not self.lo or b[1] is not self.hi or b[2] != self.margin:
            m = self.margin
            b = (self.lo, self.hi, m, [(lo - m * (hi - lo), hi + m * (hi - lo)) for lo, hi
                                       in zip(self.lo[:4].tolist(), self.hi[:4].tolist(),
                                              strict=True)])
            self._bounds = b
        return any(c < lo or c > hi for c, (lo, hi) in zip(cmd.tolist(), b[3], strict=True))


#: Hyperparameter boxes in standardised units (inputs and targets have unit spread): length
#: scales from a twentieth of the data's spread to a hundred times it, noise from 1e-4 to 10
#: times the target variance, signal variance from 1e-5 (a residual GP that explains nothing)
_LS_BOUNDS = (0.05, 100.0)
_NOISE_BOUNDS = (1e-4, 10.0)
_AMP_BOUNDS = (1e-5, 1e3)
#: Covariance of a velocity GP: ``"se"`` ARD squared exponential (seed 001), ``"linear"``
#: ``c (sigma_0^2 + x . x')`` (Bayesian linear regression in the standardised inputs, RW eq. 4.17)
_KERNELS = ("se", "linear")


def _starts(gen: np.random.Generator, n_restarts: int) -> list[tuple[float, np.ndarray, float]]:
    """Initial (signal variance, length scales, noise) of the LML searches: the fixed default
    start and ``n_restarts`` starts drawn log-uniformly from a box well inside the bounds."""
    out = [(1.0, np.full(6, 2.0), 0.05)]
    for _ in range(int(n_restarts)):
        out.append((float(np.exp(gen.uniform(np.log(0.1), np.log(3.0)))),
                    np.exp(gen.uniform(np.log(0.3), np.log(10.0), 6)),
                    float(np.exp(gen.uniform(np.log(1e-3), np.log(0.3))))))
    return out


class GPVelocityModel:
    """Two GP regressions (``v`` and ``omega``) of one terrain, on eq. (10) inputs.

    Inputs and outputs are standardised on the training data. Hyperparameters (signal variance,
    ARD length scales, noise) maximise the log marginal likelihood of the GP core (RW eq. 5.8) on
    a subsample of ``n_hyper`` cases (at most ``maxiter`` L-BFGS-B iterations per start; the best
    of the default start and ``n_restarts`` random starts); the final model conditions on up to
    ``n_max`` cases with those hyperparameters fixed (seed 001 uses 1500 cases per model).

    With a ``prior`` (a fitted velocity model, e.g. the pooled model of all terrains) the GPs
    model the residual ``y - prior(x)``: the prediction is ``prior(x) + r(x)`` (the prior as the
    GP's mean function, RW Sec. 2.7), so where this terrain's data say nothing the prediction is
    the prior's, and its own data decide how far it departs (a residual GP that explains nothing
    has its signal variance driven to the lower bound by the LML). The predictive variance is
    the prior's latent variance plus the residual's latent variance plus the residual's noise:
    the two-stage (empirical Bayes) form of the hierarchical GP ``f_t = f_0 + g_t`` with
    independent ``f_0`` and ``g_t``.

    Parameters
    ----------
    name : str
    n_max : int
    n_hyper : int
    maxiter : int
    n_restarts : int
        Extra random starts of the hyperparameter search (drawn from ``random_state``).
    prior : GPVelocityModel, KinematicVelocityModel or None
        A fitted model whose prediction is the prior mean.
    kernel : {"se", "linear"}
        ARD squared exponential (seed 001) or ``c (sigma_0^2 + x . x')`` (RW eq. 4.17, Bayesian
        linear regression on the standardised inputs).
    random_state : numpy Generator, int or None
    n_inducing : int or None
        None: the final GPs are exact (seed 001). An integer ``M``: they are sparse (VFE,
        :mod:`terragp.gp.sparse_regression`) with ``M`` inducing inputs chosen by k-means++
        among the ``n_max`` cases, the same hyperparameters (found as above): a prediction then
        costs O(M) per mean and O(M^2) per variance instead of O(n_max) and O(n_max^2).
    """

    def __init__(self, name: str = "model", n_max: int = 1500, n_hyper: int = 200,
                 maxiter: int = 40, random_state: RNGLike = 0, n_restarts: int = 0,
                 prior: GPVelocityModel | KinematicVelocityModel | None = None,
                 kernel: str = "se", n_inducing: int | None = None) -> None:
        if kernel not in _KERNELS:
            raise InputError(f"unknown velocity kernel {kernel!r}; use one of {_KERNELS}")
        if n_inducing is not None:
            from terragp.gp.sparse_regression import check_n_inducing

            check_n_inducing(n_inducing, "kmeans++")
        self.n_inducing = None if n_inducing is None else int(n_inducing)
        self.name = name
        self.kernel = kernel
        self.maxiter = int(maxiter)
        self.n_max = int(n_max)
        self.n_hyper = int(n_hyper)
        self.n_restarts = int(n_restarts)
        self.prior = prior
        self.random_state = random_state

    def fit(self, X: np.ndarray, Y: np.ndarray, offset: np.ndarray | None = None
            ) -> GPVelocityModel:
        """Fit to eq. (10) inputs ``X`` (N, 6) and targets ``Y`` (N, 2); with a prior, the GPs
        learn ``Y - offset``, ``offset`` (N, 2) defaulting to the prior's prediction at ``X``
        (:func:`fit_hierarchical_models` passes the pooled model's leave-one-out predictions
        for the cases it was trained on)."""
        with limit_blas_threads(1):
            return self._fit(X, Y, offset)

    def _fit(self, X: np.ndarray, Y: np.ndarray, offset: np.ndarray | None) -> GPVelocityModel:
        from terragp.gp import GPRegressor
        from terragp.gp.kernels import ConstantKernel, DotProduct, SquaredExponential

        X, Y = _check_xy(X, Y)
        if X.shape[0] < MIN_CASES:
            raise InputError(
                f"terrain {self.name!r} has {X.shape[0]} training cases; at least 10 are needed. "
                "Record a training drive on this terrain."
            )
        gen = as_generator(self.random_state)
        idx = np.arange(X.shape[0])
        if idx.size > self.n_max:
            idx = np.sort(gen.choice(idx, self.n_max, replace=False))
        self.train_index_ = idx
        X, Y = X[idx], Y[idx]
        if self.prior is not None:  # the residual
            Y = Y - (np.asarray(self.prior.predict(X, check_range=False)) if offset is None
                     else np.asarray(offset, dtype=float)[idx])
        self.x_scaler_ = _Scaler.fit(X)
        self.y_scaler_ = _Scaler.fit(Y)
        Xs, Ys = self.x_scaler_(X), self.y_scaler_(Y)
        lo, hi = X.min(axis=0), X.max(axis=0)
        prior_range = getattr(self.prior, "range_", None)
        if prior_range is not None:  # the prior covers what this terrain's data do not
            lo, hi = np.minimum(lo, prior_range.lo), np.maximum(hi, prior_range.hi)
        self.range_ = _RangeCheck(lo, hi)
        sub = np.arange(Xs.shape[0])
        if sub.size > self.n_hyper:
            sub = np.sort(gen.choice(sub, self.n_hyper, replace=False))
        starts = _starts(gen, self.n_restarts)
        self.models_ = []
        for k in range(2):
            best = None
            for amp, ls, noise in starts:
                kern = (SquaredExponential(ls, _LS_BOUNDS) if self.kernel == "se"
                        else DotProduct(float(np.mean(ls)), _LS_BOUNDS))
                hyper = GPRegressor(
                    kernel=ConstantKernel(amp, _AMP_BOUNDS) * kern,
                    noise_variance=noise, noise_variance_bounds=_NOISE_BOUNDS,
                    optimizer=bounded_lbfgs(self.maxiter), random_state=0)
                hyper.fit(Xs[sub], Ys[sub, k])
                if best is None or (hyper.log_marginal_likelihood_value_
                                    > best.log_marginal_likelihood_value_):
                    best = hyper
            assert best is not None
            final = GPRegressor(kernel=best.kernel_, noise_variance=_noise_of(best),
                                noise_variance_bounds=_NOISE_BOUNDS, optimizer=None,
                                random_state=0, n_inducing=self.n_inducing)
            final.fit(Xs, Ys[:, k])
            self.models_.append(final)
        self.noise_var_ = np.array([_noise_of(m) for m in self.models_]) * self.y_scaler_.scale**2
        self.n_train_ = int(Xs.shape[0])
        # log p(Y | model) of the training targets in their own units (the standardisation's
        # Jacobian, -N log scale per output), comparable between models of the same cases
        self.lml_ = float(sum(m.log_marginal_likelihood_value_ for m in self.models_)
                          - Xs.shape[0] * np.sum(np.log(self.y_scaler_.scale)))
        return self

    def to_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """The fitted model as plain arrays and JSON-able metadata (no pickle).

        Both GP regressions go through :meth:`terragp.gp.GPRegressor.to_state`; a prior model's
        state is nested under ``prior__`` (arrays) and ``prior`` (metadata).

        Returns
        -------
        arrays : dict of str to ndarray
            ``v__<key>`` and ``omega__<key>`` (the two GPs), ``x_mean``, ``x_scale``,
            ``y_mean``, ``y_scale`` (standardisation), ``range_lo``, ``range_hi`` (training
            range of the inputs), ``noise_var`` (observation noise of ``v`` and ``omega``) and,
            with a GP prior, ``prior__<key>``.
        meta : dict
            ``estimator`` (``"GPVelocityModel"``), ``name``, ``n_train``, ``n_max``,
            ``n_hyper``, ``maxiter``, ``n_restarts``, ``range_margin``, ``gp`` (``v``,
            ``omega``: the GP metadata) and, with a prior, ``prior`` (its metadata).

        Raises
        ------
        ValueError
            The model is not fitted.
        """
        if not hasattr(self, "models_"):
            raise ValueError(f"the velocity model {self.name!r} is not fitted: nothing to save")
        arrays: dict[str, np.ndarray] = {}
        meta: dict = {"estimator": "GPVelocityModel", "name": str(self.name),
                      "n_train": int(self.n_train_), "n_max": self.n_max,
                      "n_hyper": self.n_hyper, "maxiter": self.maxiter,
                      "n_restarts": self.n_restarts, "kernel": self.kernel,
                      "range_margin": float(self.range_.margin), "gp": {}}
        if self.n_inducing is not None:  # sparse GPs (files of exact models as before)
            meta["n_inducing"] = self.n_inducing
        for out, reg in zip(_VELOCITY_OUTPUTS, self.models_, strict=True):
            a, m = reg.to_state()
            arrays.update({f"{out}__{k}": v for k, v in a.items()})
            meta["gp"][out] = m
        arrays.update({"x_mean": self.x_scaler_.mean, "x_scale": self.x_scaler_.scale,
                       "y_mean": self.y_scaler_.mean, "y_scale": self.y_scaler_.scale,
                       "range_lo": self.range_.lo, "range_hi": self.range_.hi,
                       "noise_var": np.asarray(self.noise_var_, dtype=float)})
        if self.prior is not None:
            a, meta["prior"] = self.prior.to_state()
            arrays.update({f"prior__{k}": v for k, v in a.items()})
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict,
                   name: str | None = None) -> GPVelocityModel:
        """Rebuild a fitted model from :meth:`to_state` output (nothing is executed).

        Parameters
        ----------
        arrays, meta
            As returned by :meth:`to_state` (e.g. read back with :func:`terragp.io.load_model`).
            Files written before priors existed (no ``prior``, no ``n_restarts``) load as
            models without a prior.
        name : str, optional
            Overrides ``meta["name"]`` (older files did not store it).

        Raises
        ------
        ValueError
            ``meta`` is not a velocity model's state, or a key is missing.
        """
        from terragp.gp import GPRegressor

        kind = meta.get("estimator", "GPVelocityModel")
        if kind != "GPVelocityModel":
            raise ValueError(f"not a GPVelocityModel state (estimator {kind!r})")
        try:
            prior = None
            if "prior" in meta:
                prior = _velocity_from_state(_sub(arrays, "prior__"), meta["prior"])
            m = cls(str(name if name is not None else meta.get("name", "model")),
                    n_max=int(meta["n_max"]), n_hyper=int(meta["n_hyper"]),
                    maxiter=int(meta["maxiter"]), n_restarts=int(meta.get("n_restarts", 0)),
                    prior=prior, kernel=str(meta.get("kernel", "se")),
                    n_inducing=meta.get("n_inducing"))
            m.x_scaler_ = _Scaler(np.asarray(arrays["x_mean"], dtype=float),
                                  np.asarray(arrays["x_scale"], dtype=float))
            m.y_scaler_ = _Scaler(np.asarray(arrays["y_mean"], dtype=float),
                                  np.asarray(arrays["y_scale"], dtype=float))
            m.range_ = _RangeCheck(np.asarray(arrays["range_lo"], dtype=float),
                                   np.asarray(arrays["range_hi"], dtype=float),
                                   float(meta["range_margin"]))
            m.models_ = []
            for out in _VELOCITY_OUTPUTS:
                m.models_.append(GPRegressor.from_state(_sub(arrays, f"{out}__"),
                                                        meta["gp"][out]))
            m.noise_var_ = np.asarray(arrays["noise_var"], dtype=float)
            m.n_train_ = int(meta["n_train"])
        except KeyError as err:
            raise ValueError(f"incomplete velocity model state: missing {err}") from err
        return m

    def loo_mean(self) -> np.ndarray:
        """Leave-one-out predictive means (n_train, 2) at the training cases (in the order of
        ``train_index_``): RW eq. 5.12, ``mu_-i = y_i - alpha_i / [K_y^-1]_ii``, plus the
        prior's mean."""
        from scipy.linalg import solve_triangular

        from terragp.gp.sparse_regression import SparsePosterior, sparse_loo_mean

        Xs = self.models_[0].X_train_
        mean, _ = self._prior(Xs * self.x_scaler_.scale + self.x_scaler_.mean, 0)
        for k, reg in enumerate(self.models_):
            post = reg.outputs_[0].post
            if isinstance(post, SparsePosterior):  # under the sparse model's prior Q + s2 I
                o = reg.outputs_[0]
                mu = sparse_loo_mean(post, o.kernel, o.mean, Xs, reg.y_train_)
                mean[:, k] += mu * self.y_scaler_.scale[k] + self.y_scaler_.mean[k]
                continue
            Linv = solve_triangular(post.L, np.eye(post.L.shape[0]), lower=True)
            mu = reg.y_train_ - post.alpha / np.sum(Linv**2, axis=0)
            mean[:, k] += mu * self.y_scaler_.scale[k] + self.y_scaler_.mean[k]
        return mean

    def _prior(self, X: np.ndarray, n_var: int | None) -> tuple[np.ndarray, np.ndarray]:
        """The prior's mean (M, 2) and latent variance (n_var or M, 2); zeros without one."""
        m = X.shape[0] if n_var is None else n_var
        if self.prior is None:
            return np.zeros((X.shape[0], 2)), np.zeros((m, 2))
        if isinstance(self.prior, GPVelocityModel):
            return self.prior._latent(X, n_var)
        return np.asarray(self.prior.predict(X, check_range=False)), np.zeros((m, 2))

    def _latent(self, X: np.ndarray, n_var: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Mean (M, 2) and latent variance at the first ``n_var`` rows (all: None), prior
        included, without the observation noise."""
        mean, var = self._prior(X, n_var)
        Xs = self.x_scaler_(X)
        for k, reg in enumerate(self.models_):
            mu, vk = reg.predict_f(Xs, n_var=n_var, check_input=False)
            mean[:, k] += mu * self.y_scaler_.scale[k] + self.y_scaler_.mean[k]
            var[:, k] += vk * self.y_scaler_.scale[k] ** 2
        return mean, var

    def predict(self, X: np.ndarray, return_var: bool = False, check_range: bool = True
                ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Predict ``[v, omega]`` (M, 2); with ``return_var`` also the predictive variance of the
        observations (latent variance plus noise), (M, 2)."""
        X = _check_inputs(X)
        if check_range:
            self.range_.check(X, self.name)
        mean, var = self._latent(X, None if return_var else 0)
        if return_var:
            return mean, var + self.noise_var_
        return mean

    def predict_first_var(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means (M, 2) at every row and the predictive variance (2,) of the first row only: the
        streaming step needs the GP means at all sigma points and the variance at the mean.
        With a GP prior this costs one kernel row against each model's training cases."""
        mean, var = self._latent(np.asarray(X, dtype=float), 1)
        return mean, var[0] + self.noise_var_

    def predict_core(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same prediction through the core's ``GPRegressor.predict`` (slower; a check)."""
        X = _check_inputs(X)
        Xs = self.x_scaler_(X)
        if isinstance(self.prior, GPVelocityModel):
            mean, var = self.prior.predict_core(X)
            var = var - self.prior.noise_var_
        else:
            mean, var = self._prior(X, None)
        for k, m in enumerate(self.models_):
            mu, vk = m.predict(Xs, return_var=True)
            mean[:, k] += mu * self.y_scaler_.scale[k] + self.y_scaler_.mean[k]
            var[:, k] += vk * self.y_scaler_.scale[k] ** 2
        return mean, var + self.noise_var_


def _sub(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def _velocity_from_state(arrays: dict[str, np.ndarray], meta: dict
                         ) -> GPVelocityModel | KinematicVelocityModel:
    """A prior model from its state (a GP velocity model or the kinematic model)."""
    kind = meta.get("estimator")
    if kind == "KinematicVelocityModel":
        return KinematicVelocityModel(float(meta["track_width_m"]), str(meta.get("name",
                                                                                 "kinematic")))
    if kind == "GPVelocityModel":
        return GPVelocityModel.from_state(arrays, meta)
    raise ValueError(f"a velocity model's prior is a {kind!r}; expected GPVelocityModel or "
                     "KinematicVelocityModel")


def _noise_of(reg) -> float:
    """The fitted noise variance of a core GPRegressor (standardised units)."""
    return float(reg.noise_variance_)


class SVRVelocityModel:
    """Support-vector regressions of ``v`` and ``omega`` (RBF kernel; the paper's LibSVM
    baseline, seed 001 Sec. 5.2). No predictive variance: :meth:`predict` returns zeros for it."""

    def __init__(self, name: str = "model", n_max: int = 1500, C: float = 3.0,
                 epsilon: float = 0.05, random_state: RNGLike = 0) -> None:
        self.name = name
        self.n_max = int(n_max)
        self.C = C
        self.epsilon = epsilon
        self.random_state = random_state

    def fit(self, X: np.ndarray, Y: np.ndarray) -> SVRVelocityModel:
        from sklearn.svm import SVR

        X, Y = _check_xy(X, Y)
        if X.shape[0] < MIN_CASES:
            raise InputError(f"terrain {self.name!r} has {X.shape[0]} training cases; at least "
                             f"{MIN_CASES} are needed")
        gen = as_generator(self.random_state)
        idx = np.arange(X.shape[0])
        if idx.size > self.n_max:
            idx = np.sort(gen.choice(idx, self.n_max, replace=False))
        X, Y = X[idx], Y[idx]
        self.x_scaler_ = _Scaler.fit(X)
        self.y_scaler_ = _Scaler.fit(Y)
        self.range_ = _RangeCheck(X.min(axis=0), X.max(axis=0))
        Xs, Ys = self.x_scaler_(X), self.y_scaler_(Y)
        self.models_ = [SVR(kernel="rbf", C=self.C, epsilon=self.epsilon,
                            gamma="scale").fit(Xs, Ys[:, k]) for k in range(2)]
        return self

    def predict(self, X: np.ndarray, return_var: bool = False, check_range: bool = True):
        X = _check_inputs(X)
        if check_range:
            self.range_.check(X, self.name)
        Xs = self.x_scaler_(X)
        mean = (np.column_stack([m.predict(Xs) for m in self.models_]) * self.y_scaler_.scale
                + self.y_scaler_.mean)
        if return_var:
            return mean, np.zeros_like(mean)
        return mean


class KinematicVelocityModel:
    """The command-only kinematic baseline: the robot does exactly what it is told,
    ``v_t = (l_t + r_t) / 2``, ``omega_t = (r_t - l_t) / b``."""

    def __init__(self, track_width_m: float, name: str = "kinematic") -> None:
        if not track_width_m > 0:
            raise InputError(f"track_width_m must be positive, got {track_width_m}")
        self.track_width_m = float(track_width_m)
        self.name = name

    def fit(self, X: np.ndarray | None = None, Y: np.ndarray | None = None
            ) -> KinematicVelocityModel:
        return self

    def to_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """No arrays; ``estimator``, ``name`` and ``track_width_m`` as metadata."""
        return {}, {"estimator": "KinematicVelocityModel", "name": str(self.name),
                    "track_width_m": self.track_width_m}

    def predict(self, X: np.ndarray, return_var: bool = False, check_range: bool = True):
        X = _check_inputs(X)
        mean = np.column_stack([0.5 * (X[:, 1] + X[:, 3]),
                                (X[:, 3] - X[:, 1]) / self.track_width_m])
        if return_var:
            return mean, np.zeros_like(mean)
        return mean
