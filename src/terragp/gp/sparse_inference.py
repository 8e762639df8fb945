"""Sparse Laplace inference: the FITC prior under the Laplace approximation, binary and softmax.

Why FITC under Laplace
----------------------
terragp's classifiers are Laplace approximations (RW ch. 3); the inducing-point approximations
that keep that core are those that replace the prior covariance ``K`` by a cheaper one
(Quinonero-Candela & Rasmussen 2005, "QCR"). We use FITC (QCR sec. 6; Snelson & Ghahramani
2006), the prior ``K ~ Kt = Q + Lambda`` with ``Q = K_nu K_uu^-1 K_un`` and ``Lambda =
diag(K - Q)``, exactly what GPML's ``infFITC_Laplace`` does: every Laplace formula of RW Alg.
3.1-3.4 and 5.1 holds with ``K`` replaced by ``Kt``, and because ``Kt`` is a diagonal plus a
rank-m matrix each one costs O(n m^2) by the Woodbury identity. FITC keeps the exact prior
variances ``diag(Kt) = diag(K)`` (DTC would shrink them to ``diag(Q)``, which makes the latent
overconfident away from the inducing inputs); its LML is the Laplace LML of the FITC model, so
the existing optimiser path fits the hyperparameters from it. With the inducing inputs equal to
the training inputs ``Q = K``, ``Lambda = 0`` and everything equals the exact model. A
variational bound (SVGP, Hensman et al. 2015) would need its own q(u) optimisation and would
not reduce to our exact estimator.

Notation (GPflow style shapes): N training inputs, M inducing inputs, C classes.
``V = L_uu^-1 K_un`` [M, N] with ``L_uu L_uu^T = K_uu + jitter I``, so ``Q = V^T V``;
``Kt = diag(lam) + V^T V``.

Binary Newton (RW Alg. 3.1 with ``Kt``): ``B = I + W^1/2 Kt W^1/2 = D + U U^T`` with ``D = I +
W Lambda`` (diagonal) and ``U = W^1/2 V^T``; Woodbury gives ``B^-1`` through the M x M matrix
``A = I + V diag(r) V^T``, ``r = W / (1 + W Lambda)``, and
``R = W^1/2 B^-1 W^1/2 = (Kt + W^-1)^-1 = diag(r) - r V^T A^-1 V r``;
``log|B| = sum log(1 + W Lambda) + log|A|`` (determinant lemma).

References
----------
Rasmussen & Williams (2006), Gaussian Processes for Machine Learning, Alg. 3.1-3.4, 5.1, ch. 8.
Quinonero-Candela & Rasmussen (2005), A unifying view of sparse approximate Gaussian process
regression, JMLR 6.
Snelson & Ghahramani (2006), Sparse Gaussian processes using pseudo-inputs, NIPS.
Rasmussen & Nickisch (2010), GPML toolbox, ``infFITC_Laplace.m``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dsyrk, dtrsm
from scipy.special import logsumexp, softmax

from terragp._linalg import cho_solve, cholesky, solve_lower
from terragp.errors import ConvergenceWarning
from terragp.gp.inference import halving_step, newton_update, positive_W, stall_message
from terragp.gp.likelihoods import Likelihood
from terragp.gp.solvers import conjugate_gradients

__all__ = [
    "FITC_JITTER",
    "FITCPrior",
    "fitc_prior",
    "SparseLaplacePosterior",
    "sparse_laplace_binary",
    "sparse_laplace_binary_at_mode",
    "sparse_laplace_binary_predict",
    "SparseMulticlassPosterior",
    "sparse_laplace_multiclass",
    "sparse_laplace_multiclass_at_mode",
    "sparse_laplace_multiclass_predict",
]

#: Jitter added to ``K_uu`` relative to its mean diagonal (part of the model: the LML gradient
#: includes it).
FITC_JITTER = 1e-8


# --------------------------------------------------------------------------------------------
# The FITC prior
# --------------------------------------------------------------------------------------------
@dataclass
class FITCPrior:
    """``Kt = diag(lam) + V^T V`` (QCR eq. 16-17) with ``V = L_uu^-1 K_un``."""

    Luu: np.ndarray  # [M, M]
    V: np.ndarray  # [M, N]
    lam: np.ndarray  # [N], diag(K - Q) >= 0
    kdiag: np.ndarray  # [N], diag(K)
    jitter: float  # absolute jitter in K_uu

    @property
    def n(self) -> int:
        return self.V.shape[1]

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``Kt x`` for x (N,) or (N, K): O(N M)."""
        if x.ndim == 1:
            return self.lam * x + self.V.T @ (self.V @ x)
        return self.lam[:, None] * x + self.V.T @ (self.V @ x)

    def extend(self, Kun_new: np.ndarray, kdiag_new: np.ndarray) -> FITCPrior:
        """The prior on the training inputs plus k new ones (same inducing inputs): O(k M^2)."""
        V_new = solve_lower(self.Luu, Kun_new)  # [M, k]
        lam_new = np.maximum(kdiag_new - np.einsum("ij,ij->j", V_new, V_new), 0.0)
        return FITCPrior(Luu=self.Luu, V=np.hstack([self.V, V_new]),
                         lam=np.concatenate([self.lam, lam_new]),
                         kdiag=np.concatenate([self.kdiag, kdiag_new]), jitter=self.jitter)


def _solve_lower_inplace(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``L^-1 B`` for a C-ordered ``B`` (M, N), written over ``B`` (BLAS ``dtrsm`` on the
    F-ordered transpose: ``B^T L^-T``), so that no second M x N array is made."""
    if not (B.flags.c_contiguous and B.flags.writeable and B.dtype == np.float64):
        return solve_lower(L, B)
    out = dtrsm(1.0, L, B.T, side=1, lower=1, trans_a=1, overwrite_b=1)
    return out.T


def fitc_prior(Kuu: np.ndarray, Kun: np.ndarray, kdiag: np.ndarray,
               overwrite_Kun: bool = False) -> FITCPrior:
    """Factorise the FITC prior from ``K_uu`` (M, M), ``K_un`` (M, N) and ``diag(K)`` (N,).

    ``K_uu`` gets the fixed jitter :data:`FITC_JITTER` times its mean diagonal (and more, with
    a :class:`~terragp.errors.JitterWarning`, if that is not enough). ``overwrite_Kun``: ``V``
    is computed in the memory of ``K_un``.
    """
    m = Kuu.shape[0]
    jit = FITC_JITTER * (float(np.mean(np.diagonal(Kuu))) or 1.0)
    Kj = np.array(Kuu, dtype=float)
    Kj[np.diag_indices(m)] += jit
    Luu, extra = cholesky(Kj, overwrite=True, what="K_uu (inducing inputs)")
    V = _solve_lower_inplace(Luu, Kun) if overwrite_Kun else solve_lower(Luu, Kun)  # [M, N]
    # Lambda = diag(K - Q) (QCR eq. 16), >= 0 up to rounding
    lam = np.maximum(kdiag - np.einsum("ij,ij->j", V, V), 0.0)
    return FITCPrior(Luu=Luu, V=V, lam=lam, kdiag=np.asarray(kdiag, float), jitter=jit + extra)


def _syrk_A(V: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``A = I + V diag(r) V^T`` [M, M] with one symmetric rank-N update (r >= 0)."""
    sr = np.sqrt(r)
    m, n = V.shape
    A = np.zeros((m, m), order="F")
    step = max(1024, (1 << 22) // max(m, 1))  # column blocks: O(M * step) temporaries
    for i in range(0, n, step):
        Vs = V[:, i:i + step] * sr[None, i:i + step]  # C-ordered: Vs^T is Fortran, no copy
        A = dsyrk(1.0, Vs.T, beta=1.0, c=A, lower=1, trans=1, overwrite_c=1)  # lower Vs Vs^T
    A = np.tril(A) + np.tril(A, -1).T
    A[np.diag_indices(A.shape[0])] += 1.0
    return A


@dataclass
class _Woodbury:
    """``R = (Kt + W^-1)^-1 = diag(r) - r V^T A^-1 V r`` and ``1/2 log|B|``."""

    r: np.ndarray  # [N]
    LA: np.ndarray  # [M, M]
    half_logdet_B: float
    jitter: float

    def R(self, V: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``R x`` for x (N,) or (N, K)."""
        rx = self.r * x if x.ndim == 1 else self.r[:, None] * x
        t = cho_solve(self.LA, V @ rx)
        return rx - (self.r * (V.T @ t) if x.ndim == 1 else self.r[:, None] * (V.T @ t))

    def H(self, V: np.ndarray) -> np.ndarray:
        """``H`` [N, M] with ``R = diag(r) - H H^T``: ``H^T = L_A^-1 V diag(r)``."""
        return solve_lower(self.LA, V * self.r[None, :]).T


def _woodbury(prior: FITCPrior, W: np.ndarray) -> _Woodbury:
    D = 1.0 + W * prior.lam
    r = W / D
    LA, jit = cholesky(_syrk_A(prior.V, r), overwrite=True, what="I + V R V^T (FITC Laplace)")
    half = 0.5 * float(np.sum(np.log(D))) + float(np.sum(np.log(np.diagonal(LA))))
    return _Woodbury(r=r, LA=LA, half_logdet_B=half, jitter=jit)


# --------------------------------------------------------------------------------------------
# Binary
# --------------------------------------------------------------------------------------------
@dataclass
class SparseLaplacePosterior:
    """Binary FITC-Laplace posterior at the mode (the sparse :class:`LaplacePosterior`)."""

    f_hat: np.ndarray  # [N]
    a: np.ndarray  # [N], Kt^-1 (f_hat - m)
    W: np.ndarray  # [N], W+
    grad: np.ndarray  # [N], d log p / df
    d3: np.ndarray  # [N]
    wood: _Woodbury
    alpha_u: np.ndarray  # [M], V grad: latent mean at x* is m* + v*^T alpha_u
    lml: float
    n_newton: int
    converged: bool


def sparse_laplace_binary(prior: FITCPrior, y: np.ndarray, m: np.ndarray,
                          likelihood: Likelihood, *, a0: np.ndarray | None = None,
                          tol: float = 1e-10, max_iter: int = 100,
                          precond_LA: np.ndarray | None = None) -> SparseLaplacePosterior:
    """Mode finding of RW Alg. 3.1 under the FITC prior ``Kt`` (same line search and stopping
    rule as :func:`terragp.gp.inference.laplace_binary`); O(N M^2) per Newton step.

    Parameters
    ----------
    prior : FITCPrior
    y : ndarray (N,)
        Labels in {-1, +1}.
    m : ndarray (N,)
        Prior mean.
    a0 : ndarray (N,), optional
        Warm start ``a = Kt^-1 (f - m)``.
    precond_LA : ndarray (M, M), optional
        The factor ``L_A`` of a nearby posterior (an incremental update's previous fit): the
        Newton steps then solve ``A x = v`` by conjugate gradients preconditioned with it, O(N M)
        per iteration, instead of forming and factorising ``A`` (O(N M^2)). Without it the
        first step factorises ``A`` and every later one is solved so, preconditioned by the
        last factor (a step whose CG does not converge in :data:`_CG_MAX_ITER` iterations
        factorises after all). The solves are inexact (relative residual :data:`_CG_RTOL`),
        but the step is formed from the gradient, so the mode is the same fixed point; the
        posterior is factorised once at it, and that factor's exact Newton step must pass the
        stopping rule too (else Newton goes on from there).
    """
    n = prior.n
    a = np.zeros(n) if a0 is None else np.array(a0, dtype=float)
    Ka = prior.matvec(a) if a0 is not None else np.zeros(n)
    f = Ka + m

    def psi_of(a_: np.ndarray, Ka_: np.ndarray) -> float:
        return -0.5 * float(a_ @ Ka_) + float(np.sum(likelihood.derivatives(y, Ka_ + m)[0]))

    psi = psi_of(a, Ka)
    it = 0
    last = (math.nan, math.nan)  # the last step's gain and latent change
    LA_pre = precond_LA
    while True:
        converged, by_cg = False, False
        while it < max_iter:
            it += 1
            _, d1, d2, d3 = likelihood.derivatives(y, f)
            W, _ = positive_W(d2, d3)  # RW Alg. 3.1, line 4
            # Lines 6-7, a_new = b - R Kt b with b = W (f - m) + d1, as the step from the
            # gradient g = dPsi/df = d1 - a (RW eq. 3.12, Kt^-1 (f - m) = a): since
            # R Kt W = W - R, a_new - a = g - R Kt g. In this form an approximate R (a CG
            # solve) still has its fixed point at g = 0, the mode (inexact Newton).
            g = d1 - a
            Kg = prior.matvec(g)
            if LA_pre is None:
                wood = _woodbury(prior, W)  # line 5 (B through A)
                da = g - wood.R(prior.V, Kg)
                LA_pre, by_cg = wood.LA, False
            else:  # the last factor preconditions CG on A
                Rx, LA_new = _R_cg(prior, W, LA_pre, Kg)
                da = g - Rx
                LA_pre, by_cg = (LA_pre, True) if LA_new is None else (LA_new, False)
            Kda = prior.matvec(da)
            # step halving: Psi must not decrease
            step, a, Ka, psi, converged, last = newton_update(a, Ka, da, Kda, psi, psi_of,
                                                              tol)
            f = Ka + m
            if converged:
                break
            if by_cg and step < 1.0:
                LA_pre = None  # a CG step that had to be shortened: factorise the next one
        post = sparse_laplace_binary_at_mode(prior, y, m, likelihood, a, f, n_newton=it,
                                             converged=converged)
        if not (converged and by_cg) or _at_mode(post, prior, tol):
            break
        LA_pre = post.wood.LA  # an inexact step stalled short of the mode: go on from here
    if not converged:
        warnings.warn(stall_message("sparse Laplace mode finding", max_iter, tol, last),
                      ConvergenceWarning, stacklevel=3)
    return post


def _at_mode(post: SparseLaplacePosterior, prior: FITCPrior, tol: float) -> bool:
    """Whether the exact Newton step at ``post.f_hat`` (from the factor the posterior formed
    there, O(N M)) passes the stopping rule: predicted gain ``g^T Kt da / 2`` below ``tol``
    and latent change ``|Kt da|`` below ``sqrt(tol)``. A step solved by CG can stall (the
    halving line search shortens it) before the mode; the exact step cannot."""
    g = post.grad - post.a
    Kda = prior.matvec(g - post.wood.R(prior.V, prior.matvec(g)))
    return (0.5 * float(g @ Kda) < tol
            and (float(np.max(np.abs(Kda))) if Kda.size else 0.0) < math.sqrt(tol))


#: CG iterations before a step factorises ``A`` after all (about the cost of one ``dsyrk``).
_CG_MAX_ITER = 30
#: Relative residual of a Newton step's CG solve. The step is formed from the gradient, so an
#: inexact solve moves the iterates, not the mode (inexact Newton, Dembo, Eisenstat & Steihaug
#: 1982); the stopping rule and, after it, the exact step at the mode (:func:`_at_mode`)
#: decide convergence.
_CG_RTOL = 1e-6


def _R_cg(prior: FITCPrior, W: np.ndarray, LA0: np.ndarray, x: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray | None]:
    """``R x = r x - r V^T A^-1 V r x`` with ``A^-1`` by CG preconditioned by ``L_A0``
    (and the new factor of ``A`` where CG did not converge and ``A`` was factorised)."""
    V = prior.V
    r = W / (1.0 + W * prior.lam)
    rx = r * x
    rhs = V @ rx

    def A_mv(v: np.ndarray) -> np.ndarray:
        return v + V @ (r * (V.T @ v))

    t0 = cho_solve(LA0, rhs)
    t, _, ok = conjugate_gradients(A_mv, rhs, t0, _CG_RTOL, _CG_MAX_ITER,
                                   precond=lambda v: cho_solve(LA0, v))
    LA = None
    if not ok:  # far from the preconditioner: factorise this once
        LA = cholesky(_syrk_A(V, r), overwrite=True, what="I + V R V^T")[0]
        t = cho_solve(LA, rhs)
    return rx - r * (V.T @ t), LA


def sparse_laplace_binary_at_mode(prior: FITCPrior, y: np.ndarray, m: np.ndarray,
                                  likelihood: Likelihood, a: np.ndarray, f_hat: np.ndarray, *,
                                  n_newton: int = 0, converged: bool = True
                                  ) -> SparseLaplacePosterior:
    """The posterior at a known mode ``f_hat = Kt a + m``: one O(N M^2) factorisation."""
    lp, d1, d2, d3 = likelihood.derivatives(y, f_hat)
    W, d3 = positive_W(d2, d3)
    wood = _woodbury(prior, W)
    # RW Alg. 3.1, line 10: log q = -1/2 a^T (f - m) + sum log p - 1/2 log|B|
    lml = -0.5 * float(a @ (f_hat - m)) + float(np.sum(lp)) - wood.half_logdet_B
    return SparseLaplacePosterior(f_hat=f_hat, a=a, W=W, grad=d1, d3=d3, wood=wood,
                                  alpha_u=prior.V @ d1, lml=lml, n_newton=n_newton,
                                  converged=converged)


def sparse_laplace_binary_predict(post: SparseLaplacePosterior, prior: FITCPrior,
                                  Kus: np.ndarray, kss_diag: np.ndarray, ms: np.ndarray
                                  ) -> tuple[np.ndarray, np.ndarray]:
    """RW Alg. 3.2 lines 4-6 with the FITC cross-covariance ``Q_{n*} = V^T v*``.

    ``v* = L_uu^-1 k_u*``; mean ``m* + v*^T V grad``; variance
    ``k** - v*^T V R V^T v* = k** - |v*|^2 + |L_A^-1 v*|^2`` (``V R V^T = I - A^-1``).
    """
    vs = solve_lower(prior.Luu, Kus)  # [M, M*]
    mean = ms + vs.T @ post.alpha_u
    w = solve_lower(post.wood.LA, vs)
    var = kss_diag - np.einsum("ij,ij->j", vs, vs) + np.einsum("ij,ij->j", w, w)
    return mean, np.maximum(var, 0.0)


# --------------------------------------------------------------------------------------------
# Multi-class, RW Alg. 3.3 / 3.4 with the FITC prior shared by the C latent functions
# --------------------------------------------------------------------------------------------
@dataclass
class SparseMulticlassPosterior:
    """Multi-class FITC-Laplace posterior at the mode; arrays (N, C) by class.

    ``E_c = diag(r_c) - H_c H_c^T`` (RW Alg. 3.3 line 7 with ``Kt``);
    ``sum_c E_c = diag(rho) - Hs Hs^T`` is inverted by Woodbury through ``LS`` (C M x C M).
    """

    f_hat: np.ndarray  # [N, C]
    a: np.ndarray  # [N, C]
    pi: np.ndarray  # [N, C]
    woods: list[_Woodbury]  # C of them (r_c, L_A_c)
    H: list[np.ndarray]  # C x [N, M]
    rho: np.ndarray  # [N]
    LS: np.ndarray  # [C M, C M], chol(I - Hs^T diag(1/rho) Hs)
    lml: float
    n_newton: int
    converged: bool
    alpha_u: np.ndarray | None = None  # [M, C], V a
    T: np.ndarray | None = None  # [C, C, M, M], V E_c (sum E)^-1 E_c' V^T
    _Hs: np.ndarray | None = None  # [N, C M], the H_c side by side (cached)

    def E(self, c: int, x: np.ndarray) -> np.ndarray:
        """``E_c x`` for x (N,) or (N, K)."""
        r, H = self.woods[c].r, self.H[c]
        return (r * x if x.ndim == 1 else r[:, None] * x) - H @ (H.T @ x)

    def sumE_solve(self, x: np.ndarray) -> np.ndarray:
        """``(sum_c E_c)^-1 x`` (Woodbury), x (N,) or (N, K)."""
        if self._Hs is None:
            self._Hs = np.hstack(self.H)  # [N, C M]
        Hs = self._Hs
        xr = x / self.rho if x.ndim == 1 else x / self.rho[:, None]
        t = cho_solve(self.LS, Hs.T @ xr)
        return xr + (Hs @ t) / (self.rho if x.ndim == 1 else self.rho[:, None])


def _multiclass_factors(prior: FITCPrior, pi: np.ndarray
                        ) -> tuple[list[_Woodbury], list[np.ndarray], np.ndarray, np.ndarray,
                                   float]:
    """RW Alg. 3.3 lines 5-10 under ``Kt``: E_c, z_c and the factor of ``sum_c E_c``.

    Returns the C Woodbury factors, the C matrices H_c, rho, L_S and ``1/2 log|I + Kt W|``
    (``sum_c z_c + 1/2 log|sum_c E_c|``).
    """
    C = pi.shape[1]
    woods = [_woodbury(prior, pi[:, c]) for c in range(C)]  # lines 6-8
    H = [w.H(prior.V) for w in woods]
    rho = np.sum([w.r for w in woods], axis=0)  # diag part of sum_c E_c
    Hs = np.hstack(H)  # [N, C M]
    S = -(Hs.T @ (Hs / rho[:, None]))
    S[np.diag_indices(S.shape[0])] += 1.0
    LS, _ = cholesky(S, overwrite=True, what="I - H^T rho^-1 H (sum_c E_c)")  # line 10
    half = (sum(w.half_logdet_B for w in woods) + 0.5 * float(np.sum(np.log(rho)))
            + float(np.sum(np.log(np.diagonal(LS)))))
    return woods, H, rho, LS, half


def _softmax_psi(Y, F, M, a):
    """Psi = -1/2 a^T (f - m) + y^T f - sum_i log sum_c exp f_ic   (RW eq. 3.39)."""
    return (-0.5 * float(np.sum(a * (F - M))) + float(np.sum(Y * F))
            - float(np.sum(logsumexp(F, axis=1))))


def sparse_laplace_multiclass(prior: FITCPrior, Y: np.ndarray, M: np.ndarray, *,
                              a0: np.ndarray | None = None, tol: float = 1e-10,
                              max_iter: int = 100) -> SparseMulticlassPosterior:
    """RW Alg. 3.3 (softmax) under the FITC prior: O(N (C M)^2) per Newton step.

    Parameters
    ----------
    prior : FITCPrior
    Y : ndarray (N, C)
        One-hot labels.
    M : ndarray (N, C)
        Prior means.
    """
    n, C = Y.shape
    a = np.zeros((n, C)) if a0 is None else np.array(a0, dtype=float)
    F = prior.matvec(a) + M
    psi = _softmax_psi(Y, F, M, a)
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        pi = softmax(F, axis=1)  # line 4
        woods, H, rho, LS, _ = _multiclass_factors(prior, pi)
        post = SparseMulticlassPosterior(F, a, pi, woods, H, rho, LS, 0.0, it, False)
        G = F - M
        b = pi * G - pi * np.sum(pi * G, axis=1, keepdims=True) + Y - pi  # line 12
        Kb = prior.matvec(b)
        c_ = np.stack([post.E(c, Kb[:, c]) for c in range(C)], axis=1)  # line 13
        t = post.sumE_solve(np.sum(c_, axis=1))
        a_new = b - c_ + np.stack([post.E(c, t) for c in range(C)], axis=1)  # line 14
        da = a_new - a
        Kda = prior.matvec(da)
        step, a_try, F_try, psi_try = halving_step(
            a, F, da, Kda, psi, lambda a_, F_: _softmax_psi(Y, F_, M, a_))
        gain = psi_try - psi
        dfmax = float(np.max(np.abs(step * Kda)))
        a, F, psi = a_try, F_try, psi_try
        if gain < tol and dfmax < math.sqrt(tol):
            converged = True
            break
    if not converged:
        warnings.warn(f"sparse multi-class Laplace mode finding stopped after {max_iter} Newton "
                      f"iterations without reaching tol={tol:g}", ConvergenceWarning, stacklevel=3)
    return sparse_laplace_multiclass_at_mode(prior, Y, M, a, F, n_newton=it, converged=converged)


def sparse_laplace_multiclass_at_mode(prior: FITCPrior, Y: np.ndarray, M: np.ndarray,
                                      a: np.ndarray, F: np.ndarray, *, n_newton: int = 0,
                                      converged: bool = True) -> SparseMulticlassPosterior:
    """The multi-class posterior at a known mode ``F = Kt a + M`` (no Newton step)."""
    psi = _softmax_psi(Y, F, M, a)
    pi = softmax(F, axis=1)
    woods, H, rho, LS, half = _multiclass_factors(prior, pi)
    # RW Alg. 3.3 line 17 with the full 1/2 log|I + W Kt|
    post = SparseMulticlassPosterior(F, a, pi, woods, H, rho, LS, psi - half, n_newton,
                                     converged)
    post.alpha_u = prior.V @ a  # [M, C]
    return post


def _prediction_factors(post: SparseMulticlassPosterior, prior: FITCPrior) -> np.ndarray:
    """``T[c, c'] = V E_c (sum E)^-1 E_c' V^T`` (C, C, M, M), formed at the first prediction
    (O(C^2 N M^2); the LML and its gradient do not need it)."""
    if post.T is None:
        C = post.pi.shape[1]
        m_ = prior.V.shape[0]
        X = [post.E(c, prior.V.T) for c in range(C)]  # E_c V^T   [N, M]
        T = np.empty((C, C, m_, m_))
        for c2 in range(C):
            S2 = post.sumE_solve(X[c2])  # (sum E)^-1 E_c2 V^T
            for c in range(c2, C):
                T[c, c2] = X[c].T @ S2
                T[c2, c] = T[c, c2].T
        post.T = T
    return post.T


def sparse_laplace_multiclass_predict(post: SparseMulticlassPosterior, prior: FITCPrior,
                                      Kus: np.ndarray, kss_diag: np.ndarray, Ms: np.ndarray
                                      ) -> tuple[np.ndarray, np.ndarray]:
    """RW Alg. 3.4 lines 2-9 with ``k* -> Q_{n*} = V^T v*``: mean (M*, C), cov (M*, C, C).

    ``Sigma*_cc' = delta_cc' (k** - v*^T V E_c V^T v*) + v*^T V E_c (sum E)^-1 E_c' V^T v*``,
    ``V E_c V^T = I - A_c^-1``.
    """
    assert post.alpha_u is not None
    T = _prediction_factors(post, prior)
    C = post.pi.shape[1]
    vs = solve_lower(prior.Luu, Kus)  # [M, M*]
    mean = Ms + vs.T @ post.alpha_u  # line 4 (a = y - pi at the mode)
    ms_ = vs.shape[1]
    cov = np.empty((ms_, C, C))
    vv = np.einsum("ij,ij->j", vs, vs)
    for c in range(C):
        w = solve_lower(post.woods[c].LA, vs)
        cov[:, c, c] = kss_diag - vv + np.einsum("ij,ij->j", w, w)  # line 9
    for c in range(C):  # lines 6-8
        for c2 in range(c, C):
            blk = np.einsum("ij,ij->j", vs, T[c, c2] @ vs)
            if c2 == c:
                cov[:, c, c] += blk
            else:
                cov[:, c, c2] = blk
                cov[:, c2, c] = blk
    return mean, cov

