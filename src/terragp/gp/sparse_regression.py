"""Sparse GP regression: the variational free energy (VFE) of Titsias (2009).

``m`` inducing inputs ``Z`` (chosen among the training inputs by
:func:`terragp.gp.inducing.select_inducing`) summarise the ``n`` training cases. With
``Q = K_fu K_uu^-1 K_uf`` the Nystroem approximation of ``K_ff``, the collapsed bound on the
log marginal likelihood is (Titsias 2009, eq. 9)

    F = log N(y | m, Q + s2 I) - 1/(2 s2) tr(K_ff - Q)              (s2: noise variance)

and the predictive distribution is the DTC/VFE one (Quinonero-Candela & Rasmussen 2005, eq. 20b
and 25; RW Sec. 8.3.3): ``Sigma = K_uu + K_uf K_fu / s2``,

    mu*  = m(x*) + k_*u Sigma^-1 K_uf (y - m) / s2
    var* = k** - k_*u K_uu^-1 k_u* + k_*u Sigma^-1 k_u*.

Why VFE rather than FITC (Snelson & Ghahramani 2006): ``F`` is a lower bound on the exact LML,
so maximising it over the hyperparameters cannot over-fit the approximation (FITC's own
marginal likelihood is known to under-estimate the noise and over-fit, Bauer, van der Wilk &
Rasmussen 2016); its trace term makes the optimum prefer hyperparameters for which ``m``
inducing inputs suffice. Both equal the exact GP when ``Z = X``: then ``Q = K_ff`` and the trace
term vanishes (a test checks it).

Everything costs O(n m^2) time and O(n m) memory (never an n x n matrix): the training data enter
only through the sufficient statistics ``S = K_uf K_fu``, ``b = K_uf r`` (``r = y - m``),
``r^T r``, ``tr K_ff`` and ``n`` (:class:`SparsePosterior`, kept whitened by ``K_uu``'s
factor), which is also what makes the incremental update (:func:`sparse_update`) a rank-k
update of ``S`` and ``b``.

The gradient of ``F`` (derived in the comments of :func:`sparse_lml_gradient`) needs the kernel's
derivatives of the cross-covariance ``K_uf``; the core kernels only give ``dK(X, X)``, so it is
evaluated on stacked blocks ``[Z; X_c]`` of ``c = m`` training rows at a time (4 m^2 per block
and hyperparameter, O(n m p) in all).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from terragp._linalg import cholesky, solve_lower, solve_upper
from terragp.errors import InputError
from terragp.gp.inducing import INDUCING_METHODS, select_inducing
from terragp.gp.kernels import Kernel
from terragp.gp.means import Mean

if TYPE_CHECKING:
    from terragp.gp.regression import GPRegressor

__all__ = [
    "SparsePosterior",
    "check_n_inducing",
    "sparse_lml_gradient",
    "sparse_loo_mean",
    "sparse_posterior",
    "sparse_predict",
    "sparse_update",
]

_LOG2PI = math.log(2.0 * math.pi)
#: Jitter on ``K_uu``, relative to its largest diagonal entry (part of the bound: its gradient
#: includes it)
_REL_JITTER = 1e-8


def check_n_inducing(n_inducing: Any, inducing: Any) -> None:
    """Raise an :class:`InputError` for an ``n_inducing`` or ``inducing`` that cannot work."""
    if isinstance(n_inducing, bool) or not isinstance(n_inducing, (int, np.integer)) \
            or int(n_inducing) < 1:
        raise InputError(f"n_inducing must be None (the exact GP) or an integer >= 1, got "
                         f"{n_inducing!r}")
    if isinstance(inducing, str):
        if inducing not in INDUCING_METHODS:
            raise InputError(f"unknown inducing method {inducing!r}; expected one of "
                             f"{INDUCING_METHODS} or an (m, d) array of inducing inputs")
    else:
        Z = np.asarray(inducing, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1 or not np.all(np.isfinite(Z)):
            raise InputError(f"inducing inputs must be a finite (m, d) array, got shape "
                             f"{Z.shape}")


@dataclass
class SparsePosterior:
    """The VFE posterior of one output, from its sufficient statistics.

    Attributes
    ----------
    Z : ndarray (m, d)
        Inducing inputs.
    Sw, bw : ndarray (m, m), (m,)
        Whitened statistics ``Luu^-1 K_uf K_fu Luu^-T`` and ``Luu^-1 K_uf (y - m)``.
    rr, tr_kff : float
        ``(y - m)^T (y - m)`` and ``tr K_ff``.
    n : int
        Training cases summarised.
    noise_variance : float
    Luu, LB : ndarray (m, m)
        Lower factors of ``K_uu + jitter I`` and ``B = I + Sw / s2``
        (``Sigma = K_uu + K_uf K_fu / s2 = Luu B Luu^T``).
    w : ndarray (m,)
        Mean weights, ``Sigma^-1 b / s2`` (``mu* = m(x*) + k_*u w``).
    V : ndarray (m, m)
        ``Sigma^-1 - K_uu^-1`` (for the gradient).
    Li, LBi : ndarray (m, m)
        ``Luu^-1`` and ``LB^-1 Luu^-1``: ``var* = k** - |Li k_u*|^2 + |LBi k_u*|^2`` (the form
        without cancellation between large entries that ``k** + k_*u V k_u*`` has when ``K_uu``
        is ill-conditioned).
    lml : float
        The bound ``F``.
    """

    Z: np.ndarray
    Sw: np.ndarray
    bw: np.ndarray
    rr: float
    tr_kff: float
    n: int
    noise_variance: float
    Luu: np.ndarray
    LB: np.ndarray
    w: np.ndarray
    V: np.ndarray
    lml: float
    Li: np.ndarray
    LBi: np.ndarray


def _chunk_rows(m: int) -> int:
    return max(int(m), 256)


def _kuu_factor(kernel: Kernel, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Kuu = kernel(Z)
    jitter = _REL_JITTER * max(float(np.max(np.diagonal(Kuu))), 1e-300)
    Kuu[np.diag_indices_from(Kuu)] += jitter
    L, _ = cholesky(Kuu, what="K_uu (inducing inputs)",
                    hint="inducing inputs too close together for the kernel's length scales")
    return Kuu, L


def _statistics(kernel: Kernel, mean: Mean, X: np.ndarray, y: np.ndarray, Z: np.ndarray,
                Luu: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Whitened statistics ``Sw = Luu^-1 K_uf K_fu Luu^-T``, ``bw = Luu^-1 K_uf r``, ``r^T r``
    and ``tr K_ff``, in row blocks (O(n m^2)). Whitening each block (``A_c = Luu^-1 K_uc``)
    before the sum keeps ``Sw`` positive semidefinite to rounding (GPflow's SGPR does the same):
    the unwhitened ``S`` loses ``B = I + Sw / s2`` to rounding when ``K_uu`` is ill-conditioned.
    """
    m = Z.shape[0]
    Sw = np.zeros((m, m))
    bw = np.zeros(m)
    rr = 0.0
    step = _chunk_rows(m)
    for i in range(0, X.shape[0], step):
        Xc = X[i:i + step]
        A = solve_lower(Luu, kernel(Z, Xc))
        r = y[i:i + step] - mean(Xc)
        Sw += A @ A.T
        bw += A @ r
        rr += float(r @ r)
    return Sw, bw, rr, float(np.sum(kernel.diag(X)))


def posterior_from_statistics(kernel: Kernel, Z: np.ndarray, Luu: np.ndarray, Sw: np.ndarray,
                              bw: np.ndarray, rr: float, tr_kff: float, n: int,
                              noise_variance: float) -> SparsePosterior:
    """Factor the m x m system and evaluate the bound (Titsias 2009, eq. 9) from the statistics.

    With ``A = Luu^-1 K_uf / s`` (``s^2 = s2``), ``B = I + A A^T = I + Sw / s2`` and
    ``c = LB^-1 A r / s = LB^-1 bw / s2`` (matrix determinant and inversion lemmas, RW eqs.
    A.9-A.10): ``log N(y | m, Q + s2 I) = -n/2 log 2 pi - sum log diag LB - n/2 log s2
    - r^T r / (2 s2) + c^T c / 2`` and ``tr(K_ff - Q) / s2 = tr K_ff / s2 - tr(Sw) / s2``.
    """
    s2 = float(noise_variance)
    if not s2 > 0:
        raise InputError(f"a sparse GP needs a positive noise variance, got {s2}")
    m = Z.shape[0]
    Bm = Sw / s2
    Bm = 0.5 * (Bm + Bm.T)
    Bm[np.diag_indices(m)] += 1.0
    LB, _ = cholesky(Bm, what="I + A A^T (sparse GP)")
    c = solve_lower(LB, bw) / s2
    lml = (-0.5 * n * _LOG2PI - float(np.sum(np.log(np.diagonal(LB))))
           - 0.5 * n * math.log(s2) - 0.5 * rr / s2 + 0.5 * float(c @ c)
           - 0.5 * (tr_kff - float(np.trace(Sw))) / s2)
    w = solve_upper(Luu, solve_upper(LB, c))  # Sigma^-1 K_uf r / s2
    Li = solve_lower(Luu, np.eye(m))  # Luu^-1
    LBi = solve_lower(LB, Li)  # LB^-1 Luu^-1
    V = LBi.T @ LBi - Li.T @ Li  # Sigma^-1 - K_uu^-1
    return SparsePosterior(Z=Z, Sw=Sw, bw=bw, rr=float(rr), tr_kff=float(tr_kff), n=int(n),
                           noise_variance=s2, Luu=Luu, LB=LB, w=w, V=0.5 * (V + V.T),
                           lml=float(lml), Li=Li, LBi=LBi)


def sparse_posterior(kernel: Kernel, mean: Mean, X: np.ndarray, y: np.ndarray, Z: np.ndarray,
                     noise_variance: float) -> SparsePosterior:
    """The VFE posterior of ``y`` (n,) at ``X`` (n, d) with inducing inputs ``Z`` (m, d)."""
    _, Luu = _kuu_factor(kernel, Z)
    Sw, bw, rr, tr = _statistics(kernel, mean, X, y, Z, Luu)
    return posterior_from_statistics(kernel, Z, Luu, Sw, bw, rr, tr, X.shape[0], noise_variance)


def sparse_update(post: SparsePosterior, kernel: Kernel, mean: Mean, X_new: np.ndarray,
                  y_new: np.ndarray) -> SparsePosterior:
    """Add ``k`` cases: a rank-k update of ``Sw`` and ``bw`` (O(k m^2)), then the m x m factor
    of ``B`` again (O(m^3)); the same hyperparameters and inducing inputs. Equal to a refit on
    the union (up to rounding): the statistics are sums over the cases."""
    Sw, bw, rr, tr = _statistics(kernel, mean, X_new, y_new, post.Z, post.Luu)
    return posterior_from_statistics(kernel, post.Z, post.Luu, post.Sw + Sw, post.bw + bw,
                                     post.rr + rr, post.tr_kff + tr, post.n + X_new.shape[0],
                                     post.noise_variance)


def sparse_predict(post: SparsePosterior, kernel: Kernel, mean: Mean, Xs: np.ndarray,
                   n_var: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Latent mean at every row of ``Xs`` and latent variance at the first ``n_var`` (all:
    None): ``mu* = m(x*) + k_*u w``, ``var* = k** - |Li k_u*|^2 + |LBi k_u*|^2`` (module
    docstring); O(m) per mean, O(m^2) per variance."""
    Kus = kernel(post.Z, Xs)  # (m, M)
    mu = mean(Xs) + Kus.T @ post.w
    k = Xs.shape[0] if n_var is None else int(n_var)
    Kv = Kus[:, :k]
    A = post.Li @ Kv
    Bv = post.LBi @ Kv
    var = kernel.diag(Xs[:k]) - np.einsum("ij,ij->j", A, A) + np.einsum("ij,ij->j", Bv, Bv)
    return mu, np.maximum(var, 0.0)


def sparse_lml_gradient(kernel: Kernel, mean: Mean, X: np.ndarray, y: np.ndarray, Z: np.ndarray,
                        noise_variance: float, noise_is_free: bool
                        ) -> tuple[float, np.ndarray]:
    """The bound ``F`` and its exact gradient in the log-hyperparameters.

    Order of the gradient: kernel, log noise variance (if free), mean (as
    :meth:`GPRegressor.log_marginal_likelihood`).

    Derivation (``C = Q + s2 I``, ``v = C^-1 r``, ``P = K_uu^-1 K_uf``,
    ``Sigma = K_uu + S / s2``). The data term ``-1/2 log|C| - 1/2 r^T C^-1 r`` has
    ``dF = tr(G dQ)`` with ``G = (v v^T - C^-1) / 2``, and
    ``dQ = dK_fu P + P^T dK_uf - P^T dK_uu P``; with ``P v = Sigma^-1 b / s2 = w`` and
    ``P C^-1 = Sigma^-1 K_uf / s2`` (Woodbury) this is

        dF/dK_uf = w v^T - Sigma^-1 K_uf / s2,   dF/dK_uu = -(w w^T - K_uu^-1 + Sigma^-1) / 2.

    The trace term ``-1/(2 s2) (tr K_ff - tr(K_uu^-1 S))`` adds ``K_uu^-1 K_uf / s2`` to the
    first, ``-K_uu^-1 S K_uu^-1 / (2 s2)`` to the second and ``-1/(2 s2)`` per diagonal entry of
    ``K_ff``. Noise: ``dF/ds2 = (v^T v - tr C^-1) / 2 + tr(K_ff - Q) / (2 s2^2)`` with
    ``tr C^-1 = n / s2 - tr(Sigma^-1 S) / s2^2``. Mean: ``dF/dtheta_m = v^T dm/dtheta_m``.
    """
    s2 = float(noise_variance)
    n = X.shape[0]
    m = Z.shape[0]
    post = sparse_posterior(kernel, mean, X, y, Z, s2)
    w = post.w
    Li = solve_lower(post.Luu, np.eye(m))
    M_kf = -post.V / s2  # dF/dK_uf = w v^T + (K_uu^-1 - Sigma^-1) K_uf / s2
    # K_uu^-1 S K_uu^-1 = Luu^-T Sw Luu^-1
    G_uu = -0.5 * (np.outer(w, w) + post.V) - 0.5 / s2 * (Li.T @ post.Sw @ Li)
    G_uu = 0.5 * (G_uu + G_uu.T)
    i_max = int(np.argmax(kernel.diag(Z)))  # where the jitter's scale comes from
    nk = kernel.n_dims
    gk = np.zeros(nk)
    gm = np.zeros(mean.n_dims)
    vv = 0.0
    step = _chunk_rows(m)
    for i in range(0, n, step):
        Xc = X[i:i + step]
        stack = np.vstack([Z, Xc])
        Kst = kernel(stack)
        Kuf = Kst[:m, m:]
        r = y[i:i + step] - mean(Xc)
        v = (r - Kuf.T @ w) / s2  # C^-1 r = (r - K_fu Sigma^-1 b / s2) / s2
        vv += float(v @ v)
        if mean.n_dims:
            gm += mean.gradient(Xc).T @ v
        Gkf = np.outer(w, v) + M_kf @ Kuf  # dF/dK_uf of this block
        for j, dK in enumerate(kernel.gradient(stack)):
            g = float(np.sum(Gkf * dK[:m, m:])) - 0.5 / s2 * float(np.trace(dK[m:, m:]))
            if i == 0:  # K_uu + jitter I, the jitter a fixed fraction of max diag K_uu
                g += float(np.sum(G_uu * dK[:m, :m])) \
                    + _REL_JITTER * float(dK[i_max, i_max]) * float(np.trace(G_uu))
            gk[j] += g
        del Kst
    grads = [gk]
    if noise_is_free:
        LBi = solve_lower(post.LB, np.eye(m))
        # tr(Sigma^-1 S) = tr(B^-1 Sw); tr Q = tr Sw
        tr_Cinv = n / s2 - float(np.sum((LBi.T @ LBi) * post.Sw)) / s2 ** 2
        tr_gap = post.tr_kff - float(np.trace(post.Sw))  # tr(K_ff - Q)
        dF_ds2 = 0.5 * (vv - tr_Cinv) + 0.5 * tr_gap / s2 ** 2
        grads.append(np.array([s2 * dF_ds2]))  # d / d log s2
    grads.append(gm)
    return post.lml, np.concatenate(grads)


# --------------------------------------------------------------------------------------------
# the estimator's sparse branch (GPRegressor(n_inducing=M) calls these)
# --------------------------------------------------------------------------------------------
def inducing_inputs(est: GPRegressor, X: np.ndarray, kernel: Kernel,
                    rng: np.random.Generator) -> np.ndarray:
    """The inducing inputs of a fit: the ``inducing`` array as given, or ``n_inducing`` training
    inputs chosen by :func:`~terragp.gp.inducing.select_inducing`."""
    if not isinstance(est.inducing, str):
        Z = np.asarray(est.inducing, dtype=float)
        if Z.shape[1] != X.shape[1]:
            raise InputError(f"inducing inputs have {Z.shape[1]} features, X has {X.shape[1]}")
        return Z.copy()
    idx = select_inducing(X, int(est.n_inducing or 0), method=est.inducing, kernel=kernel,
                          random_state=int(rng.integers(2**31)))
    return X[np.sort(idx)].copy()


def sparse_state_arrays(outputs: list) -> dict[str, np.ndarray]:
    """The arrays of a sparse regressor's state: per output ``Z``, ``Sw``, ``bw`` and
    ``stats = [rr, tr_kff, n]`` (the factors are recomputed on loading)."""
    arrays: dict[str, np.ndarray] = {}
    for j, o in enumerate(outputs):
        p = o.post
        arrays[f"Z_{j}"] = p.Z
        arrays[f"Sw_{j}"] = p.Sw
        arrays[f"bw_{j}"] = p.bw
        arrays[f"stats_{j}"] = np.array([p.rr, p.tr_kff, float(p.n)])
    return arrays


def check_sparse_state(arrays: dict[str, np.ndarray], n_outputs: int, d: int) -> None:
    """Shapes and values of a sparse state's arrays (an :class:`InputError` saying which)."""
    want = set()
    for j in range(n_outputs):
        names = [f"Z_{j}", f"Sw_{j}", f"bw_{j}", f"stats_{j}"]
        want.update(names)
        for nm in names:
            if nm not in arrays:
                raise InputError(f"sparse GP state: array {nm!r} is missing")
            a = np.asarray(arrays[nm])
            if a.dtype.kind != "f" or not np.all(np.isfinite(a)):
                raise InputError(f"sparse GP state: array {nm!r} is not finite floats")
        Z = np.asarray(arrays[f"Z_{j}"])
        if Z.ndim != 2 or Z.shape[1] != d or not 1 <= Z.shape[0] <= 20_000:
            raise InputError(f"sparse GP state: array 'Z_{j}' has shape {Z.shape}, expected "
                             f"(m, {d}) with 1 <= m <= 20000")
        m = Z.shape[0]
        if np.shape(arrays[f"Sw_{j}"]) != (m, m) or np.shape(arrays[f"bw_{j}"]) != (m,) \
                or np.shape(arrays[f"stats_{j}"]) != (3,):
            raise InputError(f"sparse GP state: arrays of output {j} have inconsistent shapes")
        st = np.asarray(arrays[f"stats_{j}"])
        if st[0] < 0 or st[2] < 1 or st[2] != round(st[2]):
            raise InputError(f"sparse GP state: 'stats_{j}' must be [r^T r >= 0, tr K_ff, n >= 1]")
    extra = sorted(set(arrays) - want)
    if extra:
        raise InputError(f"sparse GP state: unexpected arrays {extra[:5]}")


def fit_outputs(est: GPRegressor, X: np.ndarray, Y: np.ndarray, kernel0: Kernel, mean0: Mean,
                rng: np.random.Generator) -> list:
    """``GPRegressor.fit`` with ``n_inducing`` set: per output, the hyperparameters that
    maximise the bound (its exact gradient, :func:`sparse_lml_gradient`) and the posterior."""
    from sklearn.base import clone

    from terragp.gp._optimize import maximise_lml
    from terragp.gp.regression import RegressionOutput, standardise_target

    check_n_inducing(est.n_inducing, est.inducing)
    Z = inducing_inputs(est, X, kernel0, rng)
    outputs = []
    for j in range(Y.shape[1]):
        yj = Y[:, j]
        yn, shift, scale = standardise_target(yj, est.normalize_y)
        kernel, mean = clone(kernel0), clone(mean0)
        theta0, bounds = est._theta0_bounds(kernel, mean)
        if est.optimizer is not None and theta0.size > 0:
            def objective(t: np.ndarray, yn: np.ndarray = yn, kernel: Kernel = kernel,
                          mean: Mean = mean) -> tuple[float, np.ndarray]:
                k, mu, noise = est._split(t, kernel, mean)
                return sparse_lml_gradient(k, mu, X, yn, Z, noise, est._noise_free())

            with np.errstate(over="ignore", invalid="ignore"):
                theta, _ = maximise_lml(objective, theta0, bounds, est.optimizer,
                                        est.n_restarts_optimizer, rng)
        else:
            theta = theta0
        k, mu, noise = est._split(theta, kernel, mean)
        post = sparse_posterior(k, mu, X, yn, Z, noise)
        outputs.append(RegressionOutput(k, mu, noise, post, shift, scale))
    return outputs


def bound(est: GPRegressor, theta: np.ndarray, o: Any, X: np.ndarray, y: np.ndarray
          ) -> tuple[float, np.ndarray]:
    """The bound and its gradient at ``theta`` for output ``o`` (standardised ``y``)."""
    if X.shape[0] == 0:
        raise InputError("this sparse GPRegressor was loaded from its state and keeps no "
                         "training cases: the bound at another theta needs them")
    k, mu, noise = est._split(theta, o.kernel, o.mean)
    return sparse_lml_gradient(k, mu, X, y, o.post.Z, noise, est._noise_free())


def update_estimator(est: GPRegressor, X_new: Any, y_new: Any) -> GPRegressor:
    """``GPRegressor.update`` of a sparse model (:func:`sparse_update` per output)."""
    from sklearn.utils.validation import check_is_fitted

    from terragp.gp._validation import check_same_length, check_X, check_y_regression

    check_is_fitted(est, "outputs_", msg="This GPRegressor is not fitted yet: call fit(X, y) "
                    "before update")
    X = check_X(X_new, n_features=est.n_features_in_)
    y = check_y_regression(y_new)
    check_same_length(X, y)
    if y.ndim != est.y_train_.ndim or (y.ndim == 2 and y.shape[1] != est.y_train_.shape[1]):
        raise InputError(f"y_new has shape {y.shape}; the model was fitted to "
                         f"{'1-D' if est.y_train_.ndim == 1 else est.y_train_.shape[1]} outputs")
    Y = y[:, None] if y.ndim == 1 else y
    for j, o in enumerate(est.outputs_):
        o.post = sparse_update(o.post, o.kernel, o.mean, X, (Y[:, j] - o.y_shift) / o.y_scale)
    est.X_train_ = np.vstack([est.X_train_, X])
    est.y_train_ = np.concatenate([est.y_train_, y])
    lmls = [o.post.lml for o in est.outputs_]
    est.log_marginal_likelihood_value_ = lmls[0] if len(lmls) == 1 else float(np.sum(lmls))
    return est


def state_of(est: GPRegressor) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``GPRegressor.to_state`` of a sparse model: inducing inputs and statistics per output
    (:func:`sparse_state_arrays`), no training cases; ``meta["sparse"]`` is true."""
    from terragp.gp._estimator import STATE_VERSION, json_params

    outs = [{"kernel": o.kernel.to_spec(), "mean": o.mean.to_spec(),
             "noise_variance": o.noise_variance, "y_shift": o.y_shift, "y_scale": o.y_scale,
             "lml": o.post.lml} for o in est.outputs_]
    params = json_params(est)
    params.pop("inducing", None)  # the inducing inputs are in the arrays
    meta = {"estimator": "GPRegressor", "state_version": STATE_VERSION, "sparse": True,
            "outputs": outs, "params": params, "y_2d": bool(est.y_train_.ndim == 2),
            "n_features": int(est.n_features_in_)}
    return sparse_state_arrays(est.outputs_), meta


def from_state(cls: type, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Any:
    """``GPRegressor.from_state`` of a sparse state (checked before use)."""
    from terragp.gp._estimator import check_state, params_from_json
    from terragp.gp._validation import check_spec
    from terragp.gp.regression import RegressionOutput

    try:
        check_state(meta, "GPRegressor")
    except ValueError as err:
        raise InputError(str(err)) from err
    outs_meta = meta.get("outputs")
    if not isinstance(outs_meta, list) or not 1 <= len(outs_meta) <= 1000:
        raise InputError("sparse GP state: outputs must be a list of 1 to 1000 outputs")
    d = meta.get("n_features")
    if isinstance(d, bool) or not isinstance(d, int) or not 1 <= d <= 100_000:
        raise InputError("sparse GP state: n_features must be an integer in [1, 100000]")
    params = params_from_json(meta)
    allowed = {"noise_variance", "noise_variance_bounds", "optimizer", "n_restarts_optimizer",
               "normalize_y", "n_inducing"}
    if set(params) - allowed:
        raise InputError(f"sparse GP state: unknown params {sorted(set(params) - allowed)[:5]}")
    check_n_inducing(params.get("n_inducing"), "kmeans++")
    check_sparse_state(arrays, len(outs_meta), d)
    est = cls(**params)
    outs = []
    for j, spec in enumerate(outs_meta):
        if not isinstance(spec, dict):
            raise InputError(f"sparse GP state: outputs[{j}] is not an object")
        for key in ("kernel", "mean", "noise_variance", "y_shift", "y_scale"):
            if key not in spec:
                raise InputError(f"sparse GP state: outputs[{j}].{key} is missing")
        check_spec(spec["kernel"], f"outputs[{j}].kernel", "kernel")
        check_spec(spec["mean"], f"outputs[{j}].mean", "mean")
        nums = [spec[k] for k in ("noise_variance", "y_shift", "y_scale")]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                   and math.isfinite(v) for v in nums) or nums[0] <= 0 or nums[2] <= 0:
            raise InputError(f"sparse GP state: outputs[{j}] needs a finite positive "
                             "noise_variance and y_scale and a finite y_shift")
        k = Kernel.from_spec(spec["kernel"])
        mu = Mean.from_spec(spec["mean"])
        st = np.asarray(arrays[f"stats_{j}"], dtype=float)
        Zj = np.asarray(arrays[f"Z_{j}"], dtype=float)
        post = posterior_from_statistics(
            k, Zj, _kuu_factor(k, Zj)[1], np.asarray(arrays[f"Sw_{j}"], float),
            np.asarray(arrays[f"bw_{j}"], dtype=float), float(st[0]), float(st[1]), int(st[2]),
            float(spec["noise_variance"]))
        outs.append(RegressionOutput(k, mu, float(spec["noise_variance"]), post,
                                     float(spec["y_shift"]), float(spec["y_scale"])))
    y_2d = bool(meta.get("y_2d", False))
    est.X_train_ = np.empty((0, d))
    est.y_train_ = np.empty((0, len(outs))) if y_2d else np.empty(0)
    est.n_features_in_ = d
    est.outputs_ = outs
    est.kernel_, est.mean_ = outs[0].kernel, outs[0].mean
    est.noise_variance_ = outs[0].noise_variance
    est.log_marginal_likelihood_value_ = (outs[0].post.lml if len(outs) == 1
                                          else float(sum(o.post.lml for o in outs)))
    return est


def sparse_loo_mean(post: SparsePosterior, kernel: Kernel, mean: Mean, X: np.ndarray,
                    y: np.ndarray) -> np.ndarray:
    """Leave-one-out predictive means at the training cases under the sparse model's prior
    ``C = Q + s2 I`` (RW eq. 5.12 with ``C`` for ``K_y``): ``mu_-i = y_i - [C^-1 r]_i /
    [C^-1]_ii``, ``C^-1 = I / s2 - K_fu Sigma^-1 K_uf / s2^2`` (O(n m^2))."""
    s2 = post.noise_variance
    out = np.empty(X.shape[0])
    step = _chunk_rows(post.Z.shape[0])
    for i in range(0, X.shape[0], step):
        Xc = X[i:i + step]
        Kuf = kernel(post.Z, Xc)
        r = y[i:i + step] - mean(Xc)
        Cr = (r - Kuf.T @ post.w) / s2
        G = solve_lower(post.LB, solve_lower(post.Luu, Kuf))  # Sigma^-1 = Luu^-T B^-1 Luu^-1
        Cdiag = 1.0 / s2 - np.einsum("ij,ij->j", G, G) / s2 ** 2
        out[i:i + step] = y[i:i + step] - Cr / Cdiag
    return out
