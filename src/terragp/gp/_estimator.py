"""What the GP estimators share: default kernel, argument checks, prediction chunks, state I/O.

Private to :mod:`terragp.gp`; the estimators are :class:`~terragp.gp.GPRegressor`
(:mod:`terragp.gp.regression`) and :class:`~terragp.gp.GPClassifier`
(:mod:`terragp.gp.classification`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from sklearn.base import BaseEstimator, clone

from terragp.gp.kernels import ConstantKernel, Kernel, SquaredExponential
from terragp.gp.likelihoods import Likelihood
from terragp.gp.means import Mean, ZeroMean

__all__ = ["STATE_VERSION", "check_kernel_mean", "check_state", "chunks", "json_params",
           "params_from_json"]

#: Version of the ``to_state`` layout.
STATE_VERSION = 1

_STATE_SKIP = ("kernel", "mean", "random_state")


def json_params(est: BaseEstimator) -> dict[str, Any]:
    """The JSON-able constructor parameters (kernels and means go as specs, callables as None,
    a likelihood object as the string that resolves back to it).

    Raises
    ------
    ValueError
        A likelihood object with no string form (a user's own :class:`Likelihood` subclass):
        it could not be rebuilt from the file, so it is refused rather than saved as another.
    """
    out: dict[str, Any] = {}
    for k, v in est.get_params(deep=False).items():
        if k in _STATE_SKIP:
            continue
        if k == "optimizer" and callable(v):
            v = None
        if isinstance(v, Likelihood):
            spec = v.spec()
            if spec is None:
                raise ValueError(f"cannot save a {type(est).__name__} with the likelihood {v!r}: "
                                 "a model file stores 'logistic', 'probit' or "
                                 "'robust_logistic:EPS'; fit with one of those to save it")
            v = spec
        if isinstance(v, tuple):
            v = list(v)
        if isinstance(v, (str, int, float, bool, list)) or v is None:
            out[k] = v
    return out


def params_from_json(meta: dict[str, Any]) -> dict[str, Any]:
    return {k: (tuple(v) if k.endswith("_bounds") and isinstance(v, list) else v)
            for k, v in meta.get("params", {}).items()}


def check_state(meta: dict[str, Any], kind: str) -> None:
    if meta.get("state_version") != STATE_VERSION:
        raise ValueError(f"GP state version {meta.get('state_version')!r} is not supported "
                         f"(this terragp reads version {STATE_VERSION})")
    if meta.get("estimator") != kind:
        raise ValueError(f"not a {kind} state (estimator {meta.get('estimator')!r})")

_PREDICT_CHUNK = 4096  # test points per block: bounds the K(X, X*) temporaries


def _default_kernel() -> Kernel:
    return ConstantKernel(1.0) * SquaredExponential(1.0)


def check_kernel_mean(kernel: Any, mean: Any) -> tuple[Kernel, Mean]:
    k = _default_kernel() if kernel is None else clone(kernel)
    mu = ZeroMean() if mean is None else clone(mean)
    if not isinstance(k, Kernel):
        raise TypeError(f"kernel must be a terragp.gp.kernels.Kernel, got {type(kernel).__name__}"
                        " (scikit-learn kernels are not accepted: use the terragp equivalents)")
    if not isinstance(mu, Mean):
        raise TypeError(f"mean must be a terragp.gp.means.Mean, got {type(mean).__name__}")
    return k, mu


def chunks(m: int) -> Iterator[slice]:
    for i in range(0, m, _PREDICT_CHUNK):
        yield slice(i, min(m, i + _PREDICT_CHUNK))
