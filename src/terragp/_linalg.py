"""The one home for terragp's dense linear algebra and numerical safety (a base module).

Every Cholesky factorisation in terragp (the GP core, the unscented Kalman filter, the batched
C x C factors of the multi-class predictive integral) goes through :func:`cholesky` or
:func:`batched_cholesky`, which add a bounded jitter to the diagonal when a matrix is numerically
not positive definite and report it (a :class:`~terragp.errors.JitterWarning` naming the matrix
and the amount, and the returned jitter), or raise
:class:`~terragp.errors.NotPositiveDefiniteError` past the bound. Each caller keeps its own jitter
schedule through the keyword arguments (start, growth, bound, reference scale). Solves use the
triangular factor (``solve_triangular`` / ``cho_solve``); no explicit inverse appears on a solve
path. Inverses are formed only by :func:`cho_inverse`, for trace terms and the matrices the
book forms too (RW eq. 5.9, Alg. 5.1 line 7 ``R``, Alg. 3.3 line 7 ``E_c``), as scikit-learn
and GPML do.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import lapack, solve_triangular

from terragp.errors import JitterWarning, NotPositiveDefiniteError

__all__ = [
    "batched_cholesky",
    "cholesky",
    "small_cholesky",
    "cho_solve",
    "cho_inverse",
    "cholesky_append",
    "assemble_lower",
    "mirror_lower",
    "sym_matvec",
    "scale_outer",
    "sym_lower_inner",
    "sym_lower_rowsums",
    "solve_lower",
    "solve_upper",
    "logdet_from_cholesky",
    "JITTER_START",
    "JITTER_MAX",
]

#: First jitter tried, relative to the mean diagonal (scaled by the dtype's resolution).
JITTER_START = 1e-10
#: Largest jitter allowed, relative to the mean diagonal.
JITTER_MAX = 1e-4

_GP_HINT = ("The kernel hyperparameters may be degenerate (duplicate inputs and no noise, a "
            "vanishing length scale) or the inputs badly scaled: add a WhiteKernel or noise term, "
            "or rescale the inputs")


def cholesky(
    A: np.ndarray, *, overwrite: bool = False, max_jitter: float = JITTER_MAX, what: str = "matrix",
    jitter_start: float = JITTER_START, jitter_growth: float = 10.0, scale: float | None = None,
    hint: str = _GP_HINT,
) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of the symmetric positive-definite ``A`` with a bounded jitter.

    On failure the diagonal gets a jitter ``eps * scale``, ``eps`` growing by ``jitter_growth``
    from ``jitter_start`` up to ``max_jitter``; the jitter used is returned and reported with a
    :class:`~terragp.errors.JitterWarning`.

    Parameters
    ----------
    A : ndarray (N, N)
        Symmetric; only its lower triangle is read.
    overwrite : bool
        Let LAPACK factorise ``A`` in place (saves one N x N matrix). ``A`` is garbage afterwards.
    max_jitter : float
        Largest jitter relative to ``scale`` before giving up (0: no jitter at all).
    what : str
        Name of the matrix in warnings and errors.
    jitter_start, jitter_growth : float
        First relative jitter tried and its growth factor per retry.
    scale : float, optional
        Reference scale of the jitter; default the mean absolute diagonal (1 if that is 0).
    hint : str
        What to do, appended to the error message.

    Returns
    -------
    L : ndarray (N, N)
        Lower triangular (strict upper triangle zero), ``L @ L.T == A + jitter * I``.
    jitter : float
        Absolute jitter added to the diagonal (0.0 if none was needed).

    Raises
    ------
    NotPositiveDefiniteError
        If the factorisation fails even with the largest jitter.
    """
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"{what} must be square, got shape {A.shape}")
    n = A.shape[0]
    if n == 0:
        return np.zeros((0, 0)), 0.0
    if not np.all(np.isfinite(np.diagonal(A))):
        raise NotPositiveDefiniteError(f"{what} has non-finite values on its diagonal")
    diag = np.array(np.diagonal(A))
    if scale is None:
        scale = float(np.mean(np.abs(diag))) or 1.0
    # A C-ordered symmetric matrix is its own transpose: factorise the F-ordered view in place.
    if overwrite and A.flags.c_contiguous:
        work = A.T
    elif overwrite and A.flags.f_contiguous:
        work = A
    else:
        work = np.array(A, order="F", copy=True)
    jitter = 0.0
    eps = jitter_start
    while True:
        # clean=0: on failure the strict upper triangle must survive to rebuild the matrix.
        L, info = lapack.dpotrf(work, lower=1, overwrite_a=1, clean=0)
        if info == 0:
            _zero_strict_upper(L)
            if jitter > 0.0:
                warnings.warn(
                    f"{what} was not numerically positive definite; added jitter {jitter:.3g} "
                    f"({jitter / scale:.1e} of its reference scale {scale:.3g}) to the diagonal",
                    JitterWarning,
                    stacklevel=2,
                )
            return L, jitter
        if info < 0:  # pragma: no cover - a bug, not a user error
            raise RuntimeError(f"dpotrf: argument {-info} invalid")
        if eps > max_jitter:
            tried = (f"even with a jitter of {max_jitter:.0e} times {scale:.3g}" if max_jitter > 0
                     else "(no jitter allowed)")
            raise NotPositiveDefiniteError(
                f"{what} ({n} x {n}) is not positive definite {tried}. {hint}"
            )
        # dpotrf overwrote part of the lower triangle; the strict upper one is intact.
        upper = np.triu(L, 1)
        work = upper + upper.T
        work = np.asfortranarray(work)
        jitter = eps * scale
        work[np.diag_indices(n)] = diag + jitter
        eps *= jitter_growth


def batched_cholesky(
    A: np.ndarray, *, what: str = "matrices",
    rel_jitters: tuple[float, ...] = (1e-12, 1e-10, 1e-8, 1e-6),
) -> np.ndarray:
    """Lower Cholesky factors of a stack of small symmetric PSD matrices ``A`` (M, C, C).

    ``A`` is symmetrised first. When a factor fails, the whole stack is retried with a jitter
    ``eps * trace(A_i) / C`` on every diagonal, ``eps`` from ``rel_jitters``; past the last one
    the factors are symmetric square roots of the PSD part (eigenvalues clipped at 0). Either
    repair is reported with a :class:`~terragp.errors.JitterWarning`.

    Returns
    -------
    ndarray (M, C, C)
        ``S_i`` with ``S_i S_i^T = A_i + jitter_i I`` (or the PSD part of ``A_i``).
    """
    C = A.shape[1]
    sym = 0.5 * (A + np.swapaxes(A, 1, 2))
    scale = np.maximum(np.einsum("icc->i", sym) / C, 1e-300)
    try:
        return np.linalg.cholesky(sym)
    except np.linalg.LinAlgError:
        pass
    for eps in rel_jitters:
        try:
            L = np.linalg.cholesky(sym + (eps * scale)[:, None, None] * np.eye(C))
        except np.linalg.LinAlgError:
            continue
        warnings.warn(f"{what} ({A.shape[0]} of {C} x {C}) were not numerically positive "
                      f"definite; added jitter {eps:.0e} of each one's mean diagonal",
                      JitterWarning, stacklevel=2)
        return L
    warnings.warn(f"{what} ({A.shape[0]} of {C} x {C}) were not positive definite even with "
                  f"a jitter of {rel_jitters[-1]:.0e} of their mean diagonal; using the square "
                  "roots of their positive semidefinite parts", JitterWarning, stacklevel=2)
    w, U = np.linalg.eigh(sym)
    return U * np.sqrt(np.maximum(w, 0.0))[:, None, :]


def small_cholesky(A: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of a small symmetric matrix (its lower triangle is read), or None
    when it is not numerically positive definite.

    One LAPACK call without :func:`cholesky`'s checks and jitter schedule, for a hot loop that
    applies its own schedule on None (the UKF's 5 x 5 state factor, once per command step:
    about 1 us against 5 us for ``np.linalg.cholesky``).
    """
    L, info = lapack.dpotrf(A, lower=1, clean=1)
    return L if info == 0 else None


def _zero_strict_upper(L: np.ndarray) -> None:
    """Zero the strict upper triangle in place, column by column (no index temporaries)."""
    if L.flags.f_contiguous:
        for j in range(1, L.shape[1]):
            L[:j, j] = 0.0
    else:  # pragma: no cover - dpotrf returns F-ordered arrays
        for i in range(L.shape[0] - 1):
            L[i, i + 1:] = 0.0


def solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``L X = B`` for lower-triangular ``L``."""
    return solve_triangular(L, B, lower=True, check_finite=False)


def solve_upper(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``L.T X = B`` for lower-triangular ``L``."""
    return solve_triangular(L, B, lower=True, trans="T", check_finite=False)


def cho_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) X = B`` (RW notation ``L^T \\ (L \\ B)``)."""
    return solve_upper(L, solve_lower(L, B))


def cho_inverse(L: np.ndarray, *, overwrite: bool = False, mirror: bool = True) -> np.ndarray:
    """``(L L^T)^{-1}`` from its lower factor (LAPACK ``dpotri``), for trace terms only.

    ``dpotri`` costs ``2 n^3 / 3`` flops, two Cholesky-equivalents. The lower triangle it
    returns is mirrored in place, block by block, without an ``n x n`` temporary (unless
    ``mirror=False``).

    Parameters
    ----------
    L : ndarray (N, N)
        Lower Cholesky factor.
    overwrite : bool
        Let LAPACK overwrite ``L`` when it is Fortran-ordered (``L`` is garbage afterwards).
    mirror : bool
        ``False``: return only the lower triangle, the strict upper one zero. ``dpotri``
        leaves the input's strict upper triangle as it was, so ``L`` must have a zero strict
        upper triangle, as every factor of :func:`cholesky` has (a first row that is not zero
        is caught and the triangle zeroed). The symmetric inverse is then read by
        :func:`sym_matvec`, :func:`sym_lower_inner` and :func:`sym_lower_rowsums` without
        the mirroring pass.

    Returns
    -------
    ndarray (N, N)
        The symmetric inverse (or its lower triangle), Fortran-ordered.
    """
    Lf = np.asfortranarray(L)
    inv, info = lapack.dpotri(Lf, lower=1, overwrite_c=int(overwrite and Lf is L))
    if info != 0:  # pragma: no cover
        raise NotPositiveDefiniteError(f"dpotri failed with info={info}")
    if mirror:
        mirror_lower(inv)
    elif inv.shape[0] > 1 and np.any(inv[0, 1:]):  # an input whose upper triangle is not 0
        _zero_strict_upper(inv)
    return inv


def _blas_view(A: np.ndarray, lower: bool) -> tuple[np.ndarray, int]:
    """A Fortran-ordered view of ``A`` and the BLAS ``lower`` flag that names the same
    triangle (a C-ordered array is the transpose of its Fortran view)."""
    if A.flags.f_contiguous:
        return A, int(lower)
    if A.flags.c_contiguous:
        return A.T, int(not lower)
    return np.asfortranarray(A), int(lower)


def scale_outer(A: np.ndarray, d: np.ndarray, *, add_diagonal: float = 0.0,
                out: np.ndarray | None = None, lower_only: bool = False,
                block: int = 1 << 15) -> np.ndarray:
    """``diag(d) A diag(d) + add_diagonal I`` into ``out`` (default: in place), in one pass.

    Column blocks (of ``A``'s memory order) are scaled by ``d_i d_j`` while in cache, instead
    of one pass by rows and one by columns. ``out`` keeps ``A``'s memory order.
    ``lower_only`` (a Fortran-ordered ``A`` in place): only the lower triangle is scaled (the
    strict upper one is left as it is).
    """
    n = A.shape[0]
    if out is None:
        out = A
    At, Ot = (A.T, out.T) if A.flags.c_contiguous else (A, out)  # columns contiguous
    if lower_only and not (out is A and A.flags.f_contiguous):
        raise ValueError("lower_only scales a Fortran-ordered matrix in place")
    cols = max(1, block // max(n, 1))
    for j0 in range(0, A.shape[1], cols):
        j1 = min(A.shape[1], j0 + cols)
        if lower_only:  # rows j0: of the column block hold its lower-triangle part
            o = Ot[j0:, j0:j1]
            o *= d[j0:, None]
            o *= d[None, j0:j1]
            continue
        o = Ot[:, j0:j1]
        np.multiply(At[:, j0:j1], d[:, None], out=o)
        o *= d[None, j0:j1]
        if add_diagonal:
            o[np.arange(j0, j1), np.arange(j1 - j0)] += add_diagonal
    return out


def sym_matvec(A: np.ndarray, x: np.ndarray, *, lower: bool = True) -> np.ndarray:
    """``A x`` for a symmetric ``A`` of which only the ``lower`` (else upper) triangle is read.

    BLAS ``dsymv`` reads half the matrix: about twice as fast as ``A @ x`` on an N x N matrix
    that does not fit in cache (products by ``K`` are memory-bound). ``x`` (N,) or (N, k);
    a few columns go one ``dsymv`` each (faster than one ``dsymm`` for k <= 8).
    """
    from scipy.linalg.blas import dsymm, dsymv

    Af, lo = _blas_view(A, lower)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        return dsymv(1.0, Af, x, lower=lo)
    if x.shape[1] > 8:
        return dsymm(1.0, Af, np.asfortranarray(x), lower=lo)
    return np.column_stack([dsymv(1.0, Af, np.ascontiguousarray(x[:, j]), lower=lo)
                            for j in range(x.shape[1])])


def _lower_blocks(Al: np.ndarray, M: np.ndarray, block: int = 1 << 15):
    """Column blocks ``(j0, j1, a, m)`` of the lower triangle: ``a = Al[j0:, j0:j1]`` of the
    Fortran-ordered ``Al`` and the same entries ``m`` of the symmetric ``M`` (read by rows of
    a C-ordered ``M``, ``M = M^T``), both contiguous in memory; the strict upper triangle of
    ``Al`` (zero) is never read."""
    Af = Al if Al.flags.f_contiguous else np.asfortranarray(Al)
    Mf = M if M.flags.f_contiguous else M.T  # M symmetric: M.T[i, j] = M[i, j]
    n = Af.shape[0]
    cols = max(1, block // max(n, 1))
    for j0 in range(0, n, cols):
        j1 = min(n, j0 + cols)
        yield j0, j1, Af[j0:, j0:j1], Mf[j0:, j0:j1]


def sym_lower_inner(Al: np.ndarray, M: np.ndarray) -> float:
    """``sum_ij A_ij M_ij`` for symmetric ``A`` given by ``Al``, its lower triangle with a zero
    strict upper one (:func:`cho_inverse` with ``mirror=False``), and a symmetric ``M``.

    ``= 2 sum_{i >= j} A_ij M_ij - sum_i A_ii M_ii``, by column blocks of the lower triangle
    only: half of each matrix is read, and no temporary.
    """
    tot = 0.0
    for _, _, a, m in _lower_blocks(Al, M):
        tot += float(np.einsum("ij,ij->", a, m))
    return 2.0 * tot - float(np.diagonal(Al) @ np.diagonal(M))


def sym_lower_rowsums(Al: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Row sums of ``A * M`` (element-wise) for symmetric ``A`` given by its lower triangle
    ``Al`` (zero strict upper) and a symmetric ``M``: the lower triangle's row sums plus its
    column sums minus the diagonal, by column blocks of the lower triangle (half of each
    matrix is read; the temporaries are one block)."""
    n = Al.shape[0]
    out = -(np.diagonal(Al) * np.diagonal(M))
    for j0, j1, a, m in _lower_blocks(Al, M):
        p = a * m  # [n - j0, j1 - j0], in cache
        out[j0:] += p.sum(axis=1)
        out[j0:j1] += p.sum(axis=0)
    assert out.shape == (n,)
    return out


def mirror_lower(A: np.ndarray, block: int = 256) -> np.ndarray:
    """Copy the lower triangle of the square ``A`` onto its upper one, in place; returns ``A``.

    Works block column by block column (a ``block x N`` temporary at most).
    """
    n = A.shape[0]
    for j0 in range(0, n, block):
        j1 = min(j0 + block, n)
        d = A[j0:j1, j0:j1]
        d[...] = np.tril(d) + np.tril(d, -1).T
        A[j0:j1, j1:] = A[j1:, j0:j1].T
    return A


def cholesky_append(L11: np.ndarray, A21: np.ndarray, A22: np.ndarray, *,
                    what: str = "matrix") -> tuple[np.ndarray, np.ndarray, float]:
    """The new blocks of the Cholesky factor of ``[[A11, A21^T], [A21, A22]]`` given
    ``L11 L11^T = A11``: the block (rank-k) extension, ``O(n^2 k)``.

    ``L21 = A21 L11^-T`` (one triangular solve with k right-hand sides) and
    ``L22 L22^T = A22 - L21 L21^T`` (a k x k Cholesky), so that
    ``[[L11, 0], [L21, L22]]`` is the factor of the whole matrix (Golub & Van Loan, sec. 4.2).

    Parameters
    ----------
    L11 : ndarray (N, N)
        Lower factor of the leading block.
    A21 : ndarray (K, N)
        New rows of the matrix, left of the diagonal block.
    A22 : ndarray (K, K)
        New diagonal block.
    what : str
        Name of the matrix in warnings and errors.

    Returns
    -------
    L21 : ndarray (K, N)
    L22 : ndarray (K, K)
        Lower triangular.
    jitter : float
        Jitter added to the Schur complement ``A22 - L21 L21^T`` (see :func:`cholesky`).
    """
    L21 = solve_lower(L11, A21.T).T  # L11 L21^T = A21^T
    S = A22 - L21 @ L21.T
    L22, jitter = cholesky(S, overwrite=True, what=f"{what} (new block)")
    return L21, L22, jitter


def assemble_lower(L11: np.ndarray, L21: np.ndarray, L22: np.ndarray) -> np.ndarray:
    """``[[L11, 0], [L21, L22]]`` as one Fortran-ordered array (one copy of ``L11``)."""
    n, k = L11.shape[0], L22.shape[0]
    L = np.zeros((n + k, n + k), order="F")
    L[:n, :n] = L11
    L[n:, :n] = L21
    L[n:, n:] = L22
    return L


def logdet_from_cholesky(L: np.ndarray) -> float:
    """``log |L L^T| = 2 sum log diag L``."""
    return 2.0 * float(np.sum(np.log(np.diagonal(L))))
