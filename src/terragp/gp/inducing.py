"""Inducing inputs for sparse Gaussian processes: k-means++ seeding and pivoted Cholesky.

Both pick ``m`` of the training inputs (so a model with ``m = n`` has the training inputs
themselves, and a sparse model equals the exact one):

- :func:`kmeans_plusplus_inducing`: the k-means++ seeding of Arthur & Vassilvitskii (2007),
  by default their D^2 sampling with one draw per centre (``n_local_trials=1``), or the greedy
  variant that keeps the best of ``2 + log m`` draws (scikit-learn's default); the same indices
  as :func:`sklearn.cluster.kmeans_plusplus` with the same ``n_local_trials`` and seed,
  computed without its per-step checks (the points returned are training inputs, not cluster
  centres);
- :func:`pivoted_cholesky_inducing`: the greedy pivoted Cholesky of ``K(X, X)`` (Harbrecht,
  Peters & Schneider 2012; Fine & Scheinberg 2001): each step takes the input with the largest
  remaining conditional variance ``diag(K - Q)``, ``Q`` the Nystroem approximation on the inputs
  chosen so far. It needs the kernel, and costs O(n m^2).

:func:`select_inducing` dispatches on ``method`` and checks the arguments.
"""

from __future__ import annotations

import numpy as np

from terragp._rng import RNGLike, as_generator
from terragp.errors import InputError
from terragp.gp.kernels import Kernel

__all__ = ["INDUCING_METHODS", "kmeans_plusplus_inducing", "pivoted_cholesky_inducing",
           "select_inducing"]

#: The inducing-input selections :func:`select_inducing` knows.
INDUCING_METHODS = ("kmeans++", "pivoted_cholesky")


def kmeans_plusplus_inducing(X: np.ndarray, m: int, random_state: RNGLike = 0,
                             n_local_trials: int | None = 1) -> np.ndarray:
    """Indices of ``m`` training inputs chosen by k-means++ seeding.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    m : int
        ``1 <= m <= n``; ``m == n`` returns ``arange(n)``.
    random_state : int, Generator or None
    n_local_trials : int or None
        Draws per centre, the best kept (the one that lowers the k-means potential most).
        ``1`` (default) is Arthur & Vassilvitskii's D^2 sampling; ``None`` is the greedy
        ``2 + int(log m)`` of scikit-learn. Greedy seeding is the better start for k-means
        clustering, but inducing inputs need a spread of the inputs, not cluster centres: on
        the seed-000 problem of ``benchmarks/sparse_classifier.py`` (n 6800, m 500) one draw
        gave a higher FITC-Laplace LML on three of three seeds, test ROC AUC within 0.001,
        in half the time (0.22 s -> 0.10 s of CPU, one BLAS thread).

    Returns
    -------
    ndarray of shape (m,), int
        Distinct row indices of ``X``, in the order chosen.
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[0]
    if m == n:
        return np.arange(n)
    if n_local_trials is not None and (isinstance(n_local_trials, bool) or not isinstance(
            n_local_trials, (int, np.integer)) or n_local_trials < 1):
        raise InputError(f"n_local_trials must be an integer >= 1 or None, got "
                         f"{n_local_trials!r}")
    rng = as_generator(random_state)
    trials = 2 + int(np.log(m)) if n_local_trials is None else int(n_local_trials)
    idx = _kmeans_plusplus(X, m, np.random.RandomState(int(rng.integers(2**31))), trials)
    if np.unique(idx).size < m:  # duplicated rows can be drawn twice: fill with unused rows
        seen = list(dict.fromkeys(idx.tolist()))
        rest = np.setdiff1d(np.arange(n), seen)
        idx = np.array(seen + rng.permutation(rest)[: m - len(seen)].tolist(), dtype=int)
    return idx


def _kmeans_plusplus(X: np.ndarray, m: int, rs: np.random.RandomState,
                     trials: int) -> np.ndarray:
    """k-means++ seeding (Arthur & Vassilvitskii 2007) with ``trials`` draws per centre, step
    for step scikit-learn's ``_kmeans_plusplus`` with unit sample weights and the same draws
    from ``rs``, so the indices are the ones
    ``sklearn.cluster.kmeans_plusplus(X, m, random_state=seed, n_local_trials=trials)``
    returns; without its per-step argument checks, which cost most of its time for a few
    hundred centres.
    """
    n = X.shape[0]
    w = np.ones(n)
    xsq = np.einsum("ij,ij->i", X, X)
    Xt = np.ascontiguousarray(X.T)  # [d, n]
    idx = np.full(m, -1, dtype=int)
    idx[0] = rs.choice(n, p=w / w.sum())
    D = np.empty((trials, n))  # reused every step: no allocation (and page faults) per step

    def sq_dist(rows: np.ndarray, out: np.ndarray) -> np.ndarray:
        # ||X[rows] - X||^2 as scikit-learn forms it: -2 X_c X^T + |x_c|^2 + |x|^2, >= 0
        Xc = X[rows]
        np.matmul(Xc, Xt, out=out)
        out *= -2.0
        out += np.einsum("ij,ij->i", Xc, Xc)[:, None]
        out += xsq[None, :]
        return np.maximum(out, 0.0, out=out)

    closest = sq_dist(idx[:1], np.empty((1, n)))[0].copy()  # [n]
    pot = float(closest @ w)
    cum = np.empty(n)
    for c in range(1, m):
        rand = rs.uniform(size=trials) * pot
        np.cumsum(closest, out=cum)  # unit weights: w * closest is closest, exactly
        cand = np.searchsorted(cum, rand)
        np.clip(cand, None, n - 1, out=cand)
        sq_dist(cand, D)  # [trials, n]
        np.minimum(closest[None, :], D, out=D)
        cand_pot = D @ w
        best = int(np.argmin(cand_pot))
        pot = float(cand_pot[best])
        closest[:] = D[best]
        idx[c] = cand[best]
    return idx


def pivoted_cholesky_inducing(X: np.ndarray, m: int, kernel: Kernel,
                              tol: float = 0.0) -> np.ndarray:
    """Indices of ``m`` training inputs chosen by the greedy pivoted Cholesky of ``K(X, X)``.

    Step ``j`` takes the pivot ``i = argmax d``, with ``d = diag(K) - sum_k L[:, k]^2`` the
    conditional variance of each input given the pivots so far, and appends the column
    ``L[:, j] = (K[:, i] - L[:, :j] L[i, :j]^T) / sqrt(d_i)``. Deterministic.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    m : int
        ``1 <= m <= n``.
    kernel : Kernel
        The GP's kernel (its current hyperparameters).
    tol : float
        Stop early once ``max d <= tol * max diag(K)`` (the rest is already explained); the
        indices chosen until then are returned (fewer than ``m`` only if ``tol > 0``, or when
        ``K`` is exhausted numerically).

    Returns
    -------
    ndarray of shape (<= m,), int
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[0]
    d = np.array(kernel.diag(X), dtype=float)
    dmax0 = float(d.max()) if n else 0.0
    L = np.zeros((n, m))
    piv: list[int] = []
    for j in range(m):
        i = int(np.argmax(d))
        if d[i] <= max(tol * dmax0, np.finfo(float).eps * dmax0 * n):
            break
        k_i = np.asarray(kernel(X, X[i:i + 1]), dtype=float)[:, 0]
        col = (k_i - L[:, :j] @ L[i, :j]) / np.sqrt(d[i])
        L[:, j] = col
        d = d - col ** 2
        d[i] = -np.inf  # never pick a pivot twice
        d[piv] = -np.inf
        piv.append(i)
    if len(piv) < m and tol == 0.0:  # numerically exhausted: fill deterministically
        rest = np.setdiff1d(np.arange(n), piv)
        piv.extend(rest[: m - len(piv)].tolist())
    return np.array(piv, dtype=int)


def select_inducing(X: np.ndarray, m: int, method: str = "kmeans++",
                    kernel: Kernel | None = None, random_state: RNGLike = 0) -> np.ndarray:
    """Indices of ``m`` training inputs to use as inducing inputs.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    m : int
        Number of inducing inputs, ``1 <= m``; ``m >= n`` gives every training input.
    method : {"kmeans++", "pivoted_cholesky"}
    kernel : Kernel, optional
        Needed by ``"pivoted_cholesky"``.
    random_state : int, Generator or None
        Seeds ``"kmeans++"``.

    Returns
    -------
    ndarray of shape (min(m, n),), int

    Raises
    ------
    InputError
        ``m < 1``, an unknown method, or ``"pivoted_cholesky"`` without a kernel.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0:
        raise InputError(f"inducing inputs are chosen from a non-empty (n, d) array; got shape "
                         f"{X.shape}")
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
        raise InputError(f"n_inducing must be an integer >= 1, got {m!r}")
    m = min(int(m), X.shape[0])
    if method == "kmeans++":
        return kmeans_plusplus_inducing(X, m, random_state)
    if method == "pivoted_cholesky":
        if kernel is None:
            raise InputError("inducing method 'pivoted_cholesky' needs the kernel")
        return pivoted_cholesky_inducing(X, m, kernel)
    raise InputError(f"unknown inducing method {method!r}; expected one of {INDUCING_METHODS}")
