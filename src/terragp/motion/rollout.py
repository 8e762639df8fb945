"""Batched open-loop prediction: many candidate command sequences at once (what an MPC planner
needs), and the vectorised command step of the streaming pipeline.

:func:`rollout` propagates ``B`` command sequences of ``T`` steps through the same augmented
UKF step as :func:`terragp.motion.pipeline.velocity_step` (``noise="augmented"``; sigma points
of the state ``[x, y, theta, v_prev, omega_prev]`` augmented with the GP's standard-normal
noise, van der Merwe 2004 eqs. 3.163-3.166), all sequences in one set of array operations per
step: the ``2 (5 + 2) + 1 = 15`` sigma points of the ``B`` beliefs are stacked, the velocity
GPs are evaluated at the ``11 B`` distinct states (the four noise points share the mean's state),
their predictive variance at the ``B`` means, and the unscented mean and covariance are batched
contractions.

The velocity models are *compiled* (:func:`compile_velocity`) into flat arrays: per GP of the
model and of its prior chain (a residual GP over the pooled model, :mod:`terragp.motion.
velocity`) the input scaling, the inducing (sparse) or training (exact) inputs, the mean
weights and the variance operator. All ARD squared exponential GPs of a model (both outputs,
the prior chain; or of every component of the prior mixture) then cost one matrix product and
one ``exp`` per (point, inducing input) together (:class:`_Fused`); a linear-kernel GP (RW eq.
4.17) collapses to a weight vector and a 7 x 7 matrix (its mean and variance are linear and
quadratic in ``[1, x]``), O(1) in the training set. Models the compiler does not know (the SVR
baseline) are evaluated through their ``predict``.

:func:`ukf_step_single` is :func:`ukf_step` for one belief, the streaming pipeline's command
step (:func:`terragp.motion.pipeline.velocity_step`): the same arithmetic with fewer, smaller
array operations (equal to the batched step to 1e-10, ``tests/motion/test_fast_step.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from terragp._geometry import wrap_angle
from terragp._linalg import small_cholesky
from terragp.errors import InputError
from terragp.filters import ukf
from terragp.motion import _jit_step
from terragp.motion.mixture import moment_match

__all__ = ["CompiledVelocity", "RolloutResult", "compile_velocity", "rollout", "ukf_step",
           "ukf_step_single", "warm_step"]

_N_STATE = 5
_N_AUG = 7  # the state and the GP's standard-normal noise (w_v, w_omega)
_WM, _WC, _LAM = ukf.SigmaPointParams().weights(_N_AUG)


@dataclass
class _SETerm:
    """``amp exp(-|(u - shift) * inv - Zt|^2 / 2)`` against ``m`` inputs, output ``k``."""

    k: int
    shift: np.ndarray  # (6,)
    inv: np.ndarray  # (6,)
    Zt: np.ndarray  # (m, 6)
    z2: np.ndarray  # (m,): log amp - |z|^2 / 2
    amp: float
    w: np.ndarray  # (m,) mean weights (times the output scale)
    const: float  # added to the mean
    var_scale: float  # output scale squared
    Mt: np.ndarray | None  # sparse: var = amp - |k Mt|^2 (_sparse_var_operator)
    L: np.ndarray | None  # exact: var = amp - |L^-1 k|^2

    def exponent_weights(self, shift: np.ndarray) -> np.ndarray:
        """``W`` (13, m) with ``log k(u, z_i) = [y, y^2, 1] . W[:, i]`` for ``y = u - shift``.

        ``log k = log amp - |inv (y - d) - z|^2 / 2`` (``d = self.shift - shift``) expanded in
        ``y``: the rows are ``inv (inv d + z)``, ``-inv^2 / 2`` and ``z2 - (|inv d + z|^2 -
        |z|^2) / 2`` (with ``d = 0``: ``inv z``, ``-inv^2 / 2``, ``z2``).
        """
        c = (self.inv * (self.shift - shift))[None, :] + self.Zt  # (m, 6): inv d + z
        W = np.empty((13, self.Zt.shape[0]))
        W[:6] = (self.inv[None, :] * c).T
        W[6:12] = -0.5 * (self.inv ** 2)[:, None]
        W[12] = self.z2 - 0.5 * (np.einsum("ij,ij->i", c, c)
                                 - np.einsum("ij,ij->i", self.Zt, self.Zt))
        return W

    def var(self, K: np.ndarray) -> np.ndarray:
        """Latent variance (in velocity units) at the kernel rows ``K`` (n, m)."""
        if self.Mt is not None:
            A = K @ self.Mt
            v = self.amp - np.einsum("ij,ij->i", A, A)
        else:
            from scipy.linalg import solve_triangular

            A = solve_triangular(self.L, K.T, lower=True, check_finite=False)
            v = self.amp - np.einsum("ij,ij->j", A, A)
        return np.maximum(v, 0.0) * self.var_scale

    def var_one(self, k: np.ndarray) -> float:
        """:meth:`var` of one kernel row ``k`` (m,)."""
        if self.Mt is None:
            return float(self.var(k[None, :])[0])
        a = k @ self.Mt
        return max(self.amp - float(a @ a), 0.0) * self.var_scale


def _sparse_var_operator(post: Any) -> np.ndarray:
    """``Mt`` (m, m) with ``|k Mt|^2 = |Li k|^2 - |LBi k|^2`` for a VFE posterior.

    ``LBi = LB^-1 Li`` (:class:`terragp.gp.sparse_regression.SparsePosterior`), so with ``a =
    Li k`` the difference is ``a^T C a``, ``C = I - LB^-T LB^-1 = I - B^-1`` (positive
    semidefinite, eigenvalues in ``[0, 1)``); ``C = Q diag(lam) Q^T`` gives ``Mt = Li^T Q
    diag(sqrt(lam))``. One product with one m x m matrix instead of two: the sparse
    variance reads half the memory, and the subtraction of two squared norms becomes one.
    """
    from terragp._linalg import solve_lower

    m = post.Li.shape[0]
    LBinv = solve_lower(post.LB, np.eye(m))
    C = np.eye(m) - LBinv.T @ LBinv
    lam, Q = np.linalg.eigh(0.5 * (C + C.T))
    return np.ascontiguousarray(post.Li.T @ (Q * np.sqrt(np.maximum(lam, 0.0))[None, :]))


@dataclass
class _LinearTerm:
    """A linear-kernel GP: mean ``phi . a``, latent variance ``phi^T G phi`` with
    ``phi = [1, (u - shift) * inv]`` (exact or sparse alike)."""

    k: int
    shift: np.ndarray
    inv: np.ndarray
    a: np.ndarray  # (7,)
    G: np.ndarray  # (7, 7)

    def features(self, U: np.ndarray) -> np.ndarray:
        out = np.empty((U.shape[0], 7))
        out[:, 0] = 1.0
        out[:, 1:] = (U - self.shift) * self.inv
        return out


@dataclass
class _KinematicTerm:
    track_width_m: float


class _Fused:
    """The terms of ``G`` velocity models (one, or a mixture's components) evaluated together.

    Every ``c * SE`` term of every model shares one feature map ``[y, y^2, 1]`` of the inputs
    (``y = u - shift``, the ARD exponent expanded: :meth:`_SETerm.exponent_weights`), so all
    kernel values are one (P, 13) x (13, M) product and one ``exp``, and all means one product
    with the mean weights ``Wm`` (M, 2 G) -- column ``2 g + k`` is output ``k`` of model ``g``
    (zero rows for the other models' and outputs' terms). Variances stay per term (each is
    clipped at 0 on its own, as the GP core does).
    """

    def __init__(self, groups: list[tuple[list[Any], np.ndarray]]) -> None:
        G = len(groups)
        se = [(g, t) for g, (terms, _) in enumerate(groups) for t in terms
              if isinstance(t, _SETerm)]
        self.n_groups = G
        self.shift = se[0][1].shift.copy() if se else np.zeros(6)
        M = sum(t.Zt.shape[0] for _, t in se)
        self.W = np.empty((13, M))
        self.Wm = np.zeros((M, 2 * G))
        self.const = np.zeros(2 * G)
        self.se: list[tuple[int, int, int, _SETerm]] = []
        c0 = 0
        for g, t in se:
            c1 = c0 + t.Zt.shape[0]
            col = 2 * g + t.k
            self.W[:, c0:c1] = t.exponent_weights(self.shift)
            self.Wm[c0:c1, col] = t.w
            self.const[col] += t.const
            self.se.append((c0, c1, col, t))
            c0 = c1
        self.other = [(g, t) for g, (terms, _) in enumerate(groups) for t in terms
                      if not isinstance(t, _SETerm)]
        self.noise = np.concatenate([np.asarray(nv, dtype=float) for _, nv in groups])
        self._noise = self.noise.tolist()
        # predict_one_model applies: one model of c * SE terms only
        self.one_model = G == 1 and bool(se) and not self.other

    def _kernel_rows(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Kernel values (P, M) and means (P, 2 G) from the features ``phi`` (P, 13) whose
        first six columns hold ``y = u - shift`` (``y^2`` and ``1`` are filled in here)."""
        np.multiply(phi[:, :6], phi[:, :6], out=phi[:, 6:12])
        phi[:, 12] = 1.0
        D = phi @ self.W
        np.exp(D, out=D)
        mean = D @ self.Wm
        mean += self.const
        return D, mean

    def predict_one_model(self, cmd: np.ndarray, vel: np.ndarray
                          ) -> tuple[np.ndarray, float, float]:
        """:meth:`predict` of one model (``G = 1``, ``c * SE`` terms only) at the inputs
        ``[cmd, vel_p]`` of the rows ``vel`` (P, 2) -- the command step's 11 sigma states,
        which share the commands ``cmd`` (4,) -- with the variances at the first row as
        Python floats ``(var_v, var_omega)``: the same arithmetic, fewer array operations.
        """
        phi = np.empty((vel.shape[0], 13))
        phi[:, :4] = cmd - self.shift[:4]
        np.subtract(vel, self.shift[4:], out=phi[:, 4:6])
        D, mean = self._kernel_rows(phi)
        k0 = D[0]
        v = [0.0, 0.0]
        for c0, c1, col, t in self.se:
            v[col] += t.var_one(k0[c0:c1])
        n_v, n_w = self._noise
        return mean, v[0] + n_v, v[1] + n_w

    def predict(self, U: np.ndarray, n_var: int) -> tuple[np.ndarray, np.ndarray]:
        """Means (P, 2 G) at every row of ``U`` (P, 6) and predictive variances (n_var, 2 G)
        at its first ``n_var`` rows."""
        P = U.shape[0]
        var = np.zeros((n_var, 2 * self.n_groups))
        if self.se:
            phi = np.empty((P, 13))
            np.subtract(U, self.shift, out=phi[:, :6])
            D, mean = self._kernel_rows(phi)
            if n_var == 1:  # the streaming step: one row, its scalars as Python floats
                k0 = D[0]
                for c0, c1, col, t in self.se:
                    var[0, col] += t.var_one(k0[c0:c1])
            else:
                K0 = D[:n_var]
                for c0, c1, col, t in self.se:
                    var[:, col] += t.var(K0[:, c0:c1])
        else:
            mean = np.zeros((P, 2 * self.n_groups))
        for g, t in self.other:
            if isinstance(t, _LinearTerm):
                F = t.features(U)
                mean[:, 2 * g + t.k] += F @ t.a
                F0 = F[:n_var]
                var[:, 2 * g + t.k] += np.maximum(np.einsum("ij,ij->i", F0 @ t.G, F0), 0.0)
            else:  # the kinematic prior: the commands as achieved
                mean[:, 2 * g] += 0.5 * (U[:, 1] + U[:, 3])
                mean[:, 2 * g + 1] += (U[:, 3] - U[:, 1]) / t.track_width_m
        var += self.noise
        return mean, var


class CompiledVelocity:
    """A velocity model as flat arrays: means (P, 2) at many inputs, variances at a few.

    Built by :func:`compile_velocity`; ``predict(U, n_var)`` returns what
    ``GPVelocityModel.predict_first_var`` does for ``n_var = 1`` (means at every row of ``U``
    (P, 6), predictive variance -- latent plus noise -- at the first ``n_var`` rows).
    A mixture of compiled models is evaluated as one :class:`_Fused` of its components.
    """

    def __init__(self, terms: list[Any], noise_var: np.ndarray, model: Any = None,
                 mixture: list[tuple[float, CompiledVelocity]] | None = None) -> None:
        self.terms = terms
        self.noise_var = np.asarray(noise_var, dtype=float)
        self.model = model  # a fallback model evaluated through its predict
        self.mixture = mixture
        self._fused: _Fused | None = None
        self._weights = np.ones(1)
        if mixture is None and model is None:
            self._fused = _Fused([(terms, self.noise_var)])
        elif mixture is not None and all(c.model is None and c.mixture is None
                                         for _, c in mixture):
            self._fused = _Fused([(c.terms, c.noise_var) for _, c in mixture])
            self._weights = np.array([wk for wk, _ in mixture])
        #: the one model of ``c * SE`` terms whose command step is ``_Fused``'s one-model
        #: path (``ukf_step_single``: compiled with the [fast] extra), else None
        self.single: _Fused | None = (self._fused if self._fused is not None
                                      and mixture is None and self._fused.one_model else None)

    def predict(self, U: np.ndarray, n_var: int) -> tuple[np.ndarray, np.ndarray]:
        if self._fused is not None:
            mean, var = self._fused.predict(U, n_var)
            if self.mixture is None:
                return mean, var
            # belief-weighted mixture of the components (columns 2 g, 2 g + 1), moment matched
            G = self._fused.n_groups
            w = self._weights
            parts = mean.reshape(-1, G, 2)
            _, v = moment_match(w, np.swapaxes(parts[:n_var], 0, 1),
                                np.swapaxes(var.reshape(n_var, G, 2), 0, 1))
            return np.tensordot(parts, w, axes=([1], [0])), v
        if self.mixture is not None:  # of components that are not all compiled to arrays
            parts_ = [c.predict(U, n_var) for _, c in self.mixture]
            w = np.array([wk for wk, _ in self.mixture])
            mean_ = np.tensordot(w, np.stack([p[0] for p in parts_]), axes=1)
            _, var_ = moment_match(w, np.stack([p[0][:n_var] for p in parts_]),
                                   np.stack([p[1] for p in parts_]))
            return mean_, var_
        mean_ = np.asarray(self.model.predict(U, check_range=False), dtype=float)
        _, var_ = self.model.predict(U[:n_var], return_var=True, check_range=False)
        return mean_, np.asarray(var_, dtype=float)


def _gp_term(reg: Any, k: int, xs: Any, ys: Any) -> Any:
    """One output GP of a velocity model as a term, or None when its kernel is not
    ``c * SE`` or ``c * DotProduct`` (with a zero mean)."""
    from terragp.gp.kernels import ConstantKernel, DotProduct, Product, SquaredExponential
    from terragp.gp.means import ZeroMean
    from terragp.gp.sparse_regression import SparsePosterior

    o = reg.outputs_[0]
    kern = o.kernel
    if not (isinstance(kern, Product) and isinstance(kern.k1, ConstantKernel)
            and isinstance(o.mean, ZeroMean)):
        return None
    amp = float(kern.k1.constant_value)
    sparse = isinstance(o.post, SparsePosterior)
    Z = o.post.Z if sparse else reg.X_train_
    w = o.post.w if sparse else o.post.alpha
    scale = o.y_scale * ys.scale[k]  # GP units -> velocity units
    const = o.y_shift * ys.scale[k] + ys.mean[k]
    if isinstance(kern.k2, SquaredExponential):
        ls = np.broadcast_to(np.asarray(kern.k2.length_scale, dtype=float), (6,))
        Zt = Z / ls
        return _SETerm(k, xs.mean.copy(), 1.0 / (xs.scale * ls), Zt,
                       np.log(amp) - 0.5 * np.einsum("ij,ij->i", Zt, Zt), amp, w * scale,
                       const, scale ** 2,
                       _sparse_var_operator(o.post) if sparse else None,
                       None if sparse else np.asfortranarray(o.post.L))
    if isinstance(kern.k2, DotProduct):
        # k(x, z) = c (s0^2 + x . z) = c phi(x)^T D phi(z), phi = [1, x], D = diag(s0^2, 1..)
        s0 = float(kern.k2.sigma_0)
        Phi = np.column_stack([np.ones(Z.shape[0]), Z])  # (m, 7)
        Dg = np.concatenate([[s0 ** 2], np.ones(6)]) * amp
        a = Dg * (Phi.T @ w)  # mean = phi(x) . D Phi^T w
        if sparse:  # var = k** + k V k = phi^T (D + D Phi^T V Phi D) phi
            P1, P2 = o.post.LBi @ Phi, o.post.Li @ Phi  # Phi^T V Phi = P1^T P1 - P2^T P2
            G = np.diag(Dg) + (Dg[:, None] * (P1.T @ P1 - P2.T @ P2)) * Dg[None, :]
        else:  # var = k** - |L^-1 k|^2 = phi^T (D - D Phi^T K_y^-1 Phi D) phi
            from scipy.linalg import cho_solve

            KiPhi = cho_solve((o.post.L, True), Phi)
            G = np.diag(Dg) - (Dg[:, None] * (Phi.T @ KiPhi)) * Dg[None, :]
        G = 0.5 * (G + G.T) * scale ** 2
        a = a * scale
        a[0] += const
        return _LinearTerm(k, xs.mean.copy(), 1.0 / xs.scale, a, G)
    return None


def compile_velocity(model: Any) -> CompiledVelocity:
    """Flatten a velocity model for batched evaluation (module docstring).

    ``GPVelocityModel`` (exact or sparse GPs, any prior chain of GP and kinematic models),
    ``KinematicVelocityModel`` and ``MixtureVelocityModel`` compile to arrays; any other model
    with ``predict(X, return_var=..., check_range=...)`` is wrapped as it is.
    """
    from terragp.motion.mixture import MixtureVelocityModel
    from terragp.motion.velocity import GPVelocityModel, KinematicVelocityModel

    if isinstance(model, MixtureVelocityModel):
        return CompiledVelocity([], np.zeros(2), mixture=[(float(w), _compiled(m))
                                                          for w, m in model._used])
    terms: list[Any] = []
    noise = np.zeros(2)
    cur: Any = model
    first = True
    while cur is not None:
        if isinstance(cur, KinematicVelocityModel):
            terms.append(_KinematicTerm(cur.track_width_m))
            break
        if not isinstance(cur, GPVelocityModel) or not hasattr(cur, "models_"):
            return CompiledVelocity([], np.zeros(2), model=model)
        for k, reg in enumerate(cur.models_):
            t = _gp_term(reg, k, cur.x_scaler_, cur.y_scaler_)
            if t is None:
                return CompiledVelocity([], np.zeros(2), model=model)
            terms.append(t)
        if first:  # the prediction's noise is the outermost model's (prior: latent only)
            noise = np.asarray(cur.noise_var_, dtype=float)
            first = False
        cur = cur.prior
    return CompiledVelocity(terms, noise)


def _compiled(model: Any) -> CompiledVelocity:
    """The model's compiled form, cached on the model (recompiled when it was refitted)."""
    if isinstance(model, CompiledVelocity):
        return model
    # a refit makes a new list of GPs (a mixture: of components): compiled again
    key = getattr(model, "models_", getattr(model, "_used", None))
    cache = getattr(model, "_compiled_cache", None)
    if cache is not None and key is not None and cache[0] is key:
        return cache[1]
    c = compile_velocity(model)
    if key is not None:
        model._compiled_cache = (key, c)
    return c


def _batched_chol(P: np.ndarray) -> np.ndarray:
    """Lower factors of a stack of covariances; the UKF's jitter schedule for any that fails."""
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return np.stack([ukf._chol(p) for p in P])


#: sigma-point weights (van der Merwe 2004, eqs. 3.163-3.165) for the 15 points of the
#: augmented state, in the order: mean, +columns of the state factor (5), +noise (2),
#: -columns (5), -noise (2) -- ukf.sigma_points' order
_SQ = np.sqrt(_N_AUG + _LAM)


def ukf_step(mean: np.ndarray, cov: np.ndarray, cmd: np.ndarray, dt: np.ndarray | float,
             model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One augmented UKF step of ``B`` beliefs at once.

    The same step as :func:`terragp.filters.ukf.predict` with ``noise_cov = I`` (2 x 2) as
    :func:`terragp.motion.pipeline.velocity_step` makes it: the augmented covariance
    ``diag(P, I)`` is block diagonal, so its factor is ``diag(chol((n + lam) P),
    sqrt(n + lam) I)`` -- the noise sigma points sit at the state's mean with
    ``w = +-sqrt(n + lam) e_k`` and the state sigma points carry ``w = 0``.

    Parameters
    ----------
    mean : ndarray (B, 5)
        ``[x, y, theta, v_prev, omega_prev]``.
    cov : ndarray (B, 5, 5)
    cmd : ndarray (B, 4)
        ``[l_{t-1}, l_t, r_{t-1}, r_t]`` (eq. 10).
    dt : float or ndarray (B,)
    model : velocity model or CompiledVelocity

    Returns
    -------
    mean, cov : ndarray (B, 5), (B, 5, 5)
    vw, var : ndarray (B, 2)
        GP mean of ``(v, omega)`` at the belief's mean and its predictive variance there.
    """
    c = _compiled(model)
    B = mean.shape[0]
    S = _batched_chol((_N_AUG + _LAM) * cov)  # eq. (3.164), the state block
    St = np.swapaxes(S, 1, 2)  # rows: columns of S
    # the 11 distinct states: the mean, mean + columns, mean - columns
    Xs = np.empty((B, 11, _N_STATE))
    Xs[:, 0] = mean
    Xs[:, 1:6] = mean[:, None, :] + St
    Xs[:, 6:11] = mean[:, None, :] - St
    U = np.empty((11, B, 6))  # eq. (10) inputs, the B means first (their variance is needed)
    U[:, :, :4] = cmd[None, :, :]
    U[:, :, 4:] = np.swapaxes(Xs[:, :, 3:5], 0, 1)
    mu_all, var = c.predict(U.reshape(11 * B, 6), B)
    mu_all = mu_all.reshape(11, B, 2)
    sd = np.sqrt(np.maximum(var, 1e-12))
    # velocities of the 15 sigma points in ukf.sigma_points' order
    vw = np.empty((B, 15, 2))
    vw[:, 0] = mu_all[0]
    vw[:, 1:6] = np.swapaxes(mu_all[1:6], 0, 1)
    vw[:, 8:13] = np.swapaxes(mu_all[6:11], 0, 1)
    vw[:, (6, 7, 13, 14)] = mu_all[0][:, None, :]
    vw[:, 6, 0] += _SQ * sd[:, 0]
    vw[:, 7, 1] += _SQ * sd[:, 1]
    vw[:, 13, 0] -= _SQ * sd[:, 0]
    vw[:, 14, 1] -= _SQ * sd[:, 1]
    X = np.empty((B, 15, _N_STATE))
    X[:, 0] = mean
    X[:, 1:6] = Xs[:, 1:6]
    X[:, 8:13] = Xs[:, 6:11]
    X[:, (6, 7, 13, 14)] = mean[:, None, :]
    # the unicycle kinematics of the step (pipeline._propagate), every sigma point
    dtb = np.asarray(dt, dtype=float)
    dtb = dtb[:, None] if dtb.ndim else dtb
    th = X[:, :, 2]
    dth = vw[:, :, 1] * dtb
    mid = th + 0.5 * dth
    vdt = vw[:, :, 0] * dtb
    Y = np.empty((B, 15, _N_STATE))
    Y[:, :, 0] = X[:, :, 0] + vdt * np.cos(mid)
    Y[:, :, 1] = X[:, :, 1] + vdt * np.sin(mid)
    Y[:, :, 2] = th + dth
    Y[:, :, 3:5] = vw
    mu = Y.transpose(0, 2, 1) @ _WM  # (B, 5)
    ang = Y[:, :, 2]
    mu[:, 2] = np.arctan2(np.sin(ang) @ _WM, np.cos(ang) @ _WM)  # circular mean
    d = Y - mu[:, None, :]
    d[:, :, 2] = wrap_angle(d[:, :, 2])
    P = np.swapaxes(d * _WC[None, :, None], 1, 2) @ d
    mu[:, 2] = wrap_angle(mu[:, 2])
    return mu, 0.5 * (P + np.swapaxes(P, 1, 2)), mu_all[0], var


#: ``ukf_step_single``: the 15 sigma points' rows among the 11 distinct states (mean, mean +
#: columns, mean - columns; the four noise points repeat the mean)
_ORDER = np.array([0, 1, 2, 3, 4, 5, 0, 0, 6, 7, 8, 9, 10, 0, 0])
#: the 11 distinct states among the 15 sigma points (the mean first: the GP inputs)
_DISTINCT = np.array([0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12])
#: ``_SIGMA @ S^T`` (15, 5): the sigma points' offsets from the mean in ukf.sigma_points'
#: order -- 0, + the columns of S, 0, 0 (the noise points), - the columns, 0, 0; exactly the
#: entries of +-S (products by +-1 and sums with zeros are exact)
_SIGMA = np.zeros((15, _N_STATE))
_SIGMA[1:6] = np.eye(_N_STATE)
_SIGMA[8:13] = -np.eye(_N_STATE)
_SQ_F = float(_SQ)
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_JIT_WEIGHTS = (_WM, _WC, float(_N_AUG + _LAM), _SQ_F)


def ukf_step_single(mean: np.ndarray, cov: np.ndarray, cmd: np.ndarray, dt: float,
                    model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ukf_step` of one belief (``B = 1``), the streaming pipeline's command step.

    The same arithmetic as :func:`ukf_step` without the batch axis and with fewer array
    operations: the 5 x 5 factor by one LAPACK call (the UKF's jitter schedule only when it
    fails), the 15 sigma states by one product, transformed in place (kinematics, then the
    deviations from the unscented mean), one model's GP terms by
    :meth:`_Fused.predict_one_model`, scalars as Python floats. With numba installed (the
    ``[fast]`` extra) the step of one sparse model runs compiled
    (:func:`terragp.motion._jit_step.step`, the same arithmetic in one function).

    Parameters
    ----------
    mean : ndarray (5,)
        ``[x, y, theta, v_prev, omega_prev]``.
    cov : ndarray (5, 5)
    cmd : ndarray (4,)
        ``[l_{t-1}, l_t, r_{t-1}, r_t]`` (eq. 10).
    dt : float
    model : velocity model or CompiledVelocity

    Returns
    -------
    mean, cov : ndarray (5,), (5, 5)
    vw, var : ndarray (2,)
        GP mean of ``(v, omega)`` at the belief's mean and its predictive variance there.
    """
    c = _compiled(model)
    f = c.single
    jp = _jit_params(c)  # the compiled step (the [fast] extra), where it applies
    if jp is not None:
        out = _jit_step.step(mean, cov, cmd, dt, jp, _JIT_WEIGHTS)
        if out is not None:
            return out
    A = (_N_AUG + _LAM) * cov
    S = small_cholesky(A)  # eq. (3.164), the state block
    if S is None:
        S = ukf._chol(A)
    Y = _SIGMA @ S.T  # the 15 sigma states (ukf.sigma_points' order), transformed below
    Y += mean
    vel = Y[_DISTINCT, 3:5]  # eq. (10): the 11 distinct states' v_prev, omega_prev
    if f is not None:
        mu_all, v_var, w_var = f.predict_one_model(cmd, vel)
    else:
        U = np.empty((11, 6))  # eq. (10) inputs, the mean first (its variance is needed)
        U[:, :4] = cmd
        U[:, 4:] = vel
        mu_all, var2 = c.predict(U, 1)
        v_var, w_var = var2[0].tolist()
    sd_v = _SQ_F * math.sqrt(max(v_var, 1e-12))
    sd_w = _SQ_F * math.sqrt(max(w_var, 1e-12))
    # velocities of the 15 sigma points (the noise points: the mean's, +- the GP's sd)
    vw = mu_all.take(_ORDER, axis=0)
    vw[6, 0] += sd_v
    vw[7, 1] += sd_w
    vw[13, 0] -= sd_v
    vw[14, 1] -= sd_w
    # the unicycle kinematics of the step (pipeline._propagate), every sigma point, in place
    th = Y[:, 2]
    dth = vw[:, 1] * dt
    mid = th + 0.5 * dth
    th += dth
    vdt = vw[:, 0] * dt
    Y[:, 0] += vdt * np.cos(mid)
    Y[:, 1] += vdt * np.sin(mid)
    Y[:, 3:5] = vw
    mu = _WM @ Y
    mu[2] = math.atan2(_WM @ np.sin(th), _WM @ np.cos(th))  # circular mean
    Y -= mu  # the deviations, the angle's wrapped in place (wrap_angle)
    th += _PI
    np.remainder(th, _TWO_PI, out=th)
    th -= _PI
    P = (Y.T * _WC) @ Y
    mu[2] = (float(mu[2]) + _PI) % _TWO_PI - _PI  # wrap_angle of one float
    P += P.T
    P *= 0.5
    return mu, P, mu_all[0], np.array([v_var, w_var])


def _jit_params(c: CompiledVelocity) -> _jit_step.JitParams | None:
    """The compiled step's arrays of a compiled model, or None where the numpy step runs."""
    return _jit_step.params_for(c.single) if c.single is not None else None


def warm_step(models: Any) -> bool:
    """Compile :func:`ukf_step_single`'s numba step (or load it from numba's disk cache) now,
    for the first of ``models`` (velocity models) it applies to, so that the first command of
    a live node does not wait for it. Returns whether the compiled step will be used."""
    for model in models:
        jp = _jit_params(_compiled(model))
        if jp is not None:
            _jit_step.step(np.zeros(_N_STATE), np.eye(_N_STATE), np.zeros(4), 0.1, jp,
                           _JIT_WEIGHTS)
            return True
    return False


@dataclass(frozen=True)
class RolloutResult:
    """Predicted beliefs of ``B`` command sequences after each of their ``T`` steps.

    Attributes
    ----------
    mean : ndarray (B, T, 3)
        ``x, y, theta`` (UKF mean).
    cov : ndarray (B, T, 3, 3)
    state_mean, state_cov : ndarray (B, T, 5), (B, T, 5, 5)
        The full UKF state ``[x, y, theta, v_prev, omega_prev]``.
    """

    mean: np.ndarray
    cov: np.ndarray
    state_mean: np.ndarray
    state_cov: np.ndarray


def _velocity_model(model: Any, terrain: str | None) -> Any:
    """A motion model file's terrain model (or, without a terrain, the prior mixture)."""
    velocity = getattr(model, "velocity", None)
    if not isinstance(velocity, Mapping):
        if terrain is not None and isinstance(model, Mapping):
            return model[terrain]
        return model
    if terrain is not None:
        if terrain not in velocity:
            raise InputError(f"unknown terrain {terrain!r}; the model knows {sorted(velocity)}")
        return velocity[terrain]
    from terragp.motion.mixture import MixtureVelocityModel

    classes = [str(c) for c in model.classifier.classes_]
    prior = getattr(model.classifier, "prior_", None)
    belief = (np.full(len(classes), 1.0 / len(classes)) if prior is None
              else np.asarray(prior, dtype=float))
    return MixtureVelocityModel(velocity, classes, belief)


def rollout(model: Any, commands: np.ndarray, state0: ukf.GaussianState | None = None,
            dt: float | Sequence[float] | np.ndarray = 0.3, *, terrain: str | None = None,
            previous_command: Sequence[float] | np.ndarray = (0.0, 0.0)) -> RolloutResult:
    """Means and covariances of ``B`` candidate command sequences, propagated together.

    The same prediction as :func:`terragp.motion.pipeline.predict_fixed` (augmented UKF,
    ``noise="augmented"``) of each sequence alone, from the same start.

    Parameters
    ----------
    model : velocity model, mapping of terrain to velocity model, or MotionModel
        A velocity model (:class:`~terragp.motion.velocity.GPVelocityModel`, a mixture, ...);
        with a mapping or a motion model file's :class:`~terragp.motion.model_file.MotionModel`,
        ``terrain`` picks the terrain's model (a MotionModel without ``terrain``: the mixture of
        its terrain models by the classifier's class prior).
    commands : ndarray (B, T, 2)
        Side speeds ``(l_t, r_t)`` (m/s) of each step; ``l = v - omega b / 2``,
        ``r = v + omega b / 2`` for a twist ``(v, omega)`` and track width ``b``.
    state0 : GaussianState, optional
        Start belief of ``[x, y, theta, v_prev, omega_prev]``
        (default :func:`~terragp.motion.pipeline.initial_pose_state`: standing at the origin).
    dt : float or ndarray (T,)
        Command periods (s).
    terrain : str, optional
    previous_command : (l, r)
        The command before the first (default standing, ``(0, 0)``).

    Returns
    -------
    RolloutResult
        ``mean`` (B, T, 3), ``cov`` (B, T, 3, 3) and the full states.

    Raises
    ------
    InputError
        ``commands`` not (B, T, 2) or not finite, ``dt`` not positive or of the wrong length.
    """
    from terragp.motion.pipeline import initial_pose_state

    C = np.asarray(commands, dtype=float)
    if C.ndim != 3 or C.shape[2] != 2 or C.shape[0] < 1 or C.shape[1] < 1:
        raise InputError(f"commands must be (B, T, 2) side speeds, got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise InputError("commands contain NaN or inf")
    B, T, _ = C.shape
    dts = np.broadcast_to(np.asarray(dt, dtype=float), (T,)) if np.ndim(dt) == 0 else \
        np.asarray(dt, dtype=float)
    if dts.shape != (T,) or not np.all(np.isfinite(dts)) or np.any(dts <= 0):
        raise InputError(f"dt must be a positive number or {T} positive periods")
    st = state0 or initial_pose_state()
    c = _compiled(_velocity_model(model, terrain))
    m = np.repeat(st.mean[None, :], B, axis=0)
    P = np.repeat(st.cov[None, :, :], B, axis=0)
    prev = np.broadcast_to(np.asarray(previous_command, dtype=float), (B, 2)).copy()
    means = np.empty((B, T, _N_STATE))
    covs = np.empty((B, T, _N_STATE, _N_STATE))
    cmd = np.empty((B, 4))
    for t in range(T):
        cmd[:, 0], cmd[:, 1] = prev[:, 0], C[:, t, 0]
        cmd[:, 2], cmd[:, 3] = prev[:, 1], C[:, t, 1]
        m, P, _, _ = ukf_step(m, P, cmd, dts[t], c)
        means[:, t], covs[:, t] = m, P
        prev = C[:, t]
    return RolloutResult(means[:, :, :3], covs[:, :, :3, :3], means, covs)
