"""Unscented Kalman filter as pure functions: ``predict(state, ...) -> state``, ``update(...)``.

Sigma points follow the scaled unscented transform of van der Merwe (2004), "Sigma-point Kalman
filters for probabilistic inference in dynamic state-space models", PhD thesis, OGI, eq. (3.163)-
(3.166). Angle components (a robot's heading) are averaged on the circle and their residuals are
wrapped to ``[-pi, pi)`` (the filterpy ``x_mean_fn``/``residual_fn`` hooks, here an index list).

Process noise can be additive (``Q``) or non-additive (``noise_cov``): then the state is augmented
with the noise (mean ``[m, 0]``, block-diagonal covariance ``diag(P, noise_cov)``), so a non-linear
model such as the GP velocity model of seed 001, whose output noise feeds the pose in the same
step, gets that noise pushed through the model itself instead of a linearisation; the mean and
covariance are then correct to second order in the noise (Julier & Uhlmann (2004), "Unscented
filtering and nonlinear estimation", Proc. IEEE 92(3), Sec. V.B; Ko et al. (2007), "GP-UKF",
IROS). :mod:`terragp.motion.pipeline` uses it for the GP's predictive variance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from terragp._geometry import wrap_angle
from terragp._linalg import cho_solve, cholesky
from terragp.errors import InputError

__all__ = [
    "GaussianState",
    "NoiseFn",
    "SigmaPointParams",
    "predict",
    "sigma_points",
    "unscented_transform",
    "update",
    "wrap_angle",
]


@dataclass(frozen=True)
class GaussianState:
    """A Gaussian belief: ``mean`` (n,), ``cov`` (n, n)."""

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.mean, dtype=float)
        P = np.asarray(self.cov, dtype=float)
        if m.ndim != 1 or P.shape != (m.size, m.size):
            raise InputError(f"GaussianState needs mean (n,) and cov (n, n); got {m.shape} and "
                             f"{P.shape}")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(P))):
            raise InputError("GaussianState mean and cov must be finite (got NaN or inf)")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "cov", P)

    @classmethod
    def trusted(cls, mean: np.ndarray, cov: np.ndarray) -> GaussianState:
        """A state of a filter's own float64 arrays ``mean`` (n,) and ``cov`` (n, n), without
        copying them or checking their shapes; their finiteness is checked by one sum each
        (the full checks, and their error, when a sum is not finite). For hot loops such as the
        streaming pipeline's command step."""
        if not math.isfinite(float(mean.sum()) + float(cov.sum())):
            return cls(mean, cov)
        state = object.__new__(cls)
        object.__setattr__(state, "mean", mean)
        object.__setattr__(state, "cov", cov)
        return state


@dataclass(frozen=True)
class SigmaPointParams:
    """Scaled sigma-point parameters ``alpha``, ``beta``, ``kappa`` (van der Merwe 2004).

    The default ``alpha = 1, kappa = 0`` puts the sigma points at ``+-sqrt(n)`` standard
    deviations with non-negative weights, which keeps the covariance positive semidefinite for
    strongly non-linear models such as GP velocity models.
    """

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def weights(self, n: int) -> tuple[np.ndarray, np.ndarray, float]:
        lam = self.alpha**2 * (n + self.kappa) - n  # van der Merwe (2004), eq. (3.163)
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = lam / (n + lam) + (1.0 - self.alpha**2 + self.beta)  # eq. (3.165)
        return wm, wc, lam


_SQRT_HINT = "check Q/R for negative or NaN entries"


def _chol(P: np.ndarray) -> np.ndarray:
    """Lower square root of a covariance, with the filter's jitter schedule (reported)."""
    P = 0.5 * (P + P.T)
    scale = max(float(np.max(np.abs(np.diag(P)))), 1e-300)
    # the filter's jitter schedule: 0, then 1e-12 growing 100-fold up to 1 times the largest
    # variance (8 tries)
    L, _ = cholesky(P, scale=scale, what="UKF covariance", hint=_SQRT_HINT, jitter_start=1e-12,
                    jitter_growth=100.0, max_jitter=1.0)
    return L


def sigma_points(mean: np.ndarray, cov: np.ndarray, params: SigmaPointParams = SigmaPointParams()
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sigma points ``X`` (2n+1, n) and weights ``wm``, ``wc`` (2n+1,)."""
    n = mean.size
    wm, wc, lam = params.weights(n)
    S = _chol((n + lam) * cov)  # van der Merwe (2004), eq. (3.164): columns of sqrt((n+lam) P)
    X = np.empty((2 * n + 1, n))
    X[0] = mean
    X[1 : n + 1] = mean + S.T
    X[n + 1 :] = mean - S.T
    return X, wm, wc


def _mean(Y: np.ndarray, wm: np.ndarray, angles: Sequence[int]) -> np.ndarray:
    mu = wm @ Y
    for i in angles:
        # circular mean of the angle components (filterpy-style x_mean_fn)
        mu[i] = np.arctan2(wm @ np.sin(Y[:, i]), wm @ np.cos(Y[:, i]))
    return mu


def _residual(Y: np.ndarray, mu: np.ndarray, angles: Sequence[int]) -> np.ndarray:
    d = Y - mu
    for i in angles:
        d[..., i] = wrap_angle(d[..., i])
    return d


def unscented_transform(
    X: np.ndarray, wm: np.ndarray, wc: np.ndarray, f: Callable[[np.ndarray], np.ndarray],
    angles: Sequence[int] = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Push sigma points ``X`` through ``f`` (vectorised: (S, n) -> (S, m)).

    Returns the mean (m,), covariance (m, m) and the transformed points (S, m).
    """
    Y = np.asarray(f(X), dtype=float)
    if Y.ndim != 2 or Y.shape[0] != X.shape[0]:
        raise InputError(f"the model must map (S, n) sigma points to (S, m); got {Y.shape}")
    mu = _mean(Y, wm, angles)
    d = _residual(Y, mu, angles)
    P = (wc[:, None] * d).T @ d
    return mu, P, Y


#: A process-noise covariance that depends on the prediction: ``Q(X, Y) -> (n, n)`` of the sigma
#: points ``X`` (S, n) (``X[0]`` is the prior mean) and their images ``Y = f(X)`` (S, n).
NoiseFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def predict(
    state: GaussianState,
    f: Callable[[np.ndarray], np.ndarray] | Callable[[np.ndarray, np.ndarray], np.ndarray],
    Q: np.ndarray | NoiseFn | None = None,
    noise_cov: np.ndarray | None = None,
    angles: Sequence[int] = (),
    params: SigmaPointParams = SigmaPointParams(),
) -> GaussianState:
    """UKF time update.

    Parameters
    ----------
    state : GaussianState
        Belief at ``t - 1``.
    f : callable
        Vectorised transition. With ``noise_cov`` None: ``f(X) -> X_next`` with ``X`` (S, n);
        otherwise ``f(X, W) -> X_next`` with ``W`` (S, q) the noise sigma points.
    Q : ndarray of shape (n, n) or callable, optional
        Additive process noise; a callable ``Q(X, Y)`` is evaluated after ``f`` on the sigma
        points ``X`` (S, n) and their images ``Y`` (S, n), for a noise that the transition
        model itself predicts (a GP velocity model's variance at the mean, GP-UKF).
    noise_cov : ndarray of shape (q, q), optional
        Covariance of a non-additive noise input; the state is augmented with it.
    angles : sequence of int
        Indices of angle components of the state (wrapped, averaged on the circle).
    params : SigmaPointParams

    Returns
    -------
    GaussianState
        Belief at ``t`` given observations up to ``t - 1``.
    """
    n = state.mean.size
    if noise_cov is None:
        X, wm, wc = sigma_points(state.mean, state.cov, params)
        f1 = cast(Callable[[np.ndarray], np.ndarray], f)
        mu, P, Y = unscented_transform(X, wm, wc, f1, angles)
    else:
        Wc = np.atleast_2d(np.asarray(noise_cov, dtype=float))
        q = Wc.shape[0]
        if Wc.shape != (q, q) or not np.all(np.isfinite(Wc)):
            raise InputError(f"noise_cov must be a finite square matrix, got shape {Wc.shape}")
        ma = np.concatenate([state.mean, np.zeros(q)])
        Pa = np.zeros((n + q, n + q))
        Pa[:n, :n] = state.cov
        Pa[n:, n:] = Wc
        Xa, wm, wc = sigma_points(ma, Pa, params)
        f2 = cast(Callable[[np.ndarray, np.ndarray], np.ndarray], f)
        mu, P, Y = unscented_transform(Xa, wm, wc, lambda Z: f2(Z[:, :n], Z[:, n:]), angles)
        X = Xa[:, :n]
    if callable(Q):
        Q = Q(X, Y)
    if Q is not None:
        P = P + np.asarray(Q, dtype=float)
    for i in angles:
        mu[i] = wrap_angle(mu[i])
    return GaussianState(mu, 0.5 * (P + P.T))


def update(
    state: GaussianState,
    z: np.ndarray,
    h: Callable[[np.ndarray], np.ndarray],
    R: np.ndarray,
    angles: Sequence[int] = (),
    z_angles: Sequence[int] = (),
    params: SigmaPointParams = SigmaPointParams(),
) -> GaussianState:
    """UKF measurement update with measurement ``z`` (m,), model ``h`` ((S, n) -> (S, m)) and
    additive noise ``R`` (m, m)."""
    z = np.asarray(z, dtype=float).ravel()
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if R.shape != (z.size, z.size):
        raise InputError(f"R must be ({z.size}, {z.size}) for a measurement of size {z.size}, "
                         f"got {R.shape}")
    X, wm, wc = sigma_points(state.mean, state.cov, params)
    zhat, S, Z = unscented_transform(X, wm, wc, h, z_angles)
    S = S + R
    dx = _residual(X, state.mean, angles)
    dz = _residual(Z, zhat, z_angles)
    Pxz = (wc[:, None] * dx).T @ dz
    # no jitter on the innovation covariance: S = H P H^T + R must be positive definite as it is
    Ls, _ = cholesky(0.5 * (S + S.T), max_jitter=0.0, what="UKF innovation covariance S",
                     hint="check R for negative or NaN entries")
    K = cho_solve(Ls, Pxz.T).T  # K = Pxz S^-1 without an explicit inverse
    innov = _residual(z[None, :], zhat, z_angles)[0]
    mu = state.mean + K @ innov
    P = state.cov - K @ S @ K.T
    for i in angles:
        mu[i] = wrap_angle(mu[i])
    return GaussianState(mu, 0.5 * (P + P.T))
