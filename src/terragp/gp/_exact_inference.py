"""Exact GP regression (RW Alg. 2.1, eq. 5.9) and its block (rank-k) extension.

Pure functions over a precomputed kernel matrix, re-exported by :mod:`terragp.gp.inference`
(import them from there).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from terragp._linalg import (
    assemble_lower,
    cho_inverse,
    cho_solve,
    cholesky,
    cholesky_append,
    solve_lower,
)

__all__ = [
    "ExactPosterior",
    "exact_posterior",
    "exact_posterior_append",
    "exact_lml_gradient",
    "exact_predict",
    "exact_latent_variance",
]

_LOG2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------------------------
# Exact regression, RW Alg. 2.1 and eq. 5.9
# --------------------------------------------------------------------------------------------
@dataclass
class ExactPosterior:
    """Exact GP regression posterior.

    ``L L^T = K + noise I`` and ``alpha = (K + noise I)^-1 (y - m)``.
    """

    L: np.ndarray  # [N, N]
    alpha: np.ndarray  # [N]
    lml: float
    noise_variance: float
    jitter: float = 0.0


def exact_posterior(K: np.ndarray, y: np.ndarray, m: np.ndarray, noise_variance: float,
                    overwrite_K: bool = False) -> ExactPosterior:
    """RW Alg. 2.1 lines 2-3 and 8 with a prior mean ``m``."""
    n = K.shape[0]
    Ky = K if overwrite_K else K.copy()
    Ky[np.diag_indices(n)] += noise_variance
    L, jitter = cholesky(Ky, overwrite=True, what="K + noise I")  # Alg. 2.1, line 2
    r = y - m
    alpha = cho_solve(L, r)  # line 3
    # line 8: log p(y|X) = -1/2 y^T alpha - sum log L_ii - n/2 log 2 pi
    lml = -0.5 * float(r @ alpha) - float(np.sum(np.log(np.diagonal(L)))) - 0.5 * n * _LOG2PI
    return ExactPosterior(L=L, alpha=alpha, lml=lml, noise_variance=noise_variance, jitter=jitter)


def exact_posterior_append(post: ExactPosterior, K12: np.ndarray, K22: np.ndarray,
                           y: np.ndarray, m: np.ndarray) -> ExactPosterior:
    """The exact posterior after appending k training points, by a block Cholesky extension.

    ``post`` factorises ``K11 + s2 I`` (N x N); the new points add the columns ``K12`` (N, k)
    and the block ``K22`` (k, k) of the prior covariance. The factor of the whole
    ``K + s2 I`` is ``[[L11, 0], [L21, L22]]`` with ``L21 = K12^T L11^-T`` and
    ``L22 L22^T = K22 + s2 I - L21 L21^T`` (O(N^2 k), :func:`terragp._linalg.cholesky_append`);
    then RW Alg. 2.1 lines 3 and 8 on all N + k targets ``y`` (prior mean ``m``). A jitter
    of the first factor is added to the new diagonal too, so the factor is that of one
    matrix.

    Returns
    -------
    ExactPosterior
        Equal (to rounding) to :func:`exact_posterior` on the union.
    """
    k = K22.shape[0]
    A22 = np.array(K22, dtype=float)
    A22[np.diag_indices(k)] += post.noise_variance + post.jitter
    L21, L22, jit = cholesky_append(post.L, K12.T, A22, what="K + noise I")
    L = assemble_lower(post.L, L21, L22)
    n = L.shape[0]
    r = y - m
    alpha = cho_solve(L, r)  # RW Alg. 2.1, line 3
    lml = -0.5 * float(r @ alpha) - float(np.sum(np.log(np.diagonal(L)))) - 0.5 * n * _LOG2PI
    return ExactPosterior(L=L, alpha=alpha, lml=lml, noise_variance=post.noise_variance,
                          jitter=post.jitter + jit)


def exact_lml_gradient(post: ExactPosterior, kernel_gradients: Iterable[np.ndarray],
                       mean_gradient: np.ndarray, noise_is_free: bool) -> np.ndarray:
    """RW eq. 5.9: ``d lml / d theta_j = 1/2 tr((alpha alpha^T - Ky^-1) dKy/dtheta_j)``.

    Order: kernel hyperparameters, then log noise variance (if free), then mean
    hyperparameters (``d lml / d theta_m = alpha^T dm``).
    """
    Kinv = cho_inverse(post.L)  # trace term only, never used to solve
    a = post.alpha
    grads = []
    for dK in kernel_gradients:
        grads.append(0.5 * float(a @ dK @ a) - 0.5 * float(np.einsum("ij,ij->", Kinv, dK)))
    if noise_is_free:  # dKy/dlog(noise) = noise I
        s2 = post.noise_variance
        grads.append(0.5 * s2 * (float(a @ a) - float(np.trace(Kinv))))
    grads.extend((mean_gradient.T @ a).tolist())
    return np.asarray(grads, dtype=float)


def exact_predict(post: ExactPosterior, Ks: np.ndarray, kss_diag: np.ndarray, ms: np.ndarray,
                  want_var: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """RW Alg. 2.1 lines 4-6: latent predictive mean and variance (no observation noise)."""
    mean = ms + Ks.T @ post.alpha  # line 4
    if not want_var:
        return mean, None
    v = solve_lower(post.L, Ks)  # line 5
    var = kss_diag - np.einsum("ij,ij->j", v, v)  # line 6
    return mean, np.maximum(var, 0.0)


def exact_latent_variance(post: ExactPosterior, Ks: np.ndarray, kss_diag: np.ndarray
                          ) -> np.ndarray:
    """RW Alg. 2.1 lines 5-6 one test point at a time: one BLAS ``dtrsv`` per column of ``Ks``.

    For the few points of a streaming step this is about twice as fast as one
    ``solve_triangular`` on the block (the factor from :func:`exact_posterior` is already in
    Fortran order).
    """
    from scipy.linalg.blas import dtrsv

    L = np.asfortranarray(post.L)
    var = np.empty(Ks.shape[1])
    for j in range(Ks.shape[1]):
        v = dtrsv(L, Ks[:, j], lower=1)  # line 5
        var[j] = max(kss_diag[j] - v @ v, 0.0)  # line 6
    return var
