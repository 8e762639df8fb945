"""Gaussian-process classification with the Laplace approximation as a scikit-learn estimator.

:class:`GPClassifier`: binary Laplace (RW Alg. 3.1/3.2/5.1) and multi-class with the softmax (RW
Alg. 3.3/3.4). Constructor arguments are stored unchanged, everything learned goes in
trailing-underscore attributes, ``predict_proba`` is a pure function of ``X`` and the fitted
state, and the estimator owns its state (:meth:`~GPClassifier.to_state`,
:meth:`~GPClassifier.from_state`): a loaded model predicts exactly what the saved one did.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.utils.validation import check_is_fitted

from terragp._rng import as_generator
from terragp.errors import InputError
from terragp.gp import inference as inf
from terragp.gp import sparse_classification as _sparse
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
    check_classifier_state,
    check_finite_kernel,
    check_finite_prediction,
    check_same_length,
    check_X,
    check_y_classification,
    shapes_of,
)
from terragp.gp.kernels import Kernel
from terragp.gp.likelihoods import Likelihood, get_likelihood
from terragp.gp.means import Mean

__all__ = ["GPClassifier"]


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
    proba_method : "auto", "quadrature", "probit_approx", "mc", "qmc" or "gauss_hermite"
        Class probabilities: binary default ``"quadrature"`` (the exact 1-D integral, seed 000);
        multi-class default ``"mc"`` (seeded Monte Carlo, seed 001), or ``"qmc"``, or
        ``"gauss_hermite"`` (deterministic, 20 nodes per dimension of the ``C - 1`` dimensions
        the softmax sees, :mod:`terragp.gp.softmax_quadrature`; issue 12).
    n_samples : int
        Monte Carlo draws per test point (multi-class ``"mc"``).
    warm_start : bool
        Start Newton from the previous fit's mode when refitting on the same number of points.
    random_state : int, Generator or None
        Seeds optimiser restarts, Monte Carlo probabilities and the k-means++ inducing inputs.
    n_inducing : int or None
        ``None`` (default): the exact Laplace model. An integer ``m >= 1``: the sparse FITC prior
        under Laplace with ``min(m, N)`` inducing inputs chosen among the training inputs and
        kept fixed while the hyperparameters are fitted (:mod:`terragp.gp.sparse_inference`;
        O(N m^2) time, O(N m) memory; ``m >= N`` gives the exact model).
    inducing : "kmeans++" or "pivoted_cholesky"
        How the inducing inputs are chosen (:func:`terragp.gp.inducing.select_inducing`; the
        pivoted Cholesky uses the initial kernel).
    """

    posterior_: inf.LaplacePosterior | inf.MulticlassPosterior

    def __init__(self, kernel: Kernel | None = None, mean: Mean | None = None,
                 likelihood="logistic", optimizer="fmin_l_bfgs_b", n_restarts_optimizer: int = 0,
                 max_iter_newton: int = 100, newton_tol: float = 1e-10, solver: str = "auto",
                 proba_method: str = "auto", n_samples: int = 2000, warm_start: bool = False,
                 random_state=None, n_inducing: int | None = None, inducing: str = "kmeans++"):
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
        # -- sparse (issue 12): n_inducing / inducing ----------------------------------------
        self.n_inducing = n_inducing
        self.inducing = inducing

    # -- internals ---------------------------------------------------------------------------
    @property
    def _multiclass(self) -> bool:
        return len(self.classes_) > 2

    @property
    def _is_sparse(self) -> bool:
        return getattr(self, "inducing_inputs_", None) is not None

    def _split(self, theta, kernel, mean):
        nk = kernel.n_dims
        k = kernel.clone_with_theta(theta[:nk])
        mu = clone(mean)
        mu.theta = theta[nk:]
        return k, mu

    def _posterior(self, K, m, a0):
        if self._multiclass:
            M = np.repeat(m[:, None], self.y_train_.shape[1], axis=1)
            return inf.laplace_multiclass(K, self.y_train_, M, a0=a0, tol=self.newton_tol,
                                          max_iter=self.max_iter_newton)
        return inf.laplace_binary(K, self.y_train_, m, self.likelihood_, a0=a0,
                                  tol=self.newton_tol, max_iter=self.max_iter_newton,
                                  solver=self.solver)

    def _lml(self, theta, kernel, mean, X, eval_gradient, state):
        k, mu = self._split(theta, kernel, mean)
        if eval_gradient and not self._multiclass:
            # K and its derivative terms in one evaluation (a length scale's r^2 / l^2 is
            # kept from K's exponent instead of a second kernel evaluation)
            K, terms = k.value_and_gradient(X)
        else:
            K, terms = k(X), None
        post = self._posterior(K, mu(X), state.get("a"))
        state["a"] = post.a
        if not eval_gradient:
            return post.lml, None
        if self._multiclass:
            g = inf.laplace_multiclass_lml_gradient(post, K, self.y_train_, k.gradient(X),
                                                    mu.gradient(X))
        else:
            assert terms is not None
            g = inf.laplace_binary_lml_gradient(post, K, terms, mu.gradient(X),
                                                overwrite_L=True)
        return post.lml, g

    # -- API ---------------------------------------------------------------------------------
    def fit(self, X, y) -> GPClassifier:
        """Fit to ``X`` (N, D) and labels ``y`` (N,) with at least two classes."""
        X = check_X(X)
        y = check_y_classification(y)
        check_same_length(X, y)
        self.classes_, yi = np.unique(y, return_inverse=True)
        if len(self.classes_) < 2:
            raise InputError(f"GPClassifier needs samples of at least two classes; y holds only "
                             f"{self.classes_.tolist()}")
        if self.proba_method not in ("auto", "quadrature", "probit_approx", "mc", "qmc",
                                     "gauss_hermite"):
            raise ValueError(f"unknown proba_method {self.proba_method!r}")
        self.likelihood_: Likelihood | None = None
        if self._multiclass:
            self.y_train_ = np.eye(len(self.classes_))[yi]
        else:
            self.y_train_ = np.where(yi == 1, 1.0, -1.0)
            self.likelihood_ = get_likelihood(self.likelihood)
        kernel, mean = check_kernel_mean(self.kernel, self.mean)
        rng = as_generator(self.random_state)
        if self.n_inducing is not None:  # -- sparse (issue 12)
            _sparse.check_sparse_params(self.n_inducing, self.inducing)
            _sparse.fit_sparse(self, X, kernel, mean, rng)
            self.proba_seed_ = self._proba_seed(rng)
            return self
        self.inducing_inputs_ = None
        state: dict = {}
        a_shape = (X.shape[0], len(self.classes_)) if self._multiclass else (X.shape[0],)
        if (self.warm_start and hasattr(self, "posterior_")
                and self.posterior_.a.shape == a_shape):
            state["a"] = self.posterior_.a
        theta0 = np.concatenate([kernel.theta, mean.theta])
        bounds = np.vstack([kernel.bounds, mean.bounds])
        optimise = self.optimizer is not None and theta0.size > 0
        if optimise:
            # inputs that overflow the kernel: say so before optimising (fixed theta: K below)
            with np.errstate(over="ignore", invalid="ignore"):
                check_finite_kernel(kernel(X), X)
            # an overflow at a trial theta is a non-finite LML, which the objective turns
            # into +inf (the optimiser moves away): no numpy warning for it
            with np.errstate(over="ignore", invalid="ignore"):
                theta, _ = maximise_lml(lambda t: self._lml(t, kernel, mean, X, True, state),
                                        theta0, bounds, self.optimizer,
                                        self.n_restarts_optimizer, rng)
        else:
            theta = theta0
        self.kernel_, self.mean_ = self._split(theta, kernel, mean)
        with np.errstate(over="ignore", invalid="ignore"):
            K = self.kernel_(X)
        check_finite_kernel(K, X)
        self.posterior_ = self._posterior(K, self.mean_(X), state.get("a"))
        del K
        self.X_train_ = X
        self.n_features_in_ = X.shape[1]
        self.log_marginal_likelihood_value_ = self.posterior_.lml
        self.n_newton_ = self.posterior_.n_newton
        self.proba_seed_ = self._proba_seed(rng)
        return self

    def update(self, X, y) -> GPClassifier:
        """Add labelled points ``X`` (k, D), ``y`` (k,) to the fitted classifier.

        A sparse model (``n_inducing``, issue 12) keeps its inducing inputs and restarts Newton
        from its previous mode too (:func:`terragp.gp.sparse_classification`; binary and
        multi-class), forming its ``m x m`` factor once at the new mode. An exact binary model:

        Hyperparameters stay as fitted. Newton (RW Alg. 3.1) restarts on the union from the
        fitted mode, the new points at their predictive mean (``a = [a_hat, 0]`` gives
        ``f = K a + m = [f_hat, m* + K*^T a_hat]``, RW eq. 3.21 at the mode), so it needs a few
        steps instead of a fit from ``a = 0``; ``B`` is then factorised once at the new mode
        (its ``W`` changes at every point, so the factor cannot be extended exactly). The
        result equals a refit on the union with ``optimizer=None`` and the fitted
        hyperparameters, to Newton tolerance (for a likelihood that is not log-concave, such
        as :class:`~terragp.gp.likelihoods.RobustLogistic`, Newton may in principle reach
        another local mode than a refit from zero).

        Returns
        -------
        GPClassifier
            ``self``, updated.

        Raises
        ------
        InputError
            A multi-class model (refit it on the union), labels of a class the model was not
            fitted with, inputs of the wrong shape, or a union over ``MAX_GP_TRAIN`` points.
        """
        check_is_fitted(self, "posterior_", msg="This GPClassifier is not fitted yet: call "
                        "fit(X, y) before update")
        if self.n_inducing is not None:  # -- sparse (issue 12)
            return self._update_sparse(X, y)
        if self._multiclass or not isinstance(self.posterior_, inf.LaplacePosterior):
            raise InputError("update() adds points to exact binary classifiers only; refit a "
                             "multi-class one on the union")
        X = check_X(X, n_features=self.n_features_in_)
        y = check_y_classification(y)
        check_same_length(X, y)
        new = ~np.isin(y, self.classes_)
        if np.any(new):
            raise InputError(f"y holds classes the model was not fitted with: "
                             f"{np.unique(y[new]).tolist()} (classes {self.classes_.tolist()})")
        n_all = self.X_train_.shape[0] + X.shape[0]
        if n_all > MAX_GP_TRAIN:
            raise InputError(f"the updated GPClassifier would hold {n_all} training points, "
                             f"over the limit of {MAX_GP_TRAIN}")
        assert self.likelihood_ is not None  # binary fits set it
        X_all = np.vstack([self.X_train_, X])
        y_all = np.concatenate([self.y_train_, np.where(y == self.classes_[1], 1.0, -1.0)])
        with np.errstate(over="ignore", invalid="ignore"):
            K = self.kernel_(X_all)
        check_finite_kernel(K, X_all)
        a0 = np.concatenate([self.posterior_.a, np.zeros(X.shape[0])])
        self.posterior_ = inf.laplace_binary(K, y_all, self.mean_(X_all), self.likelihood_,
                                             a0=a0, tol=self.newton_tol,
                                             max_iter=self.max_iter_newton, solver=self.solver)
        del K
        self.X_train_, self.y_train_ = X_all, y_all
        self.log_marginal_likelihood_value_ = self.posterior_.lml
        self.n_newton_ = self.posterior_.n_newton
        return self

    def _proba_seed(self, rng: np.random.Generator) -> int:
        """Seed of the Monte Carlo probabilities: ``random_state`` itself when it is an int (0
        for None); drawn once at fit when it is a Generator, so that ``predict_proba`` stays a
        pure function of X and the fitted state."""
        if self.random_state is None:
            return 0
        if isinstance(self.random_state, (int, np.integer)):
            return int(self.random_state)
        return int(rng.integers(2**63 - 1))

    def _check_fitted(self, X):
        check_is_fitted(self, "posterior_", msg="This GPClassifier is not fitted yet: call "
                        "fit(X, y) before predicting")
        return check_X(X, n_features=self.n_features_in_)

    def latent_mean_and_variance(self, X):
        """Latent predictive mean and variance (binary: (M,), (M,); multi-class: (M, C),
        (M, C, C) covariances)."""
        X = self._check_fitted(X)
        m = X.shape[0]
        if self._is_sparse:  # -- sparse (issue 12)
            return _sparse.latent_sparse(self, X)
        if self._multiclass:
            C = len(self.classes_)
            mean, cov = np.empty((m, C)), np.empty((m, C, C))
            for sl in chunks(m):
                Xs = X[sl]
                with np.errstate(over="ignore", invalid="ignore"):  # checked below
                    Ms = np.repeat(self.mean_(Xs)[:, None], C, axis=1)
                    mean[sl], cov[sl] = inf.laplace_multiclass_predict(
                        self.posterior_, self.kernel_(self.X_train_, Xs), self.kernel_.diag(Xs),
                        Ms)
            check_finite_prediction(X, mean, cov, what="latent prediction")
            return mean, cov
        mean, var = np.empty(m), np.empty(m)
        for sl in chunks(m):
            Xs = X[sl]
            with np.errstate(over="ignore", invalid="ignore"):  # checked below
                mean[sl], var[sl] = inf.laplace_binary_predict(
                    self.posterior_, self.kernel_(self.X_train_, Xs), self.kernel_.diag(Xs),
                    self.mean_(Xs))
        check_finite_prediction(X, mean, var, what="latent prediction")
        return mean, var

    def predict_proba(self, X):
        """Class probabilities (M, n_classes), columns in ``classes_`` order."""
        mean, var = self.latent_mean_and_variance(X)
        method = self.proba_method
        if self._multiclass:
            method = "mc" if method == "auto" else method
            if method == "gauss_hermite":
                from terragp.gp.softmax_quadrature import softmax_expectation

                return softmax_expectation(mean, var)
            if method not in ("mc", "qmc"):
                raise ValueError(f"proba_method {method!r} is for binary problems; use 'mc', "
                                 "'qmc' or 'gauss_hermite' with three or more classes")
            # a fresh generator on every call: the same X gives the same probabilities
            return inf.multiclass_proba(mean, var, method=method, n_samples=self.n_samples,
                                        random_state=self.proba_seed_)
        method = "quadrature" if method == "auto" else method
        if method not in ("quadrature", "probit_approx"):
            raise ValueError(f"proba_method {method!r} is for multi-class problems; use "
                             "'quadrature' or 'probit_approx' with two classes")
        assert self.likelihood_ is not None  # binary fits set it
        p = self.likelihood_.predict_proba(mean, var, method=method)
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
        if self._is_sparse:  # -- sparse (issue 12)
            lml, g = _sparse.sparse_lml_of(self, np.asarray(theta, float), eval_gradient)
            return (lml, g) if eval_gradient else lml
        lml, g = self._lml(np.asarray(theta, float), self.kernel_, self.mean_, self.X_train_,
                           eval_gradient, {"a": self.posterior_.a})
        return (lml, g) if eval_gradient else lml

    # -- incremental update of a sparse model (issue 12) --------------------------------------
    def _update_sparse(self, X, y) -> GPClassifier:
        """Add labelled points to a fitted sparse model (see :meth:`update`)."""
        check_is_fitted(self, "posterior_", msg="This GPClassifier is not fitted yet: call "
                        "fit(X, y) before update(X, y)")
        _sparse.update_sparse(self, X, y)
        return self

    def to_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The fitted classifier as plain arrays and JSON-able metadata (no pickle).

        The mode (``a`` and ``f_hat``) is stored; :meth:`from_state` refactorises at it (one
        Cholesky per class and one more for multi-class) without a Newton step.
        """
        if not hasattr(self, "posterior_"):
            raise ValueError("the GPClassifier is not fitted: nothing to save")
        if self._is_sparse:  # -- sparse (issue 12)
            return _sparse.sparse_to_state(self)
        post = self.posterior_
        arrays = {"X_train": self.X_train_, "a": np.asarray(post.a),
                  "f_hat": np.asarray(post.f_hat), "classes": np.asarray(self.classes_)}
        if arrays["classes"].dtype.kind == "O":
            arrays["classes"] = arrays["classes"].astype(str)
        arrays["Y" if self._multiclass else "y_pm"] = self.y_train_
        meta = {"estimator": "GPClassifier", "state_version": STATE_VERSION,
                "kernel": self.kernel_.to_spec(), "mean": self.mean_.to_spec(),
                "params": json_params(self), "proba_seed": int(self.proba_seed_),
                "n_newton": int(post.n_newton), "converged": bool(post.converged),
                "log_marginal_likelihood": float(self.log_marginal_likelihood_value_)}
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> GPClassifier:
        """Rebuild a fitted classifier from :meth:`to_state` output (nothing is executed).

        States without ``f_hat`` (older files) take the stored ``a`` as a Newton warm start.

        Raises
        ------
        InputError
            (a ValueError) A state that is not a classifier's, of another version, with a
            hyperparameter that is not finite or out of range, arrays of the wrong shapes or
            with non-finite values, or more than ``MAX_GP_TRAIN`` training points.
        """
        check_classifier_state(shapes_of(arrays), meta)
        _check_state_values(arrays)
        est = cls(**params_from_json(meta))
        if est.n_inducing is not None:  # -- sparse (issue 12)
            return _sparse.sparse_from_state(est, arrays, meta)
        est.kernel_ = Kernel.from_spec(meta["kernel"])
        est.mean_ = Mean.from_spec(meta["mean"])
        est.kernel, est.mean = est.kernel_, est.mean_
        est.classes_ = np.asarray(arrays["classes"])
        X = np.asarray(arrays["X_train"], dtype=float)
        est.X_train_ = X
        est.n_features_in_ = X.shape[1]
        a = np.asarray(arrays["a"], dtype=float)
        f_hat = arrays.get("f_hat")
        K = est.kernel_(X)
        m = est.mean_(X)
        est.likelihood_ = None
        n_newton, converged = int(meta.get("n_newton", 0)), bool(meta.get("converged", True))
        if len(est.classes_) > 2:
            est.y_train_ = np.asarray(arrays["Y"], dtype=float)
            M = np.repeat(m[:, None], est.y_train_.shape[1], axis=1)
            if f_hat is None:
                est.posterior_ = inf.laplace_multiclass(K, est.y_train_, M, a0=a,
                                                        tol=est.newton_tol,
                                                        max_iter=est.max_iter_newton)
            else:
                est.posterior_ = inf.laplace_multiclass_at_mode(
                    K, est.y_train_, M, a, np.asarray(f_hat, dtype=float), n_newton=n_newton,
                    converged=converged)
        else:
            est.y_train_ = np.asarray(arrays["y_pm"], dtype=float)
            est.likelihood_ = get_likelihood(est.likelihood)
            if f_hat is None:
                est.posterior_ = inf.laplace_binary(K, est.y_train_, m, est.likelihood_, a0=a,
                                                    tol=est.newton_tol,
                                                    max_iter=est.max_iter_newton,
                                                    solver=est.solver)
            else:
                est.posterior_ = inf.laplace_binary_at_mode(
                    K, est.y_train_, m, est.likelihood_, a, np.asarray(f_hat, dtype=float),
                    n_newton=n_newton, converged=converged)
        est.log_marginal_likelihood_value_ = est.posterior_.lml
        est.n_newton_ = est.posterior_.n_newton
        est.proba_seed_ = int(meta.get("proba_seed", 0))
        return est


def _check_state_values(arrays: dict[str, np.ndarray]) -> None:
    """The values a saved classifier state must hold (shapes are checked before)."""
    for name in ("X_train", "a", "f_hat", "Z"):
        if name in arrays and not np.all(np.isfinite(arrays[name])):
            raise InputError(f"GP state arrays: {name!r} holds NaN or infinite values")
    if "y_pm" in arrays and not np.all(np.isin(arrays["y_pm"], (-1.0, 1.0))):
        raise InputError("GP state arrays: 'y_pm' must hold only -1 and +1")
    if "Y" in arrays:
        Y = np.asarray(arrays["Y"])
        if not (np.all(np.isin(Y, (0.0, 1.0))) and np.all(Y.sum(axis=1) == 1)):
            raise InputError("GP state arrays: 'Y' must be one-hot rows (one 1 per row)")
    if np.unique(arrays["classes"]).size != arrays["classes"].size:
        raise InputError("GP state arrays: 'classes' holds a class twice")
