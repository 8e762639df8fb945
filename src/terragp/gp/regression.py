"""Exact Gaussian-process regression as a scikit-learn estimator (RW ch. 2 and 5).

:class:`GPRegressor` stores its constructor arguments unchanged and puts everything learned in
trailing-underscore attributes, so ``get_params``/``set_params``, ``sklearn.base.clone``,
``GridSearchCV``, ``cross_val_score`` and ``Pipeline`` work. It owns its state:
:meth:`~GPRegressor.to_state` gives plain arrays and JSON-able metadata (no pickle) and the
classmethod :meth:`~GPRegressor.from_state` rebuilds an estimator that predicts exactly what the
saved one did.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.utils.validation import check_is_fitted

from terragp._rng import as_generator
from terragp.errors import InputError
from terragp.gp import inference as inf
from terragp.gp import sparse_regression as sparse
from terragp.gp._estimator import (
    STATE_VERSION,
    check_kernel_mean,
    chunks,
    json_params,
    params_from_json,
)
from terragp.gp._optimize import maximise_lml
from terragp.gp._validation import (
    MAX_GP_TRAIN,
    check_finite_kernel,
    check_finite_prediction,
    check_regressor_state,
    check_same_length,
    check_X,
    check_y_regression,
    shapes_of,
)
from terragp.gp.kernels import Kernel
from terragp.gp.means import Mean

__all__ = ["GPRegressor", "RegressionOutput", "standardise_target"]


def standardise_target(y: np.ndarray, normalize: bool) -> tuple[np.ndarray, float, float]:
    """``(y - shift) / scale`` with the mean and sd of ``y`` when ``normalize`` (an sd of 0 counts
    as 1), else ``y`` as it is: the exact and the sparse fits standardise each output so."""
    shift, scale = 0.0, 1.0
    if normalize:
        shift = float(np.mean(y))
        scale = float(np.std(y)) or 1.0
    return (y - shift) / scale, shift, scale


@dataclass
class RegressionOutput:
    """One fitted output of a :class:`GPRegressor`: its hyperparameters and posterior."""

    kernel: Kernel
    mean: Mean
    noise_variance: float
    post: Any  # inf.ExactPosterior, or sparse.SparsePosterior with n_inducing
    y_shift: float
    y_scale: float


class GPRegressor(RegressorMixin, BaseEstimator):
    """Exact Gaussian-process regression (RW Alg. 2.1) with a prior mean function.

    Parameters
    ----------
    kernel : Kernel, optional
        Prior covariance; default ``ConstantKernel(1) * SquaredExponential(1)``.
    mean : Mean, optional
        Prior mean; default zero.
    noise_variance : float
        Gaussian observation-noise variance ``sigma_n^2`` (a hyperparameter, log space).
    noise_variance_bounds : (float, float) or "fixed"
    optimizer : "fmin_l_bfgs_b", callable or None
        Maximise the LML over kernel, noise and mean hyperparameters; ``None`` keeps them.
    n_restarts_optimizer : int
        Extra optimiser starts drawn log-uniformly within the bounds from ``random_state``.
    normalize_y : bool
        Standardise each output before fitting (predictions are transformed back).
    random_state : int, Generator or None
    n_inducing : int or None
        None (the default): the exact GP. An integer ``M``: the sparse VFE approximation of
        Titsias (2009) with ``M`` inducing inputs (:mod:`terragp.gp.sparse_regression`;
        O(N M^2), hyperparameters from its lower bound on the LML, which
        ``log_marginal_likelihood_value_`` then holds). ``M >= N`` uses every training input.
    inducing : {"kmeans++", "pivoted_cholesky"} or ndarray (M, D)
        How the sparse model's inducing inputs are chosen among the training inputs
        (:func:`terragp.gp.inducing.select_inducing`, seeded by ``random_state``), or the
        inducing inputs themselves.

    Notes
    -----
    A 2-D ``y`` (N, K) fits K independent models, each with its own hyperparameters.
    A sparse model loaded by :meth:`from_state` keeps only its statistics: its ``X_train_``
    and ``y_train_`` have no rows.
    """

    def __init__(self, kernel: Kernel | None = None, mean: Mean | None = None,
                 noise_variance: float = 1e-2,
                 noise_variance_bounds: tuple[float, float] | str = (1e-8, 1e3),
                 optimizer="fmin_l_bfgs_b", n_restarts_optimizer: int = 0,
                 normalize_y: bool = False, random_state=None, n_inducing: int | None = None,
                 inducing: str | np.ndarray = "kmeans++"):
        self.kernel = kernel
        self.mean = mean
        self.noise_variance = noise_variance
        self.noise_variance_bounds = noise_variance_bounds
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.normalize_y = normalize_y
        self.random_state = random_state
        self.n_inducing = n_inducing
        self.inducing = inducing

    # -- the objective -----------------------------------------------------------------------
    def _noise_free(self) -> bool:
        return not (isinstance(self.noise_variance_bounds, str)
                    and self.noise_variance_bounds == "fixed")

    def _split(self, theta, kernel, mean):
        nk = kernel.n_dims
        k = kernel.clone_with_theta(theta[:nk])
        i = nk
        noise = float(self.noise_variance)
        if self._noise_free():
            noise = float(np.exp(theta[i]))
            i += 1
        mu = clone(mean)
        mu.theta = theta[i:]
        return k, mu, noise

    def _lml(self, theta, kernel, mean, X, y, eval_gradient):
        k, mu, noise = self._split(theta, kernel, mean)
        post = inf.exact_posterior(k(X), y, mu(X), noise, overwrite_K=True)
        if not eval_gradient:
            return post.lml, None
        g = inf.exact_lml_gradient(post, k.gradient(X), mu.gradient(X), self._noise_free())
        return post.lml, g

    def _theta0_bounds(self, kernel, mean):
        th = [kernel.theta]
        bd = [kernel.bounds]
        if self._noise_free():
            if self.noise_variance <= 0:
                raise InputError("noise_variance must be positive (it is optimised in log "
                                 "space); use noise_variance_bounds='fixed' with a tiny value "
                                 "for noise-free data")
            th.append(np.log([float(self.noise_variance)]))
            bd.append(np.log(np.atleast_2d(self.noise_variance_bounds)))
        th.append(mean.theta)
        bd.append(mean.bounds)
        return np.concatenate(th), np.vstack(bd)

    # -- API ---------------------------------------------------------------------------------
    def fit(self, X, y) -> GPRegressor:
        """Fit the GP regression to ``X`` (N, D) and ``y`` (N,) or (N, K)."""
        X = check_X(X)
        y = check_y_regression(y)
        check_same_length(X, y)
        if float(self.noise_variance) < 0:
            raise InputError(f"noise_variance must be >= 0, got {self.noise_variance}")
        Y = y[:, None] if y.ndim == 1 else y
        kernel0, mean0 = check_kernel_mean(self.kernel, self.mean)
        rng = as_generator(self.random_state)
        if self.n_inducing is not None:  # sparse (VFE) branch: gp/sparse_regression.py
            return self._set_fitted(X, y, sparse.fit_outputs(self, X, Y, kernel0, mean0, rng))
        outputs = []
        for j in range(Y.shape[1]):
            yj = Y[:, j]
            yn, shift, scale = standardise_target(yj, self.normalize_y)
            kernel, mean = clone(kernel0), clone(mean0)
            theta0, bounds = self._theta0_bounds(kernel, mean)
            if self.optimizer is not None and theta0.size > 0:
                if j == 0:  # inputs that overflow the kernel: say so before optimising
                    with np.errstate(over="ignore", invalid="ignore"):  # (fixed theta: K below)
                        check_finite_kernel(kernel(X), X)
                def objective(t: np.ndarray, yn: np.ndarray = yn, kernel: Kernel = kernel,
                              mean: Mean = mean) -> tuple[float, np.ndarray]:
                    return self._lml(t, kernel, mean, X, yn, True)

                # an overflow at a trial theta is a non-finite LML, which the objective
                # turns into +inf (the optimiser moves away): no numpy warning for it
                with np.errstate(over="ignore", invalid="ignore"):
                    theta, _ = maximise_lml(objective, theta0, bounds, self.optimizer,
                                            self.n_restarts_optimizer, rng)
            else:
                theta = theta0
            k, mu, noise = self._split(theta, kernel, mean)
            with np.errstate(over="ignore", invalid="ignore"):
                K = k(X)
            check_finite_kernel(K, X)
            post = inf.exact_posterior(K, yn, mu(X), noise, overwrite_K=True)
            outputs.append(RegressionOutput(k, mu, noise, post, shift, scale))
        return self._set_fitted(X, y, outputs)

    def _set_fitted(self, X: np.ndarray, y: np.ndarray, outputs: list[RegressionOutput]
                    ) -> GPRegressor:
        self.X_train_ = X
        self.y_train_ = y
        self.outputs_ = outputs
        self.n_features_in_ = X.shape[1]
        self.kernel_ = outputs[0].kernel
        self.mean_ = outputs[0].mean
        self.noise_variance_ = outputs[0].noise_variance
        lmls = [o.post.lml for o in outputs]
        self.log_marginal_likelihood_value_ = lmls[0] if len(lmls) == 1 else float(np.sum(lmls))
        return self

    def update(self, X, y) -> GPRegressor:
        """Add labelled points ``X`` (k, D), ``y`` (k,) or (k, K) to the fitted model.

        A sparse model (``n_inducing``) adds the cases to its sufficient statistics (a rank-k
        update of the M x M ``K_uf K_fu``, O(k M^2 + M^3)) with the same inducing inputs and
        output standardisation: it then equals a fit on the union with these hyperparameters
        and inducing inputs. An exact model:

        Hyperparameters stay as fitted; each output's Cholesky factor of ``K + noise I`` is
        extended by a block (rank-k) step, O(N^2 k), instead of refactorised (O(N^3))
        (:func:`~terragp.gp.inference.exact_posterior_append`). The result equals a refit on
        the union with ``optimizer=None`` and the fitted hyperparameters (to rounding;
        ``normalize_y`` recomputes the normalisation on the union, as such a refit does).

        Returns
        -------
        GPRegressor
            ``self``, updated.

        Raises
        ------
        InputError
            Inputs of the wrong shape or number of outputs, or a union over ``MAX_GP_TRAIN``
            points (its saved state could not be loaded).
        """
        if self.n_inducing is not None:  # -- sparse (gp/sparse_regression.py)
            return sparse.update_estimator(self, X, y)
        check_is_fitted(self, "outputs_", msg="This GPRegressor is not fitted yet: call "
                        "fit(X, y) before update")
        X = check_X(X, n_features=self.n_features_in_)
        y = check_y_regression(y)
        check_same_length(X, y)
        if y.ndim != self.y_train_.ndim or (y.ndim == 2 and y.shape[1] != self.y_train_.shape[1]):
            raise InputError(f"y must have the shape of the training targets (n, "
                             f"{'' if self.y_train_.ndim == 1 else self.y_train_.shape[1]}), "
                             f"got {y.shape}")
        n_all = self.X_train_.shape[0] + X.shape[0]
        if n_all > MAX_GP_TRAIN:
            raise InputError(f"the updated GPRegressor would hold {n_all} training points, over "
                             f"the limit of {MAX_GP_TRAIN}")
        if not all(isinstance(o.post, inf.ExactPosterior) for o in self.outputs_):
            raise InputError("update() adds points to exact models only")
        X_all = np.vstack([self.X_train_, X])
        y_all = np.concatenate([self.y_train_, y])
        Y = y_all[:, None] if y_all.ndim == 1 else y_all
        outputs = []
        for j, o in enumerate(self.outputs_):
            shift, scale = o.y_shift, o.y_scale
            if self.normalize_y:  # as fit does, on the union
                shift = float(np.mean(Y[:, j]))
                scale = float(np.std(Y[:, j])) or 1.0
            with np.errstate(over="ignore", invalid="ignore"):
                K12 = o.kernel(self.X_train_, X)
                K22 = o.kernel(X)
            check_finite_kernel(K22, X)
            check_finite_kernel(K12, X)
            post = inf.exact_posterior_append(o.post, K12, K22, (Y[:, j] - shift) / scale,
                                              o.mean(X_all))
            outputs.append(RegressionOutput(o.kernel, o.mean, o.noise_variance, post, shift,
                                            scale))
        self.X_train_, self.y_train_, self.outputs_ = X_all, y_all, outputs
        lmls = [o.post.lml for o in outputs]
        self.log_marginal_likelihood_value_ = lmls[0] if len(lmls) == 1 else float(np.sum(lmls))
        return self

    def predict(self, X, return_std: bool = False, return_var: bool = False,
                include_noise: bool = False):
        """Predictive mean, optionally with standard deviation or variance of the latent ``f*``.

        ``include_noise=True`` adds the observation-noise variance (predicting ``y*``).
        Shapes: (M,) for a 1-D training ``y``, else (M, K).
        """
        check_is_fitted(self, "outputs_", msg="This GPRegressor is not fitted yet: call "
                        "fit(X, y) before predict")
        X = check_X(X, n_features=self.n_features_in_)
        m = X.shape[0]
        K = len(self.outputs_)
        want_var = return_std or return_var
        mean = np.empty((m, K))
        var = np.empty((m, K) if want_var else (m, 0))
        for j, o in enumerate(self.outputs_):
            for sl in chunks(m):
                Xs = X[sl]
                with np.errstate(over="ignore", invalid="ignore"):  # checked below
                    if isinstance(o.post, sparse.SparsePosterior):
                        mu, vs = sparse.sparse_predict(o.post, o.kernel, o.mean, Xs,
                                                       None if want_var else 0)
                        v = vs if want_var else None
                    else:
                        mu, v = inf.exact_predict(o.post, o.kernel(self.X_train_, Xs),
                                                  o.kernel.diag(Xs), o.mean(Xs),
                                                  want_var=want_var)
                mean[sl, j] = mu * o.y_scale + o.y_shift
                if v is not None:
                    if include_noise:
                        v = v + o.noise_variance
                    var[sl, j] = v * o.y_scale ** 2
        check_finite_prediction(X, mean, var, what="predictive mean or variance")
        if self.y_train_.ndim == 1:
            mean = mean[:, 0]
            var = var[:, 0] if want_var else var
        if return_std and return_var:
            raise ValueError("ask for return_std or return_var, not both")
        if return_std:
            return mean, np.sqrt(var)
        if return_var:
            return mean, var
        return mean

    def predict_f(self, X: np.ndarray, n_var: int | None = None, output: int = 0,
                  check_input: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Latent mean of one output at every row of ``X`` and its variance at the first rows.

        The streaming hot path (RW Alg. 2.1, lines 4-6): the variance costs one triangular
        solve per point (:func:`~terragp.gp.inference.exact_latent_variance`), so ask for it
        only where it is needed (``n_var``: a UKF needs it at the first sigma point, the mean).

        Parameters
        ----------
        X : ndarray (M, D)
        n_var : int, optional
            Variance at the first ``n_var`` rows (default all).
        output : int
            Which output of a multi-output fit.
        check_input : bool
            Validate ``X`` (False: the caller guarantees a finite (M, D) float array).

        Returns
        -------
        mean : ndarray (M,)
        var : ndarray (n_var,)
            Latent variance (no observation noise), in the units of ``y``.
        """
        if not check_input:  # the hot path: nothing added to it
            return self._predict_f(X, n_var, output)
        check_is_fitted(self, "outputs_")
        X = check_X(X, n_features=self.n_features_in_)
        with np.errstate(over="ignore", invalid="ignore"):  # checked below
            mu, var = self._predict_f(X, n_var, output)
        check_finite_prediction(X, mu, var, what="latent mean or variance")
        return mu, var

    def _predict_f(self, X: np.ndarray, n_var: int | None, output: int
                   ) -> tuple[np.ndarray, np.ndarray]:
        o = self.outputs_[output]
        if isinstance(o.post, sparse.SparsePosterior):  # O(M) per mean, O(M^2) per variance
            mu, var = sparse.sparse_predict(o.post, o.kernel, o.mean, X, n_var)
            return mu * o.y_scale + o.y_shift, var * o.y_scale ** 2
        Ks = o.kernel(self.X_train_, X)  # [N, M]
        mu = o.mean(X) + Ks.T @ o.post.alpha  # RW Alg. 2.1, line 4
        m = X.shape[0] if n_var is None else int(n_var)
        var = inf.exact_latent_variance(o.post, Ks[:, :m], o.kernel.diag(X[:m]))  # lines 5-6
        return mu * o.y_scale + o.y_shift, var * o.y_scale ** 2

    def to_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The fitted regressor as plain arrays and JSON-able metadata (no pickle).

        Factorisations are not stored: :meth:`from_state` recomputes them (one Cholesky per
        output), which keeps files small and makes a tampered factor impossible.
        """
        if not hasattr(self, "outputs_"):
            raise ValueError("the GPRegressor is not fitted: nothing to save")
        if self.n_inducing is not None:  # sparse: inducing inputs and statistics, no data
            return sparse.state_of(self)
        arrays = {"X_train": self.X_train_, "y_train": self.y_train_}
        outs = []
        for j, o in enumerate(self.outputs_):
            arrays[f"alpha_{j}"] = o.post.alpha
            outs.append({"kernel": o.kernel.to_spec(), "mean": o.mean.to_spec(),
                         "noise_variance": o.noise_variance, "y_shift": o.y_shift,
                         "y_scale": o.y_scale, "lml": o.post.lml})
        params = {k: v for k, v in json_params(self).items()
                  if k not in ("n_inducing", "inducing")}  # exact files as before
        meta = {"estimator": "GPRegressor", "state_version": STATE_VERSION, "outputs": outs,
                "params": params, "y_2d": bool(self.y_train_.ndim == 2)}
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> GPRegressor:
        """Rebuild a fitted regressor from :meth:`to_state` output (nothing is executed).

        Raises
        ------
        InputError
            (a ValueError) A state that is not a regressor's, of another version, with a
            hyperparameter that is not finite or out of range, arrays of the wrong shapes or
            with non-finite values, or more than ``MAX_GP_TRAIN`` training points.
        """
        if isinstance(meta, dict) and meta.get("sparse"):  # gp/sparse_regression.py
            return sparse.from_state(cls, arrays, meta)
        check_regressor_state(shapes_of(arrays), meta)
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise InputError(f"GP state arrays: {name!r} holds NaN or infinite values")
        est = cls(**params_from_json(meta))
        X = np.asarray(arrays["X_train"], dtype=float)
        y = np.asarray(arrays["y_train"], dtype=float)
        est.X_train_, est.y_train_ = X, y
        est.n_features_in_ = X.shape[1]
        outs = []
        Y = y[:, None] if y.ndim == 1 else y
        for j, spec in enumerate(meta["outputs"]):
            k = Kernel.from_spec(spec["kernel"])
            mu = Mean.from_spec(spec["mean"])
            noise = float(spec["noise_variance"])
            yn = (Y[:, j] - spec["y_shift"]) / spec["y_scale"]
            post = inf.exact_posterior(k(X), yn, mu(X), noise, overwrite_K=True)
            outs.append(RegressionOutput(k, mu, noise, post, float(spec["y_shift"]),
                                         float(spec["y_scale"])))
        est.outputs_ = outs
        est.kernel_, est.mean_ = outs[0].kernel, outs[0].mean
        est.noise_variance_ = outs[0].noise_variance
        est.log_marginal_likelihood_value_ = (outs[0].post.lml if len(outs) == 1
                                              else float(sum(o.post.lml for o in outs)))
        return est

    def log_marginal_likelihood(self, theta=None, eval_gradient: bool = False):
        """LML (and gradient) of the first output at ``theta`` (default: the fitted one).

        ``theta`` is ``[kernel.theta, log noise_variance (if free), mean.theta]``.
        """
        check_is_fitted(self, "outputs_")
        o = self.outputs_[0]
        if theta is None:
            if not eval_gradient:
                return o.post.lml
            noise = [np.log(o.noise_variance)] if self._noise_free() else []
            theta = np.concatenate([o.kernel.theta, noise, o.mean.theta])
        y = self.y_train_ if self.y_train_.ndim == 1 else self.y_train_[:, 0]
        y = (y - o.y_shift) / o.y_scale
        if isinstance(o.post, sparse.SparsePosterior):  # the VFE bound and its gradient
            lml, g = sparse.bound(self, np.asarray(theta, float), o, self.X_train_, y)
            return (lml, g) if eval_gradient else lml
        lml, g = self._lml(np.asarray(theta, float), o.kernel, o.mean, self.X_train_, y,
                           eval_gradient)
        return (lml, g) if eval_gradient else lml
