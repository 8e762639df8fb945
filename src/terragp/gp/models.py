"""scikit-learn-style estimators over the functional GP core.

:class:`GPRegressor` (exact regression, RW ch. 2 and 5) and :class:`GPClassifier` (Laplace
binary, RW Alg. 3.1/3.2/5.1, and multi-class with the softmax, RW Alg. 3.3/3.4) store their
constructor arguments unchanged and put everything learned in trailing-underscore attributes, so
``get_params``/``set_params``, ``sklearn.base.clone``, ``GridSearchCV``, ``cross_val_score`` and
``Pipeline`` work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin, clone
from sklearn.utils.validation import check_is_fitted

from terragp._rng import as_generator
from terragp.errors import InputError
from terragp.gp import inference as inf
from terragp.gp._optimize import maximise_lml
from terragp.gp._validation import check_same_length, check_X, check_y_regression
from terragp.gp.kernels import ConstantKernel, Kernel, SquaredExponential
from terragp.gp.likelihoods import get_likelihood
from terragp.gp.means import Mean, ZeroMean

__all__ = ["GPRegressor", "GPClassifier"]

_PREDICT_CHUNK = 4096  # test points per block: bounds the K(X, X*) temporaries


def _default_kernel() -> Kernel:
    return ConstantKernel(1.0) * SquaredExponential(1.0)


def _check_kernel_mean(kernel, mean) -> tuple[Kernel, Mean]:
    k = _default_kernel() if kernel is None else clone(kernel)
    mu = ZeroMean() if mean is None else clone(mean)
    if not isinstance(k, Kernel):
        raise TypeError(f"kernel must be a terragp.gp.kernels.Kernel, got {type(kernel).__name__}"
                        " (scikit-learn kernels are not accepted: use the terragp equivalents)")
    if not isinstance(mu, Mean):
        raise TypeError(f"mean must be a terragp.gp.means.Mean, got {type(mean).__name__}")
    return k, mu


def _chunks(m: int):
    for i in range(0, m, _PREDICT_CHUNK):
        yield slice(i, min(m, i + _PREDICT_CHUNK))


# ============================================================================================
# Regression
# ============================================================================================
@dataclass
class _RegressionOutput:
    kernel: Kernel
    mean: Mean
    noise_variance: float
    post: inf.ExactPosterior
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

    Notes
    -----
    A 2-D ``y`` (N, K) fits K independent models, each with its own hyperparameters.
    """

    def __init__(self, kernel: Kernel | None = None, mean: Mean | None = None,
                 noise_variance: float = 1e-2,
                 noise_variance_bounds: tuple[float, float] | str = (1e-8, 1e3),
                 optimizer="fmin_l_bfgs_b", n_restarts_optimizer: int = 0,
                 normalize_y: bool = False, random_state=None):
        self.kernel = kernel
        self.mean = mean
        self.noise_variance = noise_variance
        self.noise_variance_bounds = noise_variance_bounds
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.normalize_y = normalize_y
        self.random_state = random_state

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
        self._y_2d = y.ndim == 2
        Y = y[:, None] if y.ndim == 1 else y
        kernel0, mean0 = _check_kernel_mean(self.kernel, self.mean)
        rng = as_generator(self.random_state)
        outputs = []
        for j in range(Y.shape[1]):
            yj = Y[:, j]
            shift, scale = 0.0, 1.0
            if self.normalize_y:
                shift = float(np.mean(yj))
                scale = float(np.std(yj)) or 1.0
            yn = (yj - shift) / scale
            kernel, mean = clone(kernel0), clone(mean0)
            theta0, bounds = self._theta0_bounds(kernel, mean)
            if self.optimizer is not None and theta0.size > 0:
                theta, _ = maximise_lml(
                    lambda t, yn=yn, kernel=kernel, mean=mean: self._lml(t, kernel, mean, X, yn,
                                                                         True),
                    theta0, bounds, self.optimizer, self.n_restarts_optimizer, rng)
            else:
                theta = theta0
            k, mu, noise = self._split(theta, kernel, mean)
            post = inf.exact_posterior(k(X), yn, mu(X), noise, overwrite_K=True)
            outputs.append(_RegressionOutput(k, mu, noise, post, shift, scale))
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
        mean = np.empty((m, K))
        var = np.empty((m, K)) if (return_std or return_var) else None
        for j, o in enumerate(self.outputs_):
            for sl in _chunks(m):
                Xs = X[sl]
                mu, v = inf.exact_predict(o.post, o.kernel(self.X_train_, Xs), o.kernel.diag(Xs),
                                          o.mean(Xs), want_var=var is not None)
                mean[sl, j] = mu * o.y_scale + o.y_shift
                if var is not None:
                    if include_noise:
                        v = v + o.noise_variance
                    var[sl, j] = v * o.y_scale ** 2
        if not self._y_2d:
            mean = mean[:, 0]
            var = None if var is None else var[:, 0]
        if return_std and return_var:
            raise ValueError("ask for return_std or return_var, not both")
        if return_std:
            return mean, np.sqrt(var)
        if return_var:
            return mean, var
        return mean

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
        lml, g = self._lml(np.asarray(theta, float), o.kernel, o.mean, self.X_train_, y,
                           eval_gradient)
        return (lml, g) if eval_gradient else lml


# ============================================================================================
# Classification
# ============================================================================================
class GPClassifier(ClassifierMixin, BaseEstimator):
    """Gaussian-process classification with the Laplace approximation and a prior mean.

    Two classes: binary Laplace (RW Alg. 3.1, 3.2, 5.1) with a logistic or probit likelihood,
    positive class ``classes_[1]``. Three or more: multi-class Laplace with the softmax (RW Alg.
    3.3, 3.4), one latent function per class sharing the kernel and mean.

    Parameters
    ----------
    kernel : Kernel, optional
        Default ``ConstantKernel(1) * SquaredExponential(1)``.
    mean : Mean, optional
        Default zero. Seed 000 uses ``LogMean``.
    likelihood : "logistic", "probit" or Likelihood
        Binary only (the multi-class likelihood is the softmax).
    optimizer : "fmin_l_bfgs_b", callable or None
        Maximise the Laplace LML over kernel and mean hyperparameters; ``None`` keeps them.
    n_restarts_optimizer : int
    max_iter_newton : int
        Newton iteration cap of the mode search (a warning when reached).
    newton_tol : float
        Newton stops when the objective improves by less than this.
    solver : "auto", "cholesky" or "cg"
        Binary Newton systems: a Cholesky per step or conjugate gradients (see
        :mod:`terragp.gp.inference`). The mode is factorised once either way.
    proba_method : "auto", "quadrature", "probit_approx", "mc" or "qmc"
        Class probabilities: binary default ``"quadrature"`` (the exact 1-D integral, seed 000);
        multi-class default ``"mc"`` (seeded Monte Carlo, seed 001), or ``"qmc"``.
    n_samples : int
        Monte Carlo draws per test point (multi-class ``"mc"``).
    warm_start : bool
        Start Newton from the previous fit's mode when refitting on the same number of points.
    random_state : int, Generator or None
        Seeds optimiser restarts and Monte Carlo probabilities.
    """

    def __init__(self, kernel: Kernel | None = None, mean: Mean | None = None,
                 likelihood="logistic", optimizer="fmin_l_bfgs_b", n_restarts_optimizer: int = 0,
                 max_iter_newton: int = 100, newton_tol: float = 1e-10, solver: str = "auto",
                 proba_method: str = "auto", n_samples: int = 2000, warm_start: bool = False,
                 random_state=None):
        self.kernel = kernel
        self.mean = mean
        self.likelihood = likelihood
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.max_iter_newton = max_iter_newton
        self.newton_tol = newton_tol
        self.solver = solver
        self.proba_method = proba_method
        self.n_samples = n_samples
        self.warm_start = warm_start
        self.random_state = random_state

    # -- internals ---------------------------------------------------------------------------
    @property
    def _multiclass(self) -> bool:
        return len(self.classes_) > 2

    def _split(self, theta, kernel, mean):
        nk = kernel.n_dims
        k = kernel.clone_with_theta(theta[:nk])
        mu = clone(mean)
        mu.theta = theta[nk:]
        return k, mu

    def _posterior(self, K, m, a0):
        if self._multiclass:
            M = np.repeat(m[:, None], self._Y.shape[1], axis=1)
            return inf.laplace_multiclass(K, self._Y, M, a0=a0, tol=self.newton_tol,
                                          max_iter=self.max_iter_newton)
        return inf.laplace_binary(K, self._y, m, self._lik, a0=a0, tol=self.newton_tol,
                                  max_iter=self.max_iter_newton, solver=self.solver)

    def _lml(self, theta, kernel, mean, X, eval_gradient, state):
        k, mu = self._split(theta, kernel, mean)
        K = k(X)
        post = self._posterior(K, mu(X), state.get("a"))
        state["a"] = post.a
        if not eval_gradient:
            return post.lml, None
        if self._multiclass:
            g = inf.laplace_multiclass_lml_gradient(post, K, self._Y, k.gradient(X),
                                                    mu.gradient(X))
        else:
            g = inf.laplace_binary_lml_gradient(post, K, k.gradient(X), mu.gradient(X))
        return post.lml, g

    # -- API ---------------------------------------------------------------------------------
    def fit(self, X, y) -> GPClassifier:
        """Fit to ``X`` (N, D) and labels ``y`` (N,) with at least two classes."""
        X = check_X(X)
        y = np.asarray(y)
        if y.ndim != 1:
            raise InputError(f"y must be a 1-D array of class labels, got shape {y.shape}")
        check_same_length(X, y)
        if y.dtype.kind == "f" and not np.all(np.isfinite(y)):
            raise InputError("y contains NaN or infinite labels; remove those samples first")
        self.classes_, yi = np.unique(y, return_inverse=True)
        if len(self.classes_) < 2:
            raise InputError(f"GPClassifier needs samples of at least two classes; y holds only "
                             f"{self.classes_.tolist()}")
        if self.proba_method not in ("auto", "quadrature", "probit_approx", "mc", "qmc"):
            raise ValueError(f"unknown proba_method {self.proba_method!r}")
        if self._multiclass:
            self._Y = np.eye(len(self.classes_))[yi]
        else:
            self._y = np.where(yi == 1, 1.0, -1.0)
            self._lik = get_likelihood(self.likelihood)
        kernel, mean = _check_kernel_mean(self.kernel, self.mean)
        rng = as_generator(self.random_state)
        state: dict = {}
        a_shape = (X.shape[0], len(self.classes_)) if self._multiclass else (X.shape[0],)
        if (self.warm_start and hasattr(self, "posterior_")
                and self.posterior_.a.shape == a_shape):
            state["a"] = self.posterior_.a
        theta0 = np.concatenate([kernel.theta, mean.theta])
        bounds = np.vstack([kernel.bounds, mean.bounds])
        if self.optimizer is not None and theta0.size > 0:
            theta, _ = maximise_lml(lambda t: self._lml(t, kernel, mean, X, True, state),
                                    theta0, bounds, self.optimizer, self.n_restarts_optimizer,
                                    rng)
        else:
            theta = theta0
        self.kernel_, self.mean_ = self._split(theta, kernel, mean)
        K = self.kernel_(X)
        self.posterior_ = self._posterior(K, self.mean_(X), state.get("a"))
        del K
        self.X_train_ = X
        self.n_features_in_ = X.shape[1]
        self.log_marginal_likelihood_value_ = self.posterior_.lml
        self.n_newton_ = self.posterior_.n_newton
        self._proba_rng = as_generator(self.random_state if self.random_state is not None else 0)
        return self

    def _check_fitted(self, X):
        check_is_fitted(self, "posterior_", msg="This GPClassifier is not fitted yet: call "
                        "fit(X, y) before predicting")
        return check_X(X, n_features=self.n_features_in_)

    def latent_mean_and_variance(self, X):
        """Latent predictive mean and variance (binary: (M,), (M,); multi-class: (M, C),
        (M, C, C) covariances)."""
        X = self._check_fitted(X)
        m = X.shape[0]
        if self._multiclass:
            C = len(self.classes_)
            mean, cov = np.empty((m, C)), np.empty((m, C, C))
            for sl in _chunks(m):
                Xs = X[sl]
                Ms = np.repeat(self.mean_(Xs)[:, None], C, axis=1)
                mean[sl], cov[sl] = inf.laplace_multiclass_predict(
                    self.posterior_, self.kernel_(self.X_train_, Xs), self.kernel_.diag(Xs), Ms)
            return mean, cov
        mean, var = np.empty(m), np.empty(m)
        for sl in _chunks(m):
            Xs = X[sl]
            mean[sl], var[sl] = inf.laplace_binary_predict(
                self.posterior_, self.kernel_(self.X_train_, Xs), self.kernel_.diag(Xs),
                self.mean_(Xs))
        return mean, var

    def predict_proba(self, X):
        """Class probabilities (M, n_classes), columns in ``classes_`` order."""
        mean, var = self.latent_mean_and_variance(X)
        method = self.proba_method
        if self._multiclass:
            method = "mc" if method == "auto" else method
            if method not in ("mc", "qmc"):
                raise ValueError(f"proba_method {method!r} is for binary problems; use 'mc' or "
                                 "'qmc' with three or more classes")
            return inf.multiclass_proba(mean, var, method=method, n_samples=self.n_samples,
                                        rng=self._proba_rng)
        method = "quadrature" if method == "auto" else method
        if method not in ("quadrature", "probit_approx"):
            raise ValueError(f"proba_method {method!r} is for multi-class problems; use "
                             "'quadrature' or 'probit_approx' with two classes")
        p = self._lik.predict_proba(mean, var, method=method)
        return np.column_stack([1.0 - p, p])

    def predict(self, X):
        """Most probable class (binary: the sign of the latent mean, RW sec. 3.4)."""
        X = self._check_fitted(X)
        if not self._multiclass:
            mean, _ = self.latent_mean_and_variance(X)
            return self.classes_[(mean > 0).astype(int)]
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def log_marginal_likelihood(self, theta=None, eval_gradient: bool = False):
        """Laplace LML (and gradient) at ``theta = [kernel.theta, mean.theta]``."""
        check_is_fitted(self, "posterior_")
        if theta is None and not eval_gradient:
            return self.log_marginal_likelihood_value_
        if theta is None:
            theta = np.concatenate([self.kernel_.theta, self.mean_.theta])
        lml, g = self._lml(np.asarray(theta, float), self.kernel_, self.mean_, self.X_train_,
                           eval_gradient, {"a": self.posterior_.a})
        return (lml, g) if eval_gradient else lml
