"""Fitted GP estimators to and from plain arrays and JSON specs: no pickle, nothing executed.

``estimator_to_state(est) -> (arrays, meta)`` gives a dict of numpy arrays and a JSON-able dict;
``estimator_from_state(arrays, meta)`` rebuilds a fitted estimator. Kernels and means are stored
as their ``to_spec()`` descriptions (only terragp's own types can be rebuilt). Factorisations are
not stored: they are recomputed on load (one Cholesky for a binary classifier or a regressor),
which keeps files small (N x D training inputs, N-vectors) and makes a tampered factor
impossible.
"""

from __future__ import annotations

import numpy as np

from terragp.gp import inference as inf
from terragp.gp.kernels import Kernel
from terragp.gp.likelihoods import get_likelihood
from terragp.gp.means import Mean
from terragp.gp.models import GPClassifier, GPRegressor, _RegressionOutput

__all__ = ["estimator_to_state", "estimator_from_state", "STATE_VERSION"]

STATE_VERSION = 1

_PARAMS_JSON = ("likelihood", "optimizer", "n_restarts_optimizer", "max_iter_newton",
                "newton_tol", "solver", "proba_method", "n_samples", "noise_variance",
                "noise_variance_bounds", "normalize_y")


def _json_params(est) -> dict:
    out = {}
    for k, v in est.get_params(deep=False).items():
        if k in ("kernel", "mean", "random_state"):
            continue
        if k == "optimizer" and callable(v):
            v = None
        if isinstance(v, tuple):
            v = list(v)
        if isinstance(v, (str, int, float, bool, list)) or v is None:
            out[k] = v
    return out


def estimator_to_state(est) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays and JSON metadata of a fitted :class:`GPClassifier` or :class:`GPRegressor`."""
    if isinstance(est, GPClassifier):
        if not hasattr(est, "posterior_"):
            raise ValueError("the GPClassifier is not fitted: nothing to save")
        arrays = {"X_train": est.X_train_, "a": np.asarray(est.posterior_.a),
                  "classes": np.asarray(est.classes_)}
        if arrays["classes"].dtype.kind == "O":
            arrays["classes"] = arrays["classes"].astype(str)
        if not est._multiclass:
            arrays["y_pm"] = est._y
        else:
            arrays["Y"] = est._Y
        meta = {"estimator": "GPClassifier", "state_version": STATE_VERSION,
                "kernel": est.kernel_.to_spec(), "mean": est.mean_.to_spec(),
                "params": _json_params(est),
                "log_marginal_likelihood": float(est.log_marginal_likelihood_value_)}
        return arrays, meta
    if isinstance(est, GPRegressor):
        if not hasattr(est, "outputs_"):
            raise ValueError("the GPRegressor is not fitted: nothing to save")
        arrays = {"X_train": est.X_train_, "y_train": est.y_train_}
        outs = []
        for j, o in enumerate(est.outputs_):
            arrays[f"alpha_{j}"] = o.post.alpha
            outs.append({"kernel": o.kernel.to_spec(), "mean": o.mean.to_spec(),
                         "noise_variance": o.noise_variance, "y_shift": o.y_shift,
                         "y_scale": o.y_scale, "lml": o.post.lml})
        meta = {"estimator": "GPRegressor", "state_version": STATE_VERSION, "outputs": outs,
                "params": _json_params(est), "y_2d": bool(est._y_2d)}
        return arrays, meta
    raise TypeError(f"cannot serialise {type(est).__name__}; expected GPClassifier or GPRegressor")


def estimator_from_state(arrays: dict[str, np.ndarray], meta: dict):
    """Rebuild a fitted estimator from :func:`estimator_to_state` output."""
    if meta.get("state_version") != STATE_VERSION:
        raise ValueError(f"GP state version {meta.get('state_version')!r} is not supported "
                         f"(this terragp reads version {STATE_VERSION})")
    kind = meta.get("estimator")
    params = {k: (tuple(v) if k.endswith("_bounds") and isinstance(v, list) else v)
              for k, v in meta.get("params", {}).items()}
    X = np.asarray(arrays["X_train"], dtype=float)
    if kind == "GPClassifier":
        est = GPClassifier(**params)
        est.kernel_ = Kernel.from_spec(meta["kernel"])
        est.mean_ = Mean.from_spec(meta["mean"])
        est.kernel, est.mean = est.kernel_, est.mean_
        est.classes_ = np.asarray(arrays["classes"])
        est.X_train_ = X
        est.n_features_in_ = X.shape[1]
        a = np.asarray(arrays["a"], dtype=float)
        K = est.kernel_(X)
        m = est.mean_(X)
        if len(est.classes_) > 2:
            est._Y = np.asarray(arrays["Y"], dtype=float)
            M = np.repeat(m[:, None], est._Y.shape[1], axis=1)
            # The stored mode is a warm start: Newton confirms it in one iteration.
            est.posterior_ = inf.laplace_multiclass(K, est._Y, M, a0=a, tol=est.newton_tol,
                                                    max_iter=est.max_iter_newton)
        else:
            est._y = np.asarray(arrays["y_pm"], dtype=float)
            est._lik = get_likelihood(est.likelihood)
            est.posterior_ = inf.laplace_binary(K, est._y, m, est._lik, a0=a, tol=est.newton_tol,
                                                max_iter=est.max_iter_newton, solver=est.solver)
        est.log_marginal_likelihood_value_ = est.posterior_.lml
        est.n_newton_ = est.posterior_.n_newton
        from terragp._rng import as_generator

        est._proba_rng = as_generator(0)
        return est
    if kind == "GPRegressor":
        est = GPRegressor(**params)
        y = np.asarray(arrays["y_train"], dtype=float)
        est.X_train_, est.y_train_ = X, y
        est.n_features_in_ = X.shape[1]
        est._y_2d = bool(meta["y_2d"])
        outs = []
        Y = y[:, None] if y.ndim == 1 else y
        for j, spec in enumerate(meta["outputs"]):
            k = Kernel.from_spec(spec["kernel"])
            mu = Mean.from_spec(spec["mean"])
            yn = (Y[:, j] - spec["y_shift"]) / spec["y_scale"]
            post = inf.exact_posterior(k(X), yn, mu(X), float(spec["noise_variance"]),
                                       overwrite_K=True)
            outs.append(_RegressionOutput(k, mu, float(spec["noise_variance"]), post,
                                          float(spec["y_shift"]), float(spec["y_scale"])))
        est.outputs_ = outs
        est.kernel_, est.mean_ = outs[0].kernel, outs[0].mean
        est.noise_variance_ = outs[0].noise_variance
        est.log_marginal_likelihood_value_ = (outs[0].post.lml if len(outs) == 1
                                              else float(sum(o.post.lml for o in outs)))
        return est
    raise ValueError(f"unknown estimator kind {kind!r} in GP state")
