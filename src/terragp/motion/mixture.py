"""The belief-weighted mixture of terrain velocity models, moment matched to one Gaussian.

Before the first classification of a drive the streaming predictor
(:class:`terragp.motion.pipeline.DynamicPredictor`) does not know the terrain; it knows only the
Bayes filter's belief ``b`` (at the start: the classifier's class prior). The prediction of
``(v, omega)`` is then the mixture ``sum_k b_k N(mu_k(x), sigma_k^2(x))`` of the terrains' GP
predictions, which the UKF carries as one Gaussian with the mixture's first two moments (moment
matching; e.g. Bishop (2006), *Pattern Recognition and Machine Learning*, eqs. 2.190 and
14.35 for the mean and covariance of a mixture), per output:

    mean  = sum_k b_k mu_k
    var   = sum_k b_k (sigma_k^2 + mu_k^2) - mean^2

``var`` holds both the terrains' own predictive variances and their disagreement.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from terragp.errors import InputError

__all__ = ["MIXTURE_LABEL", "MixtureVelocityModel", "moment_match"]

#: The applied-model label of steps predicted by the belief-weighted mixture.
MIXTURE_LABEL = "mixture"


def moment_match(weights: np.ndarray, means: np.ndarray, variances: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of a Gaussian mixture, component axis first.

    Parameters
    ----------
    weights : ndarray of shape (C,)
        Non-negative, summing to one.
    means, variances : ndarray of shape (C, ...)

    Returns
    -------
    mean, var : ndarray of shape (...)
        ``sum_k w_k mu_k`` and ``sum_k w_k (sigma_k^2 + mu_k^2) - mean^2`` (clipped at 0
        against rounding).
    """
    w = np.asarray(weights, dtype=float)
    mu = np.asarray(means, dtype=float)
    s2 = np.asarray(variances, dtype=float)
    mean = np.tensordot(w, mu, axes=1)
    second = np.tensordot(w, s2 + mu**2, axes=1)
    return mean, np.maximum(second - mean**2, 0.0)


def _first_var(model: Any, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means (M, 2) at every row, predictive variance (2,) at the first row."""
    if hasattr(model, "predict_first_var"):
        mean, var = model.predict_first_var(X)
        return np.asarray(mean, dtype=float), np.asarray(var, dtype=float)
    mean, var = model.predict(X, return_var=True, check_range=False)
    return np.asarray(mean, dtype=float), np.asarray(var, dtype=float)[0]


class _AnyRange:
    """Out of range when any component model is (that model extrapolates)."""

    def __init__(self, checks: Sequence[Any]) -> None:
        self.checks = list(checks)
        # :meth:`check` without a warning for one step's commands (4,) alone, when every
        # component's check has that form (terragp.motion.velocity._RangeCheck); else None
        self.commands_outside: Callable[[np.ndarray], bool] | None = (
            self._commands_outside if all(hasattr(c, "commands_outside") for c in self.checks)
            else None)

    def check(self, X: np.ndarray, name: str, warn: bool = True) -> bool:
        return any(bool(c.check(X, name, warn=warn)) for c in self.checks)

    def _commands_outside(self, cmd: np.ndarray) -> bool:
        return any(bool(c.commands_outside(cmd)) for c in self.checks)


class MixtureVelocityModel:
    """The terrain velocity models mixed with the weights ``belief``, moment matched.

    It has the velocity-model interface the pipeline uses (``name``, ``predict``,
    ``predict_first_var``, ``range_``), so the UKF step treats it like one terrain's model.

    Parameters
    ----------
    models : mapping of str to velocity model
        One per terrain.
    classes : sequence of str
        The terrains in the order of ``belief``.
    belief : ndarray of shape (C,)
        Non-negative weights (normalised here).
    name : str
        The applied-model label (:data:`MIXTURE_LABEL`).
    """

    def __init__(self, models: Mapping[str, Any], classes: Sequence[str], belief: np.ndarray,
                 name: str = MIXTURE_LABEL) -> None:
        b = np.asarray(belief, dtype=float).ravel()
        if b.size != len(classes) or not np.all(np.isfinite(b)) or np.any(b < 0) or b.sum() <= 0:
            raise InputError(f"mixture weights must be {len(classes)} finite non-negative numbers "
                             f"not all zero, got {b}")
        missing = [c for c in classes if c not in models]
        if missing:
            raise InputError(f"no velocity model for terrain(s) {missing}")
        self.classes = [str(c) for c in classes]
        self.weights = b / b.sum()
        # terrains of zero weight change nothing: skip their GP evaluations
        self._used = [(w, models[c]) for w, c in zip(self.weights, self.classes, strict=True)
                      if w > 0]
        self.name = name
        checks = [m.range_ for _, m in self._used if getattr(m, "range_", None) is not None]
        self.range_ = _AnyRange(checks) if checks else None

    def predict_first_var(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mixture mean (M, 2) at every row and moment-matched variance (2,) at the first row."""
        w = np.array([wk for wk, _ in self._used])
        mus, first_mu, first_var = [], [], []
        for _, m in self._used:
            mu, var = _first_var(m, X)
            mus.append(mu)
            first_mu.append(mu[0])
            first_var.append(var)
        mean = np.tensordot(w, np.stack(mus), axes=1)
        _, var0 = moment_match(w, np.stack(first_mu), np.stack(first_var))
        return mean, var0

    def predict(self, X: np.ndarray, return_var: bool = False, check_range: bool = True
                ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Mixture mean (M, 2); with ``return_var`` the moment-matched variance (M, 2)."""
        w = np.array([wk for wk, _ in self._used])
        mus, vs = [], []
        for _, m in self._used:
            mu, var = m.predict(X, return_var=True, check_range=check_range)
            mus.append(np.asarray(mu, dtype=float))
            vs.append(np.asarray(var, dtype=float))
        mean, var = moment_match(w, np.stack(mus), np.stack(vs))
        return (mean, var) if return_var else mean
