"""A fast latent predictor for the exact multi-class Laplace terrain classifier (issue 12).

The exact predictive covariance (RW Alg. 3.4 lines 5-9) costs ``4.5 N^2`` per window (``E_c
k*`` for each class and triangular solves with ``M``: 2.8 ms at N = 1036 on this machine),
the bottleneck of the streaming pipeline. Here the posterior stays the exact one, and so does
the latent mean ``mu* = m* + k*^T a`` (line 4, ``O(N)``), which decides the class. Only the
test cross-covariances in the covariance are projected (Nystroem) on ``m`` inducing inputs
``Z`` chosen among the training inputs by the pivoted Cholesky of ``K``
(:func:`terragp.gp.inducing.pivoted_cholesky_inducing`): ``k* ~ K_NZ K_ZZ^-1 k_Z*``. With
``Q_cc' = delta_cc' E_c - E_c M^-1 E_c'`` (the blocks of ``(K + W^-1)^-1``, RW eq. 3.41) the
covariance of RW eq. 3.43 becomes

    Sigma*_cc' = delta_cc' k(x*, x*) - k_Z*^T G_cc' k_Z*,
    G_cc' = K_ZZ^-1 K_ZN Q_cc' K_NZ K_ZZ^-1                           (m x m, precomputed)

so a window costs one kernel row against the training inputs (the mean needs it anyway) and
``C^2 m^2`` for the covariance (only its ``C - 1`` dimensions the softmax sees are formed).
``m = N`` gives the exact covariance. The projection drops the part of ``k*`` outside the span
of ``K_NZ``; on held-out terrain windows that made the probabilities slightly less confident
(max |dp| 0.030 at m = 400, N = 1036) and left every decision the exact one's
(docs/performance.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from terragp._linalg import cholesky, solve_lower, solve_upper, sym_matvec

__all__ = ["ProjectedLatent", "compile_latent"]


@dataclass
class ProjectedLatent:
    """The precomputed arrays of :func:`compile_latent` (module docstring), in the ``C - 1``
    dimensions the softmax sees (``B``: :func:`terragp.gp.softmax_quadrature.
    gauss_hermite_nodes`): ``g* = B^T mu*`` and ``S* = B^T Sigma* B``.

    Attributes
    ----------
    X_train : ndarray (N, D)
    a : ndarray (N, C)
        ``y - pi`` at the mode: the mean weights (RW Alg. 3.4 line 4).
    idx : ndarray (m,)
        Rows of the inducing inputs among the training inputs.
    G : ndarray (P * m, m)
        ``sum_cc' B_ci B_c'j G_cc'`` for the ``P = k (k + 1) / 2`` pairs ``i <= j`` of the
        ``k = C - 1`` projected dimensions, stacked.
    B : ndarray (C, C - 1)
    kernel, mean : the GP's fitted kernel and mean function
    se : tuple or None
        ``(X_train / l, log c - |X_train / l|^2 / 2, l)`` when the kernel is ``c * SE`` with
        one length scale (its row is then one product and one exp), else None.
    """

    X_train: np.ndarray
    a: np.ndarray
    idx: np.ndarray
    G: np.ndarray
    B: np.ndarray
    kernel: Any
    mean: Any
    se: tuple[np.ndarray, np.ndarray, float] | None = None

    def __post_init__(self) -> None:
        from terragp.gp.means import ZeroMean

        # the c * SE prior variance k(x, x) = c, recovered from the first training input's
        # exponent (the same number for every window: computed once)
        self._kss = (float(np.exp(self.se[1][0] + 0.5 * self.se[0][0] @ self.se[0][0]))
                     if self.se is not None else 0.0)
        # the mean weights in the projected dimensions, a B (N, C-1): g* = k*^T (a B) + m* 1^T B
        self._aB = np.ascontiguousarray(self.a @ self.B)
        self._oneB = self.B.sum(axis=0)  # 1^T B = 0 up to rounding
        self._zero_mean = isinstance(self.mean, ZeroMean)
        # each symmetric G_p (C-ordered block) as the Fortran-ordered G_p^T = G_p: dsymv reads
        # its upper triangle (the lower one of the C-ordered block)
        m = self.idx.size
        self._Gf = [self.G[p * m:(p + 1) * m].T for p in range(self.G.shape[0] // m)]

    def _kernel_rows(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.se is not None:
            Xt, z2, ls = self.se
            u = X / ls
            D = Xt @ u.T
            D += z2[:, None]
            D -= 0.5 * np.einsum("ij,ij->i", u, u)[None, :]
            np.exp(D, out=D)
            return D, np.full(X.shape[0], self._kss)
        with np.errstate(over="ignore", invalid="ignore"):
            return self.kernel(self.X_train, X), self.kernel.diag(X)

    def predict_projected(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``g*`` (M, C-1) and ``S*`` (M, C-1, C-1) at the (standardised) inputs ``X``."""
        k = self.B.shape[1]
        m = self.idx.size
        Ks, kss = self._kernel_rows(X)  # (N, M), (M,)
        with np.errstate(over="ignore", invalid="ignore"):
            ms = self.mean(X)
        g = Ks.T @ self._aB  # line 4, projected
        g += ms[:, None] * self._oneB
        Kz = Ks[self.idx]  # (m, M)
        if Kz.shape[1] == 1:  # one window: k_Z^T G_p k_Z by dsymv (half of G read)
            q = np.array([self._quadratic_forms(Kz[:, 0])])
        else:
            q = np.einsum("pim,im->mp", (self.G @ Kz).reshape(-1, m, Kz.shape[1]), Kz)
        S = np.empty((X.shape[0], k, k))
        p = 0
        for i in range(k):
            for j in range(i, k):
                S[:, i, j] = S[:, j, i] = -q[:, p]
                p += 1
        S[:, np.arange(k), np.arange(k)] += kss[:, None]  # B^T (k** I) B = k** I
        return g, S

    def _quadratic_forms(self, kz: np.ndarray) -> list[float]:
        """``k_Z^T G_p k_Z`` of one window for every pair ``p``: one ``dsymv`` each, which
        reads one triangle of the symmetric ``G_p``, half of ``G``'s memory per window."""
        return [float(kz @ sym_matvec(Gf, kz, lower=False)) for Gf in self._Gf]

    def proba(self, X: np.ndarray, n_quadrature: int = 20) -> np.ndarray:
        """Class probabilities (M, C): :func:`terragp.gp.softmax_quadrature.
        softmax_expectation_projected` of :meth:`predict_projected`."""
        from terragp.gp.softmax_quadrature import softmax_expectation_projected

        if X.shape[0] == 1 and self.se is not None:
            return self.proba_one(X[0], n_quadrature)[None, :]
        g, S = self.predict_projected(X)
        return softmax_expectation_projected(g, S, n_quadrature)

    def proba_one(self, x: np.ndarray, n_quadrature: int = 20) -> np.ndarray:
        """:meth:`proba` of one (standardised) window ``x`` (D,), a ``c * SE`` kernel: the
        same arithmetic on vectors (the streaming pipeline's classification; equal to the
        batched path to rounding, ``tests/motion/test_fast_classifier.py``).

        Returns
        -------
        ndarray (C,)
        """
        from terragp.gp.softmax_quadrature import softmax_expectation_one

        if self.se is None:
            return self.proba(x[None, :], n_quadrature)[0]
        Xt, z2, ls = self.se
        u = x / ls
        ks = Xt @ u  # the kernel row (N,): log c - |x_n - x|^2 / (2 l^2), then its exp
        ks += z2
        ks -= 0.5 * float(u @ u)
        np.exp(ks, out=ks)
        g = ks @ self._aB  # RW Alg. 3.4 line 4, projected
        if not self._zero_mean:
            with np.errstate(over="ignore", invalid="ignore"):
                g += float(self.mean(x[None, :])[0]) * self._oneB
        q = self._quadratic_forms(ks.take(self.idx))
        k = g.size
        S = np.empty((k, k))  # B^T Sigma* B = k** I - k_Z^T G_p k_Z
        p = 0
        for i in range(k):
            for j in range(i, k):
                S[i, j] = S[j, i] = -q[p]
                p += 1
            S[i, i] += self._kss
        return softmax_expectation_one(g, S, n_quadrature)


def _se_parts(kernel: Any, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    from terragp.gp.kernels import ConstantKernel, Product, SquaredExponential

    if not (isinstance(kernel, Product) and isinstance(kernel.k1, ConstantKernel)
            and isinstance(kernel.k2, SquaredExponential) and not kernel.k2.anisotropic):
        return None
    ls = float(np.asarray(kernel.k2.length_scale, dtype=float).ravel()[0])
    Xt = np.ascontiguousarray(X / ls)
    z2 = np.log(float(kernel.k1.constant_value)) - 0.5 * np.einsum("ij,ij->i", Xt, Xt)
    return Xt, z2, ls


def compile_latent(gp: Any, n_inducing: int) -> ProjectedLatent:
    """Precompute the projected predictor of an exact multi-class :class:`~terragp.gp.
    GPClassifier` with ``n_inducing`` inducing inputs (at most N; ``O(C N^2 m)`` once).

    Raises
    ------
    ValueError
        ``gp`` is not a fitted exact multi-class classifier.
    """
    from terragp.gp.inducing import pivoted_cholesky_inducing
    from terragp.gp.inference import MulticlassPosterior
    from terragp.gp.softmax_quadrature import gauss_hermite_nodes

    post = getattr(gp, "posterior_", None)
    if not isinstance(post, MulticlassPosterior):
        raise ValueError("the projected latent predictor needs a fitted exact multi-class "
                         "GPClassifier")
    X = gp.X_train_
    N, C = post.a.shape
    m = max(1, min(int(n_inducing), N))
    idx = np.sort(pivoted_cholesky_inducing(X, m, gp.kernel_))
    with np.errstate(over="ignore", invalid="ignore"):
        Knz = gp.kernel_(X, X[idx])  # (N, m)
    Kzz = Knz[idx]
    Lz, _ = cholesky(0.5 * (Kzz + Kzz.T), what="K_ZZ of the projected terrain classifier")
    P = solve_upper(Lz, solve_lower(Lz, Knz.T)).T  # K_NZ K_ZZ^-1, (N, m)
    EP = [post.E[c] @ P for c in range(C)]  # E_c K_NZ K_ZZ^-1
    H = [solve_lower(post.M_chol, EP[c]) for c in range(C)]  # M^-1/2 E_c P
    G = np.empty((C, C, m, m))
    for c in range(C):
        for c2 in range(c, C):
            g = -(H[c].T @ H[c2])
            if c2 == c:
                g += P.T @ EP[c]
            G[c, c2] = g
            G[c2, c] = g.T
    B, _, _ = gauss_hermite_nodes(C, 1)
    k = C - 1
    Gp = [np.einsum("a,b,abxy->xy", B[:, i], B[:, j], G) for i in range(k) for j in range(i, k)]
    Gp = [0.5 * (x + x.T) for x in Gp]
    return ProjectedLatent(X, np.asarray(post.a, dtype=float), idx,
                           np.ascontiguousarray(np.vstack(Gp)), np.asarray(B), gp.kernel_,
                           gp.mean_, _se_parts(gp.kernel_, X))
