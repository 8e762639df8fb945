"""Inference: exact GP regression and the Laplace approximation (binary and multi-class).

Pure functions over a precomputed kernel matrix ``K`` (N, N), a prior mean vector ``m`` and the
targets; they return posterior dataclasses, log marginal likelihoods (LML) and LML gradients.
Everything follows Rasmussen & Williams (2006), "RW", algorithm by algorithm; lines are cited.
A non-zero prior mean enters as in GPML: ``f = K a + m`` with ``a = K^-1 (f - m)``.

Binary Newton iterations (RW Alg. 3.1) solve ``B z = r`` with ``B = I + W^1/2 K W^1/2``
through a :class:`~terragp.gp.solvers.NewtonSolver` (a Cholesky factorisation per step, or
preconditioned conjugate gradients: :mod:`terragp.gp.solvers`). Either way the posterior is
factorised once at the mode for the variance and the LML.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.special import logsumexp, softmax

from terragp._linalg import (
    batched_cholesky,
    cho_inverse,
    cho_solve,
    cholesky,
    scale_outer,
    solve_lower,
    sym_lower_inner,
    sym_lower_rowsums,
    sym_matvec,
)
from terragp._rng import RNGLike, as_generator
from terragp.errors import ConvergenceWarning
from terragp.gp._exact_inference import (
    ExactPosterior,
    exact_latent_variance,
    exact_lml_gradient,
    exact_posterior,
    exact_posterior_append,
    exact_predict,
)
from terragp.gp.kernels import GradientTerm
from terragp.gp.likelihoods import Likelihood
from terragp.gp.solvers import CGSolver, factor_B, make_solver

__all__ = [
    "ExactPosterior",
    "exact_posterior",
    "exact_posterior_append",
    "exact_lml_gradient",
    "exact_predict",
    "LaplacePosterior",
    "laplace_binary",
    "laplace_binary_at_mode",
    "laplace_binary_lml_gradient",
    "laplace_binary_predict",
    "positive_W",
    "MulticlassPosterior",
    "laplace_multiclass",
    "laplace_multiclass_at_mode",
    "exact_latent_variance",
    "laplace_multiclass_lml_gradient",
    "laplace_multiclass_predict",
    "multiclass_proba",
]



# Exact regression (RW Alg. 2.1, eq. 5.9): terragp.gp._exact_inference, re-exported here.


# --------------------------------------------------------------------------------------------
# Binary Laplace, RW Alg. 3.1, 3.2, 5.1
# --------------------------------------------------------------------------------------------
@dataclass
class LaplacePosterior:
    """Binary Laplace posterior at the mode ``f_hat``.

    ``L`` is the Cholesky factor of ``B = I + W^1/2 K W^1/2`` at the mode (RW Alg. 3.1, line 5),
    ``grad`` is ``d log p(y | f_hat) / df``.
    """

    f_hat: np.ndarray  # [N]
    a: np.ndarray  # [N], K^-1 (f_hat - m)
    W: np.ndarray  # [N]
    grad: np.ndarray  # [N]
    d3: np.ndarray  # [N]
    L: np.ndarray  # [N, N]
    lml: float
    n_newton: int
    n_factorisations: int
    n_matvec: int
    converged: bool
    jitter: float = 0.0
    info: dict = field(default_factory=dict)
    #: ``-d^2 log p(y | f_hat)`` before :func:`positive_W` clips it (negative where it did);
    #: the implicit term of the LML gradient needs the true Hessian. ``None``: equal to ``W``.
    W_raw: np.ndarray | None = None


def positive_W(d2: np.ndarray, d3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``W+ = max(-d2 log p, 0)`` and the ``d3`` that goes with it (0 where W is clipped).

    For a log-concave likelihood (logistic, probit) ``W >= 0`` and nothing changes. For a
    non-log-concave one (:class:`~terragp.gp.likelihoods.RobustLogistic`) ``W < 0`` at points the
    latent contradicts; ``B = I + W^1/2 K W^1/2`` (RW Alg. 3.1) needs ``W >= 0``. With ``W+`` the
    Newton step is an ascent direction of ``Psi`` (``K^-1 + W+`` is positive definite; the line
    search keeps every step an ascent, and the mode, where ``a = grad log p``, is the same),
    and the Laplace covariance ``(K^-1 + W+)^-1`` is at least as wide as the exact-Hessian one at
    those points: the approximation drops their negative curvature (GPML's ``infLaplace``
    instead keeps ``W < 0`` and factorises with an LU). ``dW+/df = -d3`` where ``W > 0`` and 0
    where it is clipped, which keeps the LML gradient (RW Alg. 5.1, line 9) that of the LML
    computed with ``W+`` in its explicit part; the mode itself moves with the true
    Hessian, so :func:`laplace_binary_lml_gradient` corrects its implicit term at the clipped
    points (``LaplacePosterior.W_raw``).
    """
    W = -d2
    neg = W < 0.0
    if not np.any(neg):
        return W, d3
    return np.where(neg, 0.0, W), np.where(neg, 0.0, d3)



def halving_step(a: np.ndarray, Ka: np.ndarray, da: np.ndarray, Kda: np.ndarray, psi: float,
                 psi_of, max_halvings: int = 30):
    """The Newton step of RW Alg. 3.1 / 3.3 with step halving: the largest ``2^-j`` (``j <
    max_halvings``) whose ``Psi(a + s da)`` does not decrease (to 1e-12 relative), else the
    last one tried. ``psi_of(a, Ka)`` evaluates ``Psi``; ``Ka`` may be ``K a + m`` (the latent)
    or ``K a``, whichever ``psi_of`` takes. Returns ``(step, a_new, Ka_new, psi_new)``; every
    mode finding of :mod:`terragp.gp.inference` and :mod:`terragp.gp.sparse_inference` uses
    it."""
    step = 1.0
    for _ in range(max_halvings):
        a_try = a + step * da
        Ka_try = Ka + step * Kda
        psi_try = psi_of(a_try, Ka_try)
        if psi_try >= psi - 1e-12 * max(1.0, abs(psi)):
            break
        step *= 0.5
    return step, a_try, Ka_try, psi_try


def newton_update(a: np.ndarray, Ka: np.ndarray, da: np.ndarray, Kda: np.ndarray, psi: float,
                  psi_of, tol: float
                  ) -> tuple[float, np.ndarray, np.ndarray, float, bool, tuple[float, float]]:
    """One binary Newton update: :func:`halving_step`, then RW Alg. 3.1's stopping rule (the
    gain of ``Psi`` below ``tol`` and the largest latent change below ``sqrt(tol)``).
    Returns ``(step, a, Ka, psi, converged, (gain, change))``."""
    step, a_new, Ka_new, psi_new = halving_step(a, Ka, da, Kda, psi, psi_of)
    df = float(np.max(np.abs(step * Kda))) if Kda.size else 0.0
    gain = psi_new - psi
    return (step, a_new, Ka_new, psi_new, bool(gain < tol and df < math.sqrt(tol)),
            (gain, df))


def stall_message(what: str, max_iter: int, tol: float, last: tuple[float, float]) -> str:
    """The warning of a binary mode finding that hit its iteration cap, with how far from the
    stopping rule its last step was (a non-log-concave likelihood, whose ``W+`` drops the
    negative curvature, can converge only linearly: a robust GPC of ``reproduce`` needed 89
    exact Newton steps, or 128 with CG-solved ones)."""
    gain, change = last
    return (f"{what} stopped after {max_iter} Newton iterations without reaching tol={tol:g} "
            f"(last step: objective gain {gain:.1e}, largest latent change {change:.1e}); "
            "increase max_iter_newton or check the hyperparameters")


def laplace_binary(K: np.ndarray, y: np.ndarray, m: np.ndarray, likelihood: Likelihood, *,
                   a0: np.ndarray | None = None, tol: float = 1e-10, max_iter: int = 100,
                   solver: str = "auto", cg_tol: float = 1e-9, max_cg: int | None = None,
                   precond_rank: int = 300) -> LaplacePosterior:
    """Mode finding for binary Laplace GPC (RW Alg. 3.1) with a prior mean and a line search.

    Parameters
    ----------
    K : ndarray (N, N)
        Prior covariance of the latent function at the training inputs.
    y : ndarray (N,)
        Labels in {-1, +1} (or real targets for the Gaussian likelihood).
    m : ndarray (N,)
        Prior mean at the training inputs.
    a0 : ndarray (N,), optional
        Warm start ``a = K^-1 (f - m)`` (for example from a previous fit, or the previous
        step of the hyperparameter optimiser); ignored when its objective ``Psi`` is below
        that of ``a = 0``.
    tol : float
        Stop when the objective ``Psi`` improves by less than ``tol`` and the largest latent
        change is below ``sqrt(tol)``.
    max_iter : int
        Newton iteration cap; reaching it issues a :class:`ConvergenceWarning`.
    solver : {"auto", "cholesky", "cg"}
        How the Newton systems are solved (see the module docstring).
    cg_tol, max_cg : float, int
        Relative residual and iteration cap of each CG solve (a solve that misses them falls
        back to a Cholesky factorisation for that Newton step).
    precond_rank : int
        Rank of the pivoted-Cholesky approximation ``K ~ G G^T`` that preconditions CG through
        ``I + W^1/2 G G^T W^1/2`` (Woodbury); 0 disables preconditioning.

    Returns
    -------
    LaplacePosterior
        With ``lml`` the Laplace approximation ``log q(y | X)`` (RW Alg. 3.1, line 10).
    """
    n = K.shape[0]
    a = np.zeros(n) if a0 is None else np.array(a0, dtype=float)
    Ka = sym_matvec(K, a) if a0 is not None else np.zeros(n)
    n_mv = 1 if a0 is not None else 0
    f = Ka + m

    def psi_of(a_: np.ndarray, Ka_: np.ndarray) -> float:
        # Psi(f) = -1/2 a^T (f - m) + log p(y | f)   (RW eq. 3.12 with the prior mean)
        f_ = Ka_ + m
        return -0.5 * float(a_ @ Ka_) + float(np.sum(likelihood.derivatives(y, f_)[0]))

    psi = psi_of(a, Ka)
    if a0 is not None:  # a warm start worse than a = 0 (a far step of the optimiser): drop it
        psi0 = psi_of(np.zeros(n), np.zeros(n))
        if not psi >= psi0:
            a, Ka, psi = np.zeros(n), np.zeros(n), psi0
            f = m.copy()
        elif _at_mode(K, y, f, a, likelihood, tol):  # the warm start is the mode already
            return laplace_binary_at_mode(K, y, m, likelihood, a, f, n_newton=0,
                                          converged=True, n_matvec=n_mv + 1)
    solve = make_solver(K, solver, cg_tol=cg_tol, max_cg=max_cg, precond_rank=precond_rank)
    converged = False
    it = 0
    last = (math.nan, math.nan)  # the last step's gain and latent change
    while it < max_iter:
        it += 1
        _, d1, d2, d3 = likelihood.derivatives(y, f)
        W, _ = positive_W(d2, d3)  # RW Alg. 3.1, line 4 (W+ for a non-log-concave likelihood)
        sW = np.sqrt(W)
        b = W * (f - m) + d1  # line 6 (with the mean)
        Kb = sym_matvec(K, b)
        n_mv += 1
        # lines 5 and 7: a = b - W^1/2 L^T \ (L \ (W^1/2 K b)), the solve by B = L L^T hidden
        z, KsWz = (solve.solve_tracking_K(sW, sW * Kb) if isinstance(solve, CGSolver)
                   else (solve(sW, sW * Kb), None))
        a_new = b - sW * z
        # line 8 (f = K a + m) with a step-halving line search on Psi; K a_new = K a + K da
        da = a_new - a
        if KsWz is None:
            Kda = sym_matvec(K, da)
            n_mv += 1
        else:  # K a_new = K b - K W^1/2 z: CG formed K W^1/2 z already
            Kda = Kb - KsWz - Ka
        # step halving: Psi must not decrease
        _, a, Ka, psi, converged, last = newton_update(a, Ka, da, Kda, psi, psi_of, tol)
        f = Ka + m
        if converged:
            break
    if not converged:
        warnings.warn(stall_message("Laplace mode finding", max_iter, tol, last),
                      ConvergenceWarning, stacklevel=3)
    return laplace_binary_at_mode(K, y, m, likelihood, a, f, n_newton=it, converged=converged,
                                  n_factorisations=solve.n_factorisations,
                                  n_matvec=n_mv + solve.n_matvec)


def _at_mode(K: np.ndarray, y: np.ndarray, f: np.ndarray, a: np.ndarray,
             likelihood: Likelihood, tol: float) -> bool:
    """Whether the Newton step from ``f = K a + m`` is below the stopping rule of
    :func:`laplace_binary` (a warm start at the mode: the same hyperparameters again).

    With ``g = grad Psi = d log p / df - a`` the step is ``df = (K^-1 + W)^-1 g`` and its
    gain ``1/2 g^T (K^-1 + W)^-1 g``; ``(K^-1 + W)^-1 <= K`` (``W >= 0``) bounds the gain by
    ``1/2 g^T K g`` and ``|df|_inf <= |df|_2 <= sqrt(tr(K) g^T K g)``. One product by ``K``.
    Only for a log-concave likelihood (no ``W`` clipped, where ``W+`` would not bound it).
    """
    _, d1, d2, _ = likelihood.derivatives(y, f)
    if np.any(d2 > 0.0):
        return False
    g = d1 - a
    gKg = float(g @ sym_matvec(K, g))
    return (0.5 * gKg < tol
            and math.sqrt(max(gKg, 0.0) * float(np.trace(K))) < math.sqrt(tol))


def laplace_binary_at_mode(K: np.ndarray, y: np.ndarray, m: np.ndarray, likelihood: Likelihood,
                           a: np.ndarray, f_hat: np.ndarray, *, n_newton: int = 0,
                           converged: bool = True, n_factorisations: int = 0,
                           n_matvec: int = 0) -> LaplacePosterior:
    """The binary Laplace posterior at a known mode ``f_hat = K a + m`` (no Newton step).

    Factorises ``B`` once (RW Alg. 3.1, line 5) and evaluates line 10; :func:`laplace_binary`
    ends here, and a saved model is rebuilt here, bit for bit.
    """
    lp, d1, d2, d3 = likelihood.derivatives(y, f_hat)
    W, d3 = positive_W(d2, d3)
    sW = np.sqrt(W)
    L, jitter = factor_B(K, sW)  # line 5 once more, at the mode
    # RW Alg. 3.1, line 10 (a^T (f - m) = (f - m)^T K^-1 (f - m))
    lml = (-0.5 * float(a @ (f_hat - m)) + float(np.sum(lp))
           - float(np.sum(np.log(np.diagonal(L)))))
    return LaplacePosterior(f_hat=f_hat, a=a, W=W, grad=d1, d3=d3, L=L, lml=lml,
                            W_raw=-d2 if np.any(d2 > 0.0) else None,
                            n_newton=n_newton, n_factorisations=n_factorisations + 1,
                            n_matvec=n_matvec, converged=converged, jitter=jitter)


#: Below this ``W_i K_ii`` the diagonal of ``(K^-1 + W)^-1`` at a point whose ``d^3 log p`` is
#: not dominated by ``W_i`` (a probit tail, the clipped edge of a robust likelihood) is computed
#: by a triangular solve instead of the O(N^2) identity (which divides by ``W_i``).
_SMALL_WK = 1e-10


def laplace_binary_lml_gradient(post: LaplacePosterior, K: np.ndarray,
                                kernel_gradients: Iterable[np.ndarray] | Iterable[GradientTerm],
                                mean_gradient: np.ndarray,
                                counts: dict | None = None,
                                overwrite_L: bool = False) -> np.ndarray:
    """RW Alg. 5.1 (lines 7-15), extended with prior-mean hyperparameters as in GPML.

    Lines 3-6 (the mode, ``W``, ``L`` and ``log q``) are the posterior ``post``. The only
    O(N^3) step is the lower triangle of ``B^-1`` from the factor ``L`` of the mode
    (``dpotri``, two Cholesky-equivalents); everything else is O(N^2) per hyperparameter,
    each symmetric matrix read by its lower triangle (:func:`terragp._linalg.sym_matvec`,
    :func:`~terragp._linalg.sym_lower_inner`), without mirroring ``B^-1``:

    * line 7, ``R = W^1/2 B^-1 W^1/2``, scales ``B^-1`` in place;
    * line 8-9, ``diag((K^-1 + W)^-1)``: with ``Sigma = (K^-1 + W)^-1``,
      ``K R = K W^1/2 B^-1 W^1/2 = (I + K W)^-1 K W = Sigma W``, so
      ``W_i Sigma_ii = sum_j K_ij R_ij`` (an element-wise product, not the book's
      ``C = L \\ W^1/2 K``, an N x N triangular solve of three Cholesky-equivalents);
    * lines 12-15, ``s2^T (b - K R b) = (s2 - R K s2)^T b``: two products by vectors once,
      then ``b = dK grad`` and ``tr(R dK)`` (element-wise) per hyperparameter.

    ``kernel_gradients`` holds the matrices ``dK/dtheta_j`` or, cheaper, the
    :class:`~terragp.gp.kernels.GradientTerm` of :meth:`Kernel.value_and_gradient
    <terragp.gp.kernels.Kernel.value_and_gradient>`: a term ``dK = s K`` costs nothing
    more (``tr(R K) = sum_i (K R)_ii`` and ``K [a, grad]`` are shared), a factor term
    ``dK = K * F`` one element-wise product.

    Order: kernel log-hyperparameters, then mean hyperparameters. ``counts`` (optional) gets
    ``"cho_inverse"`` (calls of dpotri) and ``"solve_columns"`` (right-hand sides of the
    few triangular solves of the fallback below). ``overwrite_L``: ``dpotri`` works in the
    factor ``post.L`` itself (no N x N copy); ``post`` cannot be used after that (the
    hyperparameter search, which drops each posterior after its gradient).
    """
    sW = np.sqrt(post.W)
    W, d3 = post.W, post.d3
    # line 7: the lower triangle of B^-1  [N, N], F-ordered
    Rl = cho_inverse(post.L, mirror=False, overwrite=overwrite_L)
    scale_outer(Rl, sW, lower_only=True)  # R = W^1/2 L^T \ (L \ W^1/2), lower triangle
    Kd = np.array(np.diagonal(K))
    # lines 8-9: diag(Sigma) = diag(K R) / W, Sigma = (K^-1 + W)^-1 (see the docstring)
    sig = np.zeros(len(W))
    pos = W > 0.0
    kr = sym_lower_rowsums(Rl, K)
    sig[pos] = kr[pos] / W[pos]
    # where W_i K_ii is tiny the quotient loses digits; there, unless |d3| <= W (logistic:
    # the error is then below rounding), diag(Sigma)_i = K_ii - |L \ (W^1/2 k_i)|^2 directly
    few = (d3 != 0.0) & (W * Kd < _SMALL_WK) & (np.abs(d3) > W)
    if np.any(few):
        idx = np.flatnonzero(few)
        if overwrite_L:  # the factor is gone: factorise B again (rare: probit tails)
            L, _ = factor_B(K, sW)
        else:
            L = post.L
        C = solve_lower(L, K[:, idx] * sW[:, None])
        sig[idx] = Kd[idx] - np.einsum("ij,ij->j", C, C)
        del C
    if counts is not None:
        counts["cho_inverse"] = counts.get("cho_inverse", 0) + 1
        counts["solve_columns"] = counts.get("solve_columns", 0) + int(few.sum())
    # line 9: s2 = d(-1/2 log|B|)/df_hat = 1/2 diag(Sigma) d^3 log p(y|f_hat)
    # (dW/df = -d^3 log p gives the + sign)
    s2 = 0.5 * sig * d3
    t = s2 - sym_matvec(Rl, sym_matvec(K, s2))  # s2^T (b - K R b) = t^T b, lines 14-15
    if post.W_raw is not None:
        t = _clipped_correction(post, K, Rl, t)
    a = post.a
    ag = np.column_stack([a, post.grad])
    tr_RK = float(np.sum(kr))  # tr(R K), the trace of a term dK = s K
    K_ag = None  # K [a, grad], computed once for the terms dK = s K
    grads = []
    for term in _gradient_terms(kernel_gradients):  # lines 11-15, line 11: C = dK/dtheta_j
        if term.matrix is None:  # dK = s K
            if K_ag is None:
                K_ag = sym_matvec(K, ag)
            u, tr = term.scale * K_ag, term.scale * tr_RK
        else:
            dK = term.matrix()
            if term.is_factor:  # dK = K * F, F owned by the term: formed in place
                dK *= K
            u = term.scale * sym_matvec(dK, ag)  # [dK a, dK grad]
            tr = term.scale * sym_lower_inner(Rl, dK)  # tr(R dK)
            del dK
        # line 12: s1 = 1/2 a^T dK a - 1/2 tr(R dK); line 13: b = dK grad
        s1 = 0.5 * float(a @ u[:, 0]) - 0.5 * tr
        grads.append(s1 + float(t @ u[:, 1]))  # line 15
    # mean: explicit a^T dm, implicit through f_hat: df_hat = (I + K W)^-1 dm = dm - K R dm,
    # so s2^T df_hat = t^T dm
    grads.extend(((a + t) @ mean_gradient).tolist())
    return np.asarray(grads, dtype=float)


def _gradient_terms(kernel_gradients: Iterable[np.ndarray] | Iterable[GradientTerm]
                    ) -> Iterator[GradientTerm]:
    """The derivatives as :class:`GradientTerm`, whether given as terms or as matrices."""
    for g in kernel_gradients:
        yield g if isinstance(g, GradientTerm) else GradientTerm(matrix=_matrix_of(g))


def _matrix_of(dK: np.ndarray):
    return lambda: dK  # read only: a plain derivative matrix is not overwritten


def _clipped_correction(post: LaplacePosterior, K: np.ndarray, Rl: np.ndarray,
                        t0: np.ndarray) -> np.ndarray:
    """``(I + W K)^-1 s2`` with the true ``W`` where :func:`positive_W` clipped it.

    The mode moves with theta as ``df_hat = (I + K W)^-1 (dK grad + dm)`` (the implicit function
    theorem on ``f_hat = K grad log p(f_hat) + m``) with the Hessian's ``W``, negative at the
    clipped points ``C``. With ``A = I + K W+`` and ``W = W+ + E_C w_C E_C^T`` (rank |C|),
    Woodbury gives ``(I + W K)^-1 s2 = t0 - G S^-1 w_C K_C^T t0`` with ``t0 = A^-T s2``,
    ``G = A^-T E_C = E_C - R K_C`` and ``S = I + w_C (K_CC - K_C^T R K_C)``, O(N^2 |C|).
    """
    assert post.W_raw is not None
    C = np.flatnonzero(post.W_raw != post.W)
    w = post.W_raw[C] - post.W[C]
    KC = K[:, C]
    RKC = sym_matvec(Rl, KC)  # [N, |C|], R by its lower triangle
    G = -RKC
    G[C, np.arange(C.size)] += 1.0
    S = np.eye(C.size) + w[:, None] * (KC[C] - KC.T @ RKC)
    return t0 - G @ np.linalg.solve(S, w * (KC.T @ t0))


def laplace_binary_predict(post: LaplacePosterior, Ks: np.ndarray, kss_diag: np.ndarray,
                           ms: np.ndarray, want_var: bool = True
                           ) -> tuple[np.ndarray, np.ndarray | None]:
    """RW Alg. 3.2 lines 4-6: latent predictive mean and variance with a prior mean."""
    mean = ms + Ks.T @ post.grad  # line 4: f* = m* + k*^T grad log p(y|f_hat)
    if not want_var:
        return mean, None
    sW = np.sqrt(post.W)
    v = solve_lower(post.L, Ks * sW[:, None])  # line 5
    var = kss_diag - np.einsum("ij,ij->j", v, v)  # line 6
    return mean, np.maximum(var, 0.0)


# --------------------------------------------------------------------------------------------
# Multi-class Laplace, RW Alg. 3.3, 3.4 (one shared K for the C latent functions)
# --------------------------------------------------------------------------------------------
@dataclass
class MulticlassPosterior:
    """Multi-class Laplace posterior at the mode (RW Alg. 3.3); arrays are (N, C) by class."""

    f_hat: np.ndarray  # [N, C]
    a: np.ndarray  # [N, C]
    pi: np.ndarray  # [N, C]
    E: list[np.ndarray]  # C x [N, N]
    M_chol: np.ndarray  # [N, N], chol(sum_c E_c)
    lml: float
    n_newton: int
    converged: bool
    jitter: float = 0.0


def _softmax_terms(Y, F, M, a):
    """Psi = -1/2 a^T (f - m) + y^T f - sum_i log sum_c exp f_ic   (RW eq. 3.39)."""
    return (-0.5 * float(np.sum(a * (F - M))) + float(np.sum(Y * F))
            - float(np.sum(logsumexp(F, axis=1))))


def _multiclass_factors(K: np.ndarray, pi: np.ndarray):
    """RW Alg. 3.3 lines 5-10: E_c, z_c and M = chol(sum_c E_c)."""
    n, C = pi.shape
    E = []
    z = 0.0
    jit = 0.0
    for c in range(C):
        sD = np.sqrt(pi[:, c])
        L, j = factor_B(K, sD)  # line 6: L = chol(I + D_c^1/2 K D_c^1/2)
        jit = max(jit, j)
        Ec = cho_inverse(L)  # line 7: E_c = D_c^1/2 L^T \ (L \ D_c^1/2)
        Ec *= sD[:, None]
        Ec *= sD[None, :]
        E.append(Ec)
        z += float(np.sum(np.log(np.diagonal(L))))  # line 8
    Msum = np.sum(E, axis=0)
    Mc, j = cholesky(Msum, overwrite=True, what="sum_c E_c")  # line 10
    jit = max(jit, j)
    return E, z, Mc, jit


def laplace_multiclass(K: np.ndarray, Y: np.ndarray, M: np.ndarray, *,
                       a0: np.ndarray | None = None, tol: float = 1e-10,
                       max_iter: int = 100) -> MulticlassPosterior:
    """Mode finding for multi-class Laplace GPC with the softmax likelihood (RW Alg. 3.3).

    Parameters
    ----------
    K : ndarray (N, N)
        Covariance shared by the C latent functions.
    Y : ndarray (N, C)
        One-hot labels.
    M : ndarray (N, C)
        Prior means.

    Notes
    -----
    The LML includes the ``log|sum_c E_c|`` part of ``1/2 log|I + W K|``: by the determinant
    lemma ``|I + K W| = prod_c |I + D_c^1/2 K D_c^1/2| * |sum_c E_c|`` (verified against the dense
    ``(NC) x (NC)`` determinant in the tests).
    """
    n, C = Y.shape
    a = np.zeros((n, C)) if a0 is None else np.array(a0, dtype=float)
    F = K @ a + M
    psi = _softmax_terms(Y, F, M, a)
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        pi = softmax(F, axis=1)  # line 4
        E, _, Mc, _ = _multiclass_factors(K, pi)
        G = F - M
        # line 12: b = (D - Pi Pi^T)(f - m) + y - pi   (per point: W_i = diag(pi_i) - pi_i pi_i^T)
        b = pi * G - pi * np.sum(pi * G, axis=1, keepdims=True) + Y - pi
        Kb = K @ b  # [N, C]
        c_ = np.stack([E[c] @ Kb[:, c] for c in range(C)], axis=1)  # line 13: c = E K b
        t = cho_solve(Mc, np.sum(c_, axis=1))  # M^T \ (M \ R^T c)
        a_new = b - c_ + np.stack([E[c] @ t for c in range(C)], axis=1)  # line 14
        da = a_new - a
        Kda = K @ da
        step, a_try, F_try, psi_try = halving_step(
            a, F, da, Kda, psi, lambda a_, F_: _softmax_terms(Y, F_, M, a_))
        gain = psi_try - psi
        dfmax = float(np.max(np.abs(step * Kda)))
        a, F, psi = a_try, F_try, psi_try
        if gain < tol and dfmax < math.sqrt(tol):
            converged = True
            break
    if not converged:
        warnings.warn(f"multi-class Laplace mode finding stopped after {max_iter} Newton "
                      f"iterations without reaching tol={tol:g}", ConvergenceWarning, stacklevel=3)
    return laplace_multiclass_at_mode(K, Y, M, a, F, n_newton=it, converged=converged)


def laplace_multiclass_at_mode(K: np.ndarray, Y: np.ndarray, M: np.ndarray, a: np.ndarray,
                               F: np.ndarray, *, n_newton: int = 0,
                               converged: bool = True) -> MulticlassPosterior:
    """The multi-class Laplace posterior at a known mode ``F = K a + M`` (no Newton step).

    :func:`laplace_multiclass` ends here, and a saved model is rebuilt here, bit for bit.
    """
    psi = _softmax_terms(Y, F, M, a)
    pi = softmax(F, axis=1)
    E, z, Mc, jit = _multiclass_factors(K, pi)
    # RW Alg. 3.3 line 17 with the full 1/2 log|I + W K| = sum_c z_c + sum log diag(M)
    lml = psi - z - float(np.sum(np.log(np.diagonal(Mc))))
    return MulticlassPosterior(f_hat=F, a=a, pi=pi, E=E, M_chol=Mc, lml=lml, n_newton=n_newton,
                               converged=converged, jitter=jit)


def laplace_multiclass_lml_gradient(post: MulticlassPosterior, K: np.ndarray, Y: np.ndarray,
                                    kernel_gradients: Iterable[np.ndarray],
                                    mean_gradient: np.ndarray) -> np.ndarray:
    """Gradient of the multi-class Laplace LML (the multi-class analogue of RW Alg. 5.1).

    ``d log q / d theta = 1/2 a^T dK a - 1/2 tr(Q dK) + s2^T (I + K W)^-1 dK (y - pi)`` with
    ``Q = (K + W^-1)^-1 = E - E R M^-1 R^T E`` (RW eq. 3.41) and
    ``s2 = d(-1/2 log|I + K W|)/df``; for the mean the explicit term is ``a^T dm`` and the implicit
    one ``s2^T (I + K W)^-1 dm``. Order: kernel, then mean hyperparameters (a mean is shared by
    all classes).
    """
    n, C = post.pi.shape
    pi, E, Mc = post.pi, post.E, post.M_chol
    # Sigma = (K^-1 + W)^-1 = K - K Q K; we need its per-point C x C blocks Sigma_i.
    EK = [E[c] @ K for c in range(C)]  # [N, N] each
    V = [solve_lower(Mc, EK[c]) for c in range(C)]  # M^-1/2 E_c K
    Sig = np.empty((n, C, C))
    for c in range(C):
        kek = np.einsum("ij,ij->j", EK[c], K)  # diag(K E_c K)
        for c2 in range(c, C):
            blk = np.einsum("ki,ki->i", V[c], V[c2])
            if c2 == c:
                blk = blk + np.diagonal(K) - kek
            Sig[:, c, c2] = blk
            Sig[:, c2, c] = blk
    del EK, V
    Wi = pi[:, :, None] * np.eye(C)[None] - pi[:, :, None] * pi[:, None, :]  # [N, C, C]
    dSig = np.einsum("icc->ic", Sig)
    # s2[i, c] = -1/2 tr(Sigma_i dW_i/df_ic), dW_i/df_ic = diag(g) - g pi^T - pi g^T, g = W_i[c]
    s2 = -0.5 * (np.einsum("ick,ik->ic", Wi, dSig)
                 - 2.0 * np.einsum("ick,ikl,il->ic", Wi, Sig, pi))
    U = [solve_lower(Mc, E[c]) for c in range(C)]
    Qd = [E[c] - U[c].T @ U[c] for c in range(C)]  # diagonal blocks of Q
    del U

    def inv_IKW(B):  # (I + K W)^-1 B = B - K Q B, B [N, C]
        EB = np.stack([E[c] @ B[:, c] for c in range(C)], axis=1)
        t = cho_solve(Mc, np.sum(EB, axis=1))
        QB = EB - np.stack([E[c] @ t for c in range(C)], axis=1)
        return B - K @ QB

    a = post.a
    r = Y - pi
    grads = []
    for dK in kernel_gradients:
        s1 = 0.5 * float(np.sum(a * (dK @ a))) - 0.5 * sum(
            float(np.einsum("ij,ij->", Qd[c], dK)) for c in range(C))
        grads.append(s1 + float(np.sum(s2 * inv_IKW(dK @ r))))
    for j in range(mean_gradient.shape[1]):
        dm = np.repeat(mean_gradient[:, j:j + 1], C, axis=1)
        grads.append(float(np.sum(a * dm)) + float(np.sum(s2 * inv_IKW(dm))))
    return np.asarray(grads, dtype=float)


def laplace_multiclass_predict(post: MulticlassPosterior, Ks: np.ndarray, kss_diag: np.ndarray,
                               Ms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RW Alg. 3.4 lines 2-9: latent mean (M*, C) and covariance (M*, C, C) at test inputs."""
    C = post.pi.shape[1]
    # line 4: mu*_c = m*_c + k*_c^T (y_c - pi_c); at the mode a = K^-1 (f_hat - m) = y - pi
    mean = Ms + Ks.T @ post.a
    m = Ks.shape[1]
    cov = np.zeros((m, C, C))
    Wc = []
    for c in range(C):
        EKs = post.E[c] @ Ks  # line 5: b = E_c k*   [N, M*]
        cov[:, c, c] = kss_diag - np.einsum("ij,ij->j", EKs, Ks)  # line 9
        Wc.append(solve_lower(post.M_chol, EKs))
    for c in range(C):  # lines 6-8: Sigma_cc' += (E_c k*)^T M^-1 (E_c' k*)
        for c2 in range(c, C):
            blk = np.einsum("ij,ij->j", Wc[c], Wc[c2])
            cov[:, c, c2] += blk
            if c2 != c:
                cov[:, c2, c] += blk
    return mean, cov


def multiclass_proba(mean: np.ndarray, cov: np.ndarray, method: str = "mc",
                     n_samples: int = 2000, random_state: RNGLike = 0) -> np.ndarray:
    """Class probabilities ``E[softmax(f*)]`` under ``f* ~ N(mean, cov)`` (RW Alg. 3.4, 10-15).

    ``method="mc"`` averages the softmax of ``n_samples`` draws per test point from
    ``random_state`` (as seed 001 and RW do; standard error below ``0.5 / sqrt(n_samples)``).
    ``method="qmc"`` is deterministic: the same average over a fixed scrambled-Sobol point set
    of about ``n_samples`` points (quasi-Monte Carlo, error close to ``1 / n_samples``; unlike
    a sigma-point rule it stays accurate for the very wide latents of confident classifiers).
    """
    m, C = mean.shape
    if method == "mc":
        rng = as_generator(random_state)
        Lc = batched_cholesky(cov, what="latent predictive covariances")
        out = np.empty((m, C))
        for i in range(0, m, 256):
            z = rng.standard_normal((min(256, m - i), n_samples, C))
            f = mean[i:i + 256, None, :] + np.einsum("mcd,msd->msc", Lc[i:i + 256], z)
            out[i:i + 256] = softmax(f, axis=2).mean(axis=1)
        return out
    if method == "qmc":
        z = _qmc_normal(C, n_samples)  # fixed point set: deterministic
        Lc = batched_cholesky(cov, what="latent predictive covariances")
        out = np.empty((m, C))
        for i in range(0, m, 256):
            f = mean[i:i + 256, None, :] + np.einsum("mcd,sd->msc", Lc[i:i + 256], z)
            out[i:i + 256] = softmax(f, axis=2).mean(axis=1)
        return out
    raise ValueError(f"method must be 'mc' or 'qmc', got {method!r}")


def _qmc_normal(C: int, n: int) -> np.ndarray:
    """A fixed set of ``n`` standard-normal points in C dimensions (scrambled Sobol, seed 0)."""
    from scipy.special import ndtri
    from scipy.stats import qmc

    m = max(4, int(math.ceil(math.log2(max(n, 2)))))
    u = qmc.Sobol(d=C, scramble=True, seed=0).random_base2(m)
    return ndtri(np.clip(u, 1e-12, 1 - 1e-12))
