"""Deterministic multi-class predictive probabilities: ``E[softmax(f)]``, ``f ~ N(mu, Sigma)``
by a Gauss-Hermite product rule on the ``C - 1`` dimensions that the softmax sees.

RW Alg. 3.4 (lines 10-15) averages the softmax over Monte Carlo draws of the latent predictive
Gaussian (:func:`terragp.gp.inference.multiclass_proba`, ``"mc"``: 2000 draws, standard error up
to ``0.5 / sqrt(2000) = 0.011``). The softmax is invariant to adding one constant to every
class, ``softmax(f + t 1) = softmax(f)``, so only the projection of ``f`` on the complement of
``1`` matters: with ``B`` (C x (C-1)) an orthonormal basis of that complement, ``g = B^T f ~
N(B^T mu, B^T Sigma B)`` and ``E[softmax(f)] = E[softmax(B g)]``. For three terrains that is a
2-D Gaussian integral of a smooth function, which a product Gauss-Hermite rule of ``n`` nodes
per dimension (probabilists' Hermite, weights normalised to 1) evaluates deterministically at
``n^(C-1)`` points: 20 x 20 = 400 points for C = 3. Every node's output sums to 1, so the
probabilities do too, exactly.

Accuracy (measured on 1096 held-out terrain windows of the simulator, latent standard
deviations up to 4.7, against a 2^18-point scrambled-Sobol reference; docs/performance.md):
max |dp| 1.9e-3 with n = 16, 7.8e-4 with n = 20, against 2.4e-2 to 2.9e-2 for the 2000-draw
Monte Carlo itself. The rule loses accuracy as the latent widens (the softmax becomes a step
on the node spacing): with projected standard deviations up to about 8, 0.015 with n = 20;
raise ``n_quadrature`` (or use quasi-Monte Carlo) for such latents.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from terragp.errors import InputError

__all__ = ["MAX_NODES", "gauss_hermite_nodes", "softmax_expectation",
           "softmax_expectation_one", "softmax_expectation_projected"]

#: Most product nodes one rule may have (n^(C-1)); beyond it use quasi-Monte Carlo.
MAX_NODES = 100_000


@lru_cache(maxsize=16)
def _rule(C: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(B, Z, w)``: the basis (C, C-1), nodes (n^(C-1), C-1) and weights (n^(C-1),)."""
    B, _ = np.linalg.qr(np.eye(C) - 1.0 / C)  # its first C-1 columns span 1's complement
    B = np.ascontiguousarray(B[:, : C - 1])
    x, w = np.polynomial.hermite_e.hermegauss(n)  # nodes of exp(-z^2 / 2)
    w = w / w.sum()
    grids = np.meshgrid(*([x] * (C - 1)), indexing="ij")
    Z = np.stack([g.ravel() for g in grids], axis=1)
    W = np.ones(1)
    for _ in range(C - 1):
        W = np.multiply.outer(W, w).ravel()
    for a in (B, Z, W):
        a.setflags(write=False)
    return B, Z, W


def gauss_hermite_nodes(C: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The product rule for ``C`` classes with ``n`` nodes per dimension (cached, read-only).

    Returns
    -------
    B : ndarray (C, C-1)
        Orthonormal basis of the complement of ``1``.
    Z : ndarray (n^(C-1), C-1)
        Standard-normal nodes.
    w : ndarray (n^(C-1),)
        Weights, summing to 1.

    Raises
    ------
    InputError
        ``C < 2``, ``n < 1``, or more than :data:`MAX_NODES` nodes.
    """
    C, n = int(C), int(n)
    if C < 2 or n < 1:
        raise InputError(f"a Gauss-Hermite softmax rule needs C >= 2 classes and n >= 1 nodes, "
                         f"got C = {C}, n = {n}")
    if n ** (C - 1) > MAX_NODES:
        raise InputError(f"a product rule of {n} nodes per dimension for {C} classes has "
                         f"{n ** (C - 1)} nodes (at most {MAX_NODES}); use fewer nodes or "
                         "proba_method='qmc'")
    return _rule(C, n)


def softmax_expectation(mean: np.ndarray, cov: np.ndarray, n_quadrature: int = 20
                        ) -> np.ndarray:
    """``E[softmax(f)]`` for ``f ~ N(mean_i, cov_i)`` per row (module docstring).

    Parameters
    ----------
    mean : ndarray (M, C)
        Latent predictive means.
    cov : ndarray (M, C, C)
        Latent predictive covariances (symmetric positive semi-definite).
    n_quadrature : int
        Gauss-Hermite nodes per dimension of the ``C - 1``-dimensional projection.

    Returns
    -------
    ndarray (M, C)
        Class probabilities; each row sums to 1.

    Raises
    ------
    InputError
        Shapes that do not match, non-finite values, or a rule over :data:`MAX_NODES` nodes.
    """
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.ndim != 2 or cov.shape != mean.shape + (mean.shape[1],):
        raise InputError(f"mean must be (M, C) and cov (M, C, C); got {mean.shape} and "
                         f"{cov.shape}")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise InputError("latent predictive mean or covariance holds NaN or inf")
    B, _, _ = gauss_hermite_nodes(mean.shape[1], n_quadrature)
    return softmax_expectation_projected(mean @ B, np.einsum("ci,mcd,dj->mij", B, cov, B),
                                         n_quadrature)


def softmax_expectation_projected(g: np.ndarray, S: np.ndarray, n_quadrature: int = 20
                                  ) -> np.ndarray:
    """:func:`softmax_expectation` from the projection ``g = B^T mu`` (M, C-1), ``S = B^T
    Sigma B`` (M, C-1, C-1), ``B`` the basis of :func:`gauss_hermite_nodes` (what the softmax
    sees; a predictor that forms only these saves the rest).

    Returns
    -------
    ndarray (M, C)
        Class probabilities; each row sums to 1.
    """
    m, k = g.shape
    B, Z, W = gauss_hermite_nodes(k + 1, n_quadrature)
    # a square root that tolerates a singular projection (a noise-free latent): eigh
    lam, U = np.linalg.eigh(0.5 * (S + np.swapaxes(S, 1, 2)))
    R = U * np.sqrt(np.maximum(lam, 0.0))[:, None, :]  # S = R R^T
    BR = np.einsum("ci,mij->mcj", B, R)  # (M, C, C-1): f = B g + B R z (mod 1)
    Bg = g @ B.T  # (M, C)
    Zt = Z.T
    out = np.empty((m, k + 1))
    step = max(1, 65_536 // max(Z.shape[0], 1))
    for i in range(0, m, step):
        f = BR[i:i + step] @ Zt  # (M, C, S): the latent at every node, a class per row
        f += Bg[i:i + step, :, None]
        # the softmax of every node (shifted by its largest entry, as scipy.special.softmax)
        f -= f.max(axis=1, keepdims=True)
        np.exp(f, out=f)
        f /= f.sum(axis=1, keepdims=True)
        np.matmul(f, W, out=out[i:i + step])
    return out


def softmax_expectation_one(g: np.ndarray, S: np.ndarray, n_quadrature: int = 20) -> np.ndarray:
    """:func:`softmax_expectation_projected` of one latent: ``g`` (C-1,), ``S`` (C-1, C-1)
    symmetric (its lower triangle is read).

    The same arithmetic without the batch axis (one streaming classification: fewer, smaller
    array operations); equal to the batched function to rounding
    (``tests/gp/test_softmax_quadrature.py``).

    Returns
    -------
    ndarray (C,)
        Class probabilities, summing to 1.
    """
    B, Zt, W = _rule_t(g.size + 1, int(n_quadrature))
    lam, U = np.linalg.eigh(S)  # the lower triangle, as the batched path's symmetrised S
    R = U * np.sqrt(np.maximum(lam, 0.0))  # S = R R^T (a singular S allowed)
    f = (B @ R) @ Zt  # (C, S): f = B g + B R z (mod 1) at every node, a class per row
    f += (B @ g)[:, None]
    f -= f.max(axis=0)  # the softmax of every node, shifted by its largest entry
    np.exp(f, out=f)
    f /= f.sum(axis=0)
    return f @ W


@lru_cache(maxsize=16)
def _rule_t(C: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gauss_hermite_nodes` (checked) with the nodes transposed, (C-1, n^(C-1))."""
    B, Z, W = gauss_hermite_nodes(C, n)
    Zt = np.ascontiguousarray(Z.T)
    Zt.setflags(write=False)
    return B, Zt, W
