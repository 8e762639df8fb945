"""Solvers for the Laplace Newton systems ``B z = r``, ``B = I + W^1/2 K W^1/2`` (RW Alg. 3.1).

The Laplace code asks one question per Newton step, "solve ``B z = r`` for the current ``W``"
(RW Alg. 3.1, lines 5 and 7), and does not care how it is answered, as GPML's ``infLaplace``
hides the solve behind ``K.fun(W)`` and tinygp keeps its solvers apart from its kernels. Two
answers, behind the one :class:`NewtonSolver` interface:

* :class:`CholeskySolver`: a Cholesky factorisation of ``B`` per step (RW Alg. 3.1, line 5),
  O(N^3) per step;
* :class:`CGSolver`: conjugate gradients with products by the precomputed ``K`` (O(N^2) per
  product) to a relative residual ``rtol``, preconditioned by a rank-r pivoted-Cholesky
  approximation ``K ~ G G^T`` through the Woodbury identity (Gardner et al. 2018, "GPyTorch",
  NeurIPS), warm-started from the previous step's solution, falling back to a Cholesky
  factorisation for a step where CG stalls.

:func:`make_solver` picks one (``"auto"``: CG for N >= 1500). Each solver counts the
factorisations and the products by ``K`` it spent (the benchmarks report them).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from terragp._linalg import cho_solve, cholesky, scale_outer, sym_matvec

__all__ = [
    "CGSolver",
    "CholeskySolver",
    "NewtonSolver",
    "SOLVERS",
    "conjugate_gradients",
    "factor_B",
    "make_solver",
    "pivoted_cholesky",
]

#: Names accepted by :func:`make_solver`.
SOLVERS = ("auto", "cholesky", "cg")
#: ``"auto"`` uses CG from this many training points on.
CG_MIN_N = 1500

Operator = Callable[[np.ndarray], np.ndarray]


def factor_B(K: np.ndarray, sW: np.ndarray) -> tuple[np.ndarray, float]:
    """Cholesky of ``B = I + W^1/2 K W^1/2`` (RW Alg. 3.1, line 5), one N x N buffer.

    Returns the lower factor ``L`` and the jitter added (see :func:`terragp._linalg.cholesky`).
    """
    B = scale_outer(K, sW, add_diagonal=1.0, out=np.empty_like(K))  # [N, N], one pass
    return cholesky(B, overwrite=True, what="B = I + W^1/2 K W^1/2")


class NewtonSolver(Protocol):
    """What the Laplace Newton iteration needs: ``z = B^-1 r`` for the current ``W^1/2``."""

    n_factorisations: int
    n_matvec: int

    def __call__(self, sW: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Solve ``(I + W^1/2 K W^1/2) z = r`` with ``sW = W^1/2`` (N,) and ``r`` (N,)."""
        ...


class CholeskySolver:
    """``B^-1 r`` by one Cholesky factorisation of ``B`` per call (RW Alg. 3.1, lines 5, 7)."""

    def __init__(self, K: np.ndarray) -> None:
        self.K = K
        self.n_factorisations = 0
        self.n_matvec = 0

    def __call__(self, sW: np.ndarray, r: np.ndarray) -> np.ndarray:
        L, _ = factor_B(self.K, sW)  # RW Alg. 3.1, line 5
        self.n_factorisations += 1
        return cho_solve(L, r)  # L^T \ (L \ r), as in line 7


class CGSolver:
    """``B^-1 r`` by preconditioned conjugate gradients with a Cholesky fallback.

    Parameters
    ----------
    K : ndarray (N, N)
        Prior covariance (only products by it are formed).
    rtol : float
        Relative residual of each solve.
    max_iter : int
        CG iteration cap; a solve that misses ``rtol`` within it is redone by Cholesky.
    precond_rank : int
        Rank of the pivoted-Cholesky approximation of ``K`` behind the Woodbury
        preconditioner; 0 disables preconditioning.
    """

    def __init__(self, K: np.ndarray, rtol: float, max_iter: int, precond_rank: int) -> None:
        self.K = K
        self.rtol = float(rtol)
        self.max_iter = int(max_iter)
        self.G = pivoted_cholesky(K, precond_rank) if precond_rank > 0 else None
        self._z = np.zeros(K.shape[0])  # warm start: the previous Newton step's solution
        self.n_factorisations = 0
        self.n_matvec = 0

    def __call__(self, sW: np.ndarray, r: np.ndarray) -> np.ndarray:
        return self.solve_tracking_K(sW, r)[0]

    def solve_tracking_K(self, sW: np.ndarray, r: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray | None]:
        """``z = B^-1 r`` and ``K W^1/2 z``, the product CG forms anyway.

        Each CG product ``B p = p + W^1/2 K W^1/2 p`` computes ``K W^1/2 p``; summing those
        with the CG step lengths gives ``K W^1/2 z`` without one more product by ``K`` (the
        Newton step of RW Alg. 3.1 needs ``K a`` with ``a = b - W^1/2 z``). ``None`` after a
        Cholesky fallback.
        """
        K = self.K
        prec = _woodbury_preconditioner(self.G, sW) if self.G is not None else None
        x = self._z.copy()
        Kx = sym_matvec(K, sW * x)  # K W^1/2 x, kept in step with x (dsymv: half of K)
        res = r - (x + sW * Kx)
        nm = 1
        zr = prec(res) if prec is not None else res
        p = zr.copy()
        rz = float(res @ zr)
        target = (self.rtol * float(np.linalg.norm(r))) ** 2
        ok = float(res @ res) <= target
        for _ in range(self.max_iter):
            if ok:
                break
            Kp = sym_matvec(K, sW * p)
            nm += 1
            Ap = p + sW * Kp
            alpha = rz / float(p @ Ap)
            x += alpha * p
            Kx += alpha * Kp
            res -= alpha * Ap
            ok = float(res @ res) <= target
            zr = prec(res) if prec is not None else res
            rz_new = float(res @ zr)
            p *= rz_new / rz
            p += zr
            rz = rz_new
        self.n_matvec += nm
        if not ok:
            L, _ = factor_B(K, sW)
            self.n_factorisations += 1
            x = cho_solve(L, r)
            del L
            self._z = x
            return x, None
        self._z = x
        return x, Kx


def make_solver(K: np.ndarray, solver: str = "auto", *, cg_tol: float = 1e-9,
                max_cg: int | None = None, precond_rank: int = 300) -> CholeskySolver | CGSolver:
    """The Newton-system solver named by ``solver`` (``"auto"``, ``"cholesky"`` or ``"cg"``).

    ``max_cg`` defaults to ``min(N, 400)`` iterations.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be 'auto', 'cholesky' or 'cg', got {solver!r}")
    n = K.shape[0]
    if solver == "cg" or (solver == "auto" and n >= CG_MIN_N):
        return CGSolver(K, cg_tol, max_cg or min(n, 400), precond_rank)
    return CholeskySolver(K)


def conjugate_gradients(matvec: Operator, r: np.ndarray, x0: np.ndarray, rtol: float,
                        max_iter: int, precond: Operator | None = None
                        ) -> tuple[np.ndarray, int, bool]:
    """(Preconditioned) conjugate gradients for an SPD operator.

    Returns the solution, the number of operator applications and whether the relative
    residual reached ``rtol``.
    """
    x = x0.copy()
    res = r - matvec(x)
    nm = 1
    z = precond(res) if precond is not None else res
    p = z.copy()
    rz = float(res @ z)
    target = (rtol * float(np.linalg.norm(r))) ** 2
    for _ in range(max_iter):
        if float(res @ res) <= target:
            return x, nm, True
        Ap = matvec(p)
        nm += 1
        alpha = rz / float(p @ Ap)
        x += alpha * p
        res -= alpha * Ap
        z = precond(res) if precond is not None else res
        rz_new = float(res @ z)
        p *= rz_new / rz
        p += z
        rz = rz_new
    return x, nm, bool(float(res @ res) <= target)


def pivoted_cholesky(K: np.ndarray, rank: int, rel_tol: float = 1e-8) -> np.ndarray:
    """Greedy pivoted Cholesky ``K ~ G G^T`` with ``G`` (N, r), r <= ``rank``.

    Picks the largest remaining diagonal each step (Harbrecht et al. 2012); stops early when the
    remaining trace falls below ``rel_tol`` of the total. Cost O(N r^2), reads r rows of K.
    """
    n = K.shape[0]
    rank = min(rank, n)
    d = np.array(np.diagonal(K), dtype=float)
    total = float(d.sum())
    GT = np.zeros((rank, n))  # rows are the columns of G: contiguous updates
    for k in range(rank):
        i = int(np.argmax(d))
        if d[i] <= rel_tol * total / n:
            return GT[:k].T
        g = K[i, :] - GT[:k, i] @ GT[:k]  # K symmetric: row i is column i
        g /= math.sqrt(d[i])
        GT[k] = g
        d -= g * g
        d[i] = 0.0
    return GT.T


def _woodbury_preconditioner(G: np.ndarray, sW: np.ndarray) -> Operator:
    """``(I + W^1/2 G G^T W^1/2)^-1 v`` by the Woodbury identity, O(N r) per application."""
    U = G * sW[:, None]  # [N, r]
    S = U.T @ U  # [r, r]
    S[np.diag_indices_from(S)] += 1.0
    Ls, _ = cholesky(S, what="preconditioner I + U^T U")

    def apply(v: np.ndarray) -> np.ndarray:
        return v - U @ cho_solve(Ls, U.T @ v)

    return apply
