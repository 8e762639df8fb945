"""Sparse (FITC-Laplace) GP classification: LML gradients and the estimator's sparse path.

:class:`~terragp.gp.GPClassifier` with ``n_inducing=m`` uses the FITC prior under the Laplace
approximation (:mod:`terragp.gp.sparse_inference`, where the choice is argued): ``m`` inducing
inputs chosen among the training inputs by :func:`~terragp.gp.inducing.select_inducing`
(k-means++ by default, or greedy pivoted Cholesky of the initial kernel), **fixed** while the
kernel and mean hyperparameters are fitted by the usual optimiser path
(:func:`~terragp.gp._optimize.maximise_lml`) from the FITC-Laplace LML and its exact gradient.
Nothing of size N x N is formed: the cost is O(N M^2) per Newton step and per gradient
(multi-class: O(N (C M)^2)), memory O(N M).

The LML gradient
----------------
The Laplace LML's total derivative (RW Alg. 5.1 / eq. 5.22-5.24, for the mean as in GPML) is a
trace ``d log q = tr(dKt Mbar)`` against a symmetric N x N matrix ``Mbar`` that is a diagonal
plus a low-rank matrix: binary ``Mbar = 1/2 a a^T - 1/2 R + sym(grad t^T)`` with
``R = (Kt + W^-1)^-1`` and ``t = (I - R Kt) s2`` (``s2`` RW Alg. 5.1 line 9); multi-class the sum
of the C diagonal blocks of its analogue. With ``Kt = Q + diag(K - Q)``, ``Q = K_nu K_uu^-1
K_un`` and ``P = K_uu^-1 K_un``:
``tr(dKt Mbar) = diag(dK) . diag(Mbar) + 2 <dK_nu, Mbar0 P^T> - <dK_uu, P Mbar0 P^T>``,
``Mbar0 = Mbar - diag(Mbar)``: the "adjoints" ``G_nu`` (N, M), ``G_uu`` (M, M) and
``g_diag`` (N,) are computed once in O(N M^2), then each hyperparameter costs O(N M)
(its ``dK_nu`` and ``dK_uu`` from the kernel's own gradient on blocks ``[Z; X_chunk]``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from terragp._linalg import solve_lower, solve_upper
from terragp.gp.kernels import Kernel
from terragp.gp.likelihoods import Likelihood
from terragp.gp.means import Mean
from terragp.gp.sparse_inference import (
    FITC_JITTER,
    FITCPrior,
    SparseLaplacePosterior,
    SparseMulticlassPosterior,
    fitc_prior,
    sparse_laplace_binary,
    sparse_laplace_multiclass,
)

__all__ = [
    "sparse_binary_adjoints",
    "sparse_multiclass_adjoints",
    "contract_kernel_gradient",
    "make_prior",
    "sparse_posterior",
    "sparse_lml",
    "predict_latent",
]


# --------------------------------------------------------------------------------------------
# Adjoints of the LML with respect to K_nu, K_uu and diag(K)
# --------------------------------------------------------------------------------------------
def _diag_KRK(prior: FITCPrior, r: np.ndarray, H: np.ndarray) -> np.ndarray:
    """``diag(Kt (diag(r) - H H^T) Kt)`` [N] in O(N M^2)."""
    V, lam = prior.V, prior.lam
    q = np.einsum("ij,ij->j", V, V)
    VrV = (V * r[None, :]) @ V.T  # [M, M]
    KH = lam[:, None] * H + V.T @ (V @ H)  # Kt H   [N, M]
    # (Kt r Kt)_ii = r_i lam_i^2 + 2 r_i lam_i q_i + v_i^T (V r V^T) v_i
    return (r * lam * lam + 2.0 * r * lam * q + np.einsum("ij,ij->j", V, VrV @ V)
            - np.einsum("ij,ij->i", KH, KH))


def _adjoints_from(prior: FITCPrior, MP: np.ndarray, dM: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(G_nu, G_uu, g_diag)`` from ``Mbar P^T`` [N, M] and ``diag(Mbar)`` [N]."""
    PT = solve_upper(prior.Luu, prior.V).T  # P^T = K_nu K_uu^-1   [N, M]
    M0P = MP - dM[:, None] * PT  # Mbar0 P^T
    G_uu = -(PT.T @ M0P)
    return 2.0 * M0P, 0.5 * (G_uu + G_uu.T), dM


def sparse_binary_adjoints(post: SparseLaplacePosterior, prior: FITCPrior
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Adjoints of the binary FITC-Laplace LML (see the module docstring).

    Returns
    -------
    G_nu : ndarray (N, M)
    G_uu : ndarray (M, M)
    g_diag : ndarray (N,)
    g_m : ndarray (N,)
        ``d log q / dm`` (explicit ``a`` plus implicit ``t``): the mean gradient is
        ``g_m @ dm/dtheta``.
    """
    wood = post.wood
    r = wood.r
    H = wood.H(prior.V)  # R = diag(r) - H H^T
    # RW Alg. 5.1 line 9: s2 = 1/2 diag((Kt^-1 + W)^-1) d3, (Kt^-1 + W)^-1 = Kt - Kt R Kt
    diag_sigma = prior.lam + np.einsum("ij,ij->j", prior.V, prior.V) - _diag_KRK(prior, r, H)
    s2 = 0.5 * diag_sigma * post.d3
    t = s2 - wood.R(prior.V, prior.matvec(s2))  # (I - R Kt) s2 (lines 13-15 transposed)
    a, g = post.a, post.grad
    # Mbar = -1/2 diag(r) + Y1 Y2^T (1/2 H H^T + 1/2 a a^T + sym(g t^T))
    Y1 = np.column_stack([H, a, g, t])
    Y2 = 0.5 * np.column_stack([H, a, t, g])
    dM = -0.5 * r + np.einsum("ij,ij->i", Y1, Y2)
    PT = solve_upper(prior.Luu, prior.V).T
    MP = -0.5 * r[:, None] * PT + Y1 @ (Y2.T @ PT)
    G_nu, G_uu, g_diag = _adjoints_from(prior, MP, dM)
    return G_nu, G_uu, g_diag, a + t


def _diag_XwY(dx, Lx, Rx, dy, Ly, Ry, w):
    """``diag(X diag(w) Y^T)`` for ``X = diag(dx) + Lx Rx^T``, ``Y = diag(dy) + Ly Ry^T``."""
    return (dx * dy * w + dx * w * np.einsum("ij,ij->i", Ly, Ry)
            + dy * w * np.einsum("ij,ij->i", Lx, Rx)
            + np.einsum("ij,ij->i", Lx @ (Rx.T @ (w[:, None] * Ry)), Ly))


def sparse_multiclass_adjoints(post: SparseMulticlassPosterior, prior: FITCPrior, Y: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Adjoints of the multi-class FITC-Laplace LML (the analogue of RW Alg. 5.1 with the
    softmax, as :func:`terragp.gp.inference.laplace_multiclass_lml_gradient`).

    ``Mbar = sum_c [1/2 a_c a_c^T - 1/2 Q_cc + sym((y_c - pi_c) t_c^T)]`` with
    ``Q_cc = E_c - E_c (sum E)^-1 E_c`` and ``t = (I - Q Kt) s2``. Returns as
    :func:`sparse_binary_adjoints` (``g_m`` summed over the classes, the mean being shared).
    """
    V, lam = prior.V, prior.lam
    n, C = post.pi.shape
    pi, a = post.pi, post.a
    Hs = np.hstack(post.H)
    J = solve_lower(post.LS, (Hs / post.rho[:, None]).T).T  # (sum E)^-1 = diag(1/rho) + J J^T
    w = 1.0 / post.rho
    kd = lam + np.einsum("ij,ij->j", V, V)  # diag(Kt)
    # posterior covariance blocks Sigma_i = (Kt - Kt Q Kt)_ii (C x C per point)
    KE_d, KE_L, KE_R, KEJ = [], [], [], []
    for c in range(C):
        r, H = post.woods[c].r, post.H[c]
        KH = lam[:, None] * H + V.T @ (V @ H)
        KE_d.append(lam * r)  # Kt E_c = diag(lam r_c) + [V^T, -Kt H_c] [r_c V^T, H_c]^T
        KE_L.append(np.hstack([V.T, -KH]))
        KE_R.append(np.hstack([r[:, None] * V.T, H]))
        KEJ.append(KE_d[c][:, None] * J + KE_L[c] @ (KE_R[c].T @ J))
    Sig = np.empty((n, C, C))
    for c in range(C):
        r, H = post.woods[c].r, post.H[c]
        kek = _diag_KRK(prior, r, H)
        for c2 in range(c, C):
            blk = (_diag_XwY(KE_d[c], KE_L[c], KE_R[c], KE_d[c2], KE_L[c2], KE_R[c2], w)
                   + np.einsum("ij,ij->i", KEJ[c], KEJ[c2]))
            if c2 == c:
                blk = blk + kd - kek
            Sig[:, c, c2] = blk
            Sig[:, c2, c] = blk
    del KE_L, KE_R, KEJ
    Wi = pi[:, :, None] * np.eye(C)[None] - pi[:, :, None] * pi[:, None, :]
    dSig = np.einsum("icc->ic", Sig)
    s2 = -0.5 * (np.einsum("ick,ik->ic", Wi, dSig)
                 - 2.0 * np.einsum("ick,ikl,il->ic", Wi, Sig, pi))

    def Q(B: np.ndarray) -> np.ndarray:  # Q B, B [N, C]
        EB = np.stack([post.E(c, B[:, c]) for c in range(C)], axis=1)
        tt = post.sumE_solve(np.sum(EB, axis=1))
        return EB - np.stack([post.E(c, tt) for c in range(C)], axis=1)

    t = s2 - Q(prior.matvec(s2))
    rr = Y - pi
    PT = solve_upper(prior.Luu, V).T  # [N, M]
    MP = 0.5 * a @ (a.T @ PT) + 0.5 * (rr @ (t.T @ PT) + t @ (rr.T @ PT))
    dM = 0.5 * np.sum(a * a, axis=1) + np.sum(rr * t, axis=1)
    for c in range(C):
        r, H = post.woods[c].r, post.H[c]
        EP = post.E(c, PT)
        MP += -0.5 * EP + 0.5 * post.E(c, post.sumE_solve(EP))
        EJ = r[:, None] * J - H @ (H.T @ J)
        dM += (-0.5 * (r - np.einsum("ij,ij->i", H, H))
               + 0.5 * (_diag_XwY(r, -H, H, r, -H, H, w) + np.einsum("ij,ij->i", EJ, EJ)))
    G_nu, G_uu, g_diag = _adjoints_from(prior, MP, dM)
    return G_nu, G_uu, g_diag, np.sum(a + t, axis=1)


def contract_kernel_gradient(kernel: Kernel, X: np.ndarray, Z: np.ndarray, G_nu: np.ndarray,
                             G_uu: np.ndarray, g_diag: np.ndarray) -> np.ndarray:
    """``d log q / d theta_j = <dK_nu_j, G_nu> + <dK_uu_j, G_uu> + diag(dK_j) . g_diag``.

    The kernel derivatives come from :meth:`Kernel.gradient` on blocks ``[Z; X_chunk]`` of
    ``M + M`` points (about 4 N M work per hyperparameter, memory O(M^2)), with the
    :data:`~terragp.gp.sparse_inference.FITC_JITTER` term of ``K_uu``.
    """
    p = kernel.n_dims
    out = np.zeros(p)
    if p == 0:
        return out
    m, n = Z.shape[0], X.shape[0]
    step = max(m, 64)
    trG = float(np.trace(G_uu))
    for s in range(0, n, step):
        sl = slice(s, min(n, s + step))
        for j, dK in enumerate(kernel.gradient(np.vstack([Z, X[sl]]))):
            out[j] += float(np.sum(dK[m:, :m] * G_nu[sl])) + float(
                np.diagonal(dK)[m:] @ g_diag[sl])
            if s == 0:
                dKuu = dK[:m, :m]
                out[j] += float(np.sum(dKuu * G_uu)) + FITC_JITTER * float(
                    np.mean(np.diagonal(dKuu))) * trG
    return out


# --------------------------------------------------------------------------------------------
# What the estimator calls
# --------------------------------------------------------------------------------------------
def make_prior(kernel: Kernel, X: np.ndarray, Z: np.ndarray) -> FITCPrior:
    """The FITC prior of ``kernel`` on training inputs ``X`` with inducing inputs ``Z``."""
    with np.errstate(over="ignore", invalid="ignore"):
        Kun = kernel(Z, X)  # [M, N]
        Kuu = kernel(Z)
        kdiag = kernel.diag(X)
    return fitc_prior(Kuu, Kun, kdiag, overwrite_Kun=True)


def sparse_posterior(prior: FITCPrior, y: np.ndarray, m: np.ndarray,
                     likelihood: Likelihood | None, *, a0: np.ndarray | None, tol: float,
                     max_iter: int, precond_LA: np.ndarray | None = None
                     ) -> SparseLaplacePosterior | SparseMulticlassPosterior:
    """Binary (``likelihood`` given, ``y`` in {-1, +1}) or multi-class (``y`` one-hot)."""
    if likelihood is None:
        M = np.repeat(m[:, None], y.shape[1], axis=1)
        return sparse_laplace_multiclass(prior, y, M, a0=a0, tol=tol, max_iter=max_iter)
    return sparse_laplace_binary(prior, y, m, likelihood, a0=a0, tol=tol, max_iter=max_iter,
                                 precond_LA=precond_LA)


def sparse_lml(theta: np.ndarray, split: Callable[[np.ndarray], tuple[Kernel, Mean]],
               X: np.ndarray, Z: np.ndarray, y: np.ndarray, likelihood: Likelihood | None,
               eval_gradient: bool, state: dict[str, Any], tol: float, max_iter: int
               ) -> tuple[float, np.ndarray | None]:
    """FITC-Laplace LML (and its gradient) at ``theta = [kernel.theta, mean.theta]``.

    ``state["a"]`` warm-starts Newton and receives the mode (as the exact path does).
    """
    k, mu = split(theta)
    prior = make_prior(k, X, Z)
    post = sparse_posterior(prior, y, mu(X), likelihood, a0=state.get("a"), tol=tol,
                            max_iter=max_iter)
    state["a"] = post.a
    if not eval_gradient:
        return post.lml, None
    if isinstance(post, SparseMulticlassPosterior):
        G_nu, G_uu, g_diag, g_m = sparse_multiclass_adjoints(post, prior, y)
    else:
        G_nu, G_uu, g_diag, g_m = sparse_binary_adjoints(post, prior)
    gk = contract_kernel_gradient(k, X, Z, G_nu, G_uu, g_diag)
    gm = mu.gradient(X).T @ g_m
    return post.lml, np.concatenate([gk, np.asarray(gm, dtype=float).ravel()])


def predict_latent(post: SparseLaplacePosterior | SparseMulticlassPosterior, prior: FITCPrior,
                   kernel: Kernel, mean: Mean, Z: np.ndarray, Xs: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Latent mean and variance (binary) or covariance (multi-class) at ``Xs`` (one chunk)."""
    from terragp.gp.sparse_inference import (
        sparse_laplace_binary_predict,
        sparse_laplace_multiclass_predict,
    )

    with np.errstate(over="ignore", invalid="ignore"):  # the caller checks finiteness
        Kus = kernel(Z, Xs)
        kss = kernel.diag(Xs)
        ms = mean(Xs)
    if isinstance(post, SparseMulticlassPosterior):
        Ms = np.repeat(ms[:, None], post.pi.shape[1], axis=1)
        return sparse_laplace_multiclass_predict(post, prior, Kus, kss, Ms)
    return sparse_laplace_binary_predict(post, prior, Kus, kss, ms)



# --------------------------------------------------------------------------------------------
# The estimator's sparse path (GPClassifier with n_inducing=m)
# --------------------------------------------------------------------------------------------
def check_sparse_params(n_inducing: Any, inducing: Any) -> None:
    """``n_inducing`` an integer >= 1, ``inducing`` a known method: else one clear InputError."""
    from terragp.errors import InputError
    from terragp.gp.inducing import INDUCING_METHODS

    if isinstance(n_inducing, bool) or not isinstance(n_inducing, (int, np.integer)) \
            or n_inducing < 1:
        raise InputError(f"n_inducing must be None (the exact model) or an integer >= 1, got "
                         f"{n_inducing!r}")
    if not isinstance(inducing, str) or inducing not in INDUCING_METHODS:
        raise InputError(f"inducing must be one of {INDUCING_METHODS}, got {inducing!r}")


def _check_prior_finite(prior: FITCPrior, X: np.ndarray) -> None:
    from terragp.gp._validation import check_finite_kernel

    check_finite_kernel(prior.V, X)
    check_finite_kernel(prior.kdiag, X)


def fit_sparse(est: Any, X: np.ndarray, kernel: Kernel, mean: Mean,
               rng: np.random.Generator) -> None:
    """Fit ``est`` (a GPClassifier with ``y_train_``, ``likelihood_`` and ``classes_`` set)."""
    from terragp.gp._optimize import maximise_lml
    from terragp.gp.inducing import select_inducing

    idx = select_inducing(X, int(est.n_inducing), method=est.inducing, kernel=kernel,
                          random_state=rng)
    Z = np.array(X[idx])
    y, lik = est.y_train_, est.likelihood_
    state: dict[str, Any] = {}
    a_shape = y.shape
    old = getattr(est, "posterior_", None)
    if est.warm_start and old is not None and old.a.shape == a_shape:
        state["a"] = old.a

    def split(th: np.ndarray) -> tuple[Kernel, Mean]:
        return est._split(th, kernel, mean)

    theta0 = np.concatenate([kernel.theta, mean.theta])
    bounds = np.vstack([kernel.bounds, mean.bounds])
    def objective(t: np.ndarray) -> tuple[float, np.ndarray]:
        lml, g = sparse_lml(t, split, X, Z, y, lik, True, state, est.newton_tol,
                            est.max_iter_newton)
        assert g is not None  # eval_gradient=True
        return lml, g

    if est.optimizer is not None and theta0.size > 0:
        _check_prior_finite(make_prior(kernel, X, Z), X)
        with np.errstate(over="ignore", invalid="ignore"):
            theta, _ = maximise_lml(objective, theta0, bounds, est.optimizer,
                                    est.n_restarts_optimizer, rng)
    else:
        theta = theta0
    est.kernel_, est.mean_ = split(theta)
    prior = make_prior(est.kernel_, X, Z)
    _check_prior_finite(prior, X)
    post = sparse_posterior(prior, y, est.mean_(X), lik, a0=state.get("a"),
                            tol=est.newton_tol, max_iter=est.max_iter_newton)
    _set_fitted(est, X, Z, prior, post)


def _set_fitted(est: Any, X: np.ndarray, Z: np.ndarray, prior: FITCPrior,
                post: SparseLaplacePosterior | SparseMulticlassPosterior) -> None:
    est.X_train_ = X
    est.n_features_in_ = X.shape[1]
    est.inducing_inputs_ = Z
    est.fitc_prior_ = prior
    est.posterior_ = post
    est.log_marginal_likelihood_value_ = post.lml
    est.n_newton_ = post.n_newton


def latent_sparse(est: Any, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Latent mean and variance (binary) or covariance (multi-class) of a sparse model."""
    from terragp.gp._estimator import chunks
    from terragp.gp._validation import check_finite_prediction

    n = X.shape[0]
    C = len(est.classes_)
    shape_m: tuple[int, ...] = (n, C) if est._multiclass else (n,)
    shape_v: tuple[int, ...] = (n, C, C) if est._multiclass else (n,)
    mean, var = np.empty(shape_m), np.empty(shape_v)
    for sl in chunks(n):
        mean[sl], var[sl] = predict_latent(est.posterior_, est.fitc_prior_, est.kernel_,
                                           est.mean_, est.inducing_inputs_, X[sl])
    check_finite_prediction(X, mean, var, what="latent prediction")
    return mean, var


def sparse_lml_of(est: Any, theta: np.ndarray, eval_gradient: bool
                  ) -> tuple[float, np.ndarray | None]:
    """``GPClassifier.log_marginal_likelihood`` of a sparse model."""
    def split(th: np.ndarray) -> tuple[Kernel, Mean]:
        return est._split(th, est.kernel_, est.mean_)

    return sparse_lml(theta, split, est.X_train_, est.inducing_inputs_, est.y_train_,
                      est.likelihood_, eval_gradient, {"a": est.posterior_.a}, est.newton_tol,
                      est.max_iter_newton)


def update_sparse(est: Any, X: Any, y: Any) -> None:
    """Add labelled points to a fitted sparse classifier (hyperparameters and inducing inputs
    fixed): extend the FITC prior by the new rows (O(K M^2)) and restart Newton from the old
    mode with the new points at their predictive mean (``a`` = 0 there, so ``f = Kt a + m``
    is the old mode and the predictive mean). Binary Newton steps solve their M x M systems by
    conjugate gradients preconditioned with the old factor, so an update costs one O(N M^2)
    factorisation at the new mode instead of one per Newton step.
    """
    from terragp.errors import InputError
    from terragp.gp._validation import check_same_length, check_X, check_y_classification

    X = check_X(X, n_features=est.n_features_in_)
    y = check_y_classification(y)
    check_same_length(X, y)
    known = np.isin(y, est.classes_)
    if not np.all(known):
        raise InputError(f"update() cannot add classes: {np.unique(y[~known]).tolist()[:5]} "
                         f"not in the fitted classes {est.classes_.tolist()[:10]}; refit instead")
    yi = np.searchsorted(est.classes_, y)
    old = est.posterior_
    if est._multiclass:
        y_new = np.eye(len(est.classes_))[yi]
        a0 = np.vstack([old.a, np.zeros_like(y_new)])
        precond = None
    else:
        y_new = np.where(yi == 1, 1.0, -1.0)
        a0 = np.concatenate([old.a, np.zeros(y_new.shape[0])])
        precond = old.wood.LA
    Z = est.inducing_inputs_
    with np.errstate(over="ignore", invalid="ignore"):
        Kun_new = est.kernel_(Z, X)
        kdiag_new = est.kernel_.diag(X)
    prior = est.fitc_prior_.extend(Kun_new, kdiag_new)
    X_all = np.vstack([est.X_train_, X])
    _check_prior_finite(prior, X_all)
    if precond is not None:
        # A at the warm start is the old A plus the new points' rank-K term (the old points
        # sit at the old mode): the first Newton step's preconditioner is exact
        from terragp._linalg import cholesky
        from terragp.gp.inference import positive_W

        k = y_new.shape[0]
        V_new, lam_new = prior.V[:, -k:], prior.lam[-k:]
        f0 = est.mean_(X) + V_new.T @ (prior.V[:, :-k] @ old.a)  # f = Kt a + m, a_new = 0
        _, _, d2, d3 = est.likelihood_.derivatives(y_new, f0)
        W0, _ = positive_W(d2, d3)
        r0 = W0 / (1.0 + W0 * lam_new)
        A0 = precond @ precond.T + (V_new * r0[None, :]) @ V_new.T
        precond = cholesky(A0, overwrite=True, what="I + V R V^T (update)")[0]
    est.y_train_ = (np.vstack if est._multiclass else np.concatenate)([est.y_train_, y_new])
    post = sparse_posterior(prior, est.y_train_, est.mean_(X_all), est.likelihood_, a0=a0,
                            tol=est.newton_tol, max_iter=est.max_iter_newton,
                            precond_LA=precond)
    _set_fitted(est, X_all, Z, prior, post)


def sparse_to_state(est: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays (training and inducing inputs, the mode ``a``, ``f_hat``, labels) and meta."""
    from terragp.gp._estimator import STATE_VERSION, json_params

    post = est.posterior_
    arrays = {"X_train": est.X_train_, "Z": est.inducing_inputs_, "a": np.asarray(post.a),
              "f_hat": np.asarray(post.f_hat), "classes": np.asarray(est.classes_)}
    if arrays["classes"].dtype.kind == "O":
        arrays["classes"] = arrays["classes"].astype(str)
    arrays["Y" if est._multiclass else "y_pm"] = est.y_train_
    params = json_params(est)
    params["n_inducing"] = int(est.inducing_inputs_.shape[0])
    meta = {"estimator": "GPClassifier", "state_version": STATE_VERSION,
            "kernel": est.kernel_.to_spec(), "mean": est.mean_.to_spec(),
            "params": params, "proba_seed": int(est.proba_seed_),
            "n_newton": int(post.n_newton), "converged": bool(post.converged),
            "log_marginal_likelihood": float(est.log_marginal_likelihood_value_)}
    return arrays, meta


def sparse_from_state(est: Any, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Any:
    """Rebuild a sparse classifier: the FITC prior and one factorisation at the stored mode."""
    from terragp.gp.likelihoods import get_likelihood
    from terragp.gp.sparse_inference import (
        sparse_laplace_binary_at_mode,
        sparse_laplace_multiclass_at_mode,
    )

    est.kernel_ = Kernel.from_spec(meta["kernel"])
    est.mean_ = Mean.from_spec(meta["mean"])
    est.kernel, est.mean = est.kernel_, est.mean_
    est.classes_ = np.asarray(arrays["classes"])
    X = np.asarray(arrays["X_train"], dtype=float)
    Z = np.asarray(arrays["Z"], dtype=float)
    a = np.asarray(arrays["a"], dtype=float)
    f_hat = arrays.get("f_hat")
    prior = make_prior(est.kernel_, X, Z)
    m = est.mean_(X)
    n_newton, converged = int(meta.get("n_newton", 0)), bool(meta.get("converged", True))
    post: SparseLaplacePosterior | SparseMulticlassPosterior
    if len(est.classes_) > 2:
        est.likelihood_ = None
        est.y_train_ = np.asarray(arrays["Y"], dtype=float)
        if f_hat is None:
            post = sparse_posterior(prior, est.y_train_, m, None, a0=a, tol=est.newton_tol,
                                    max_iter=est.max_iter_newton)
        else:
            M = np.repeat(m[:, None], est.y_train_.shape[1], axis=1)
            post = sparse_laplace_multiclass_at_mode(prior, est.y_train_, M, a,
                                                     np.asarray(f_hat, dtype=float),
                                                     n_newton=n_newton, converged=converged)
    else:
        est.likelihood_ = get_likelihood(est.likelihood)
        est.y_train_ = np.asarray(arrays["y_pm"], dtype=float)
        if f_hat is None:
            post = sparse_posterior(prior, est.y_train_, m, est.likelihood_, a0=a,
                                    tol=est.newton_tol, max_iter=est.max_iter_newton)
        else:
            post = sparse_laplace_binary_at_mode(prior, est.y_train_, m, est.likelihood_, a,
                                                 np.asarray(f_hat, dtype=float),
                                                 n_newton=n_newton, converged=converged)
    _set_fitted(est, X, Z, prior, post)
    est.proba_seed_ = int(meta.get("proba_seed", 0))
    return est
