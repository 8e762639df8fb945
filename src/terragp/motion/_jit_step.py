"""The streaming command step compiled by numba (the optional ``[fast]`` extra).

:func:`terragp.motion.rollout.ukf_step_single` costs about 110 us per command step in numpy, and
most of it is numpy's cost per call (about 50 small array operations): the arithmetic itself is
3300 kernel values (their ``exp`` alone about 37 us on the 2-core machine), two 150 x 150
variance products and a few hundred flops of UKF. :func:`step` does the same arithmetic in one
compiled function: the same sigma points (van der Merwe 2004, eqs. 3.163-3.166, augmented with
the GP's standard-normal noise), the same fused kernel rows (:class:`terragp.motion.rollout.
_Fused`: ``exp([y, y^2, 1] . W)``), the same sparse variance operators (``amp - |k Mt|^2``),
the same unscented mean and covariance.

Its sums run in another order than BLAS's, so it agrees with the numpy step to the rounding of
those sums, not bit for bit. A sparse GP's mean ``sum_j k_j w_j`` is badly conditioned
(measured on the benchmark's models: ``sum_j |k_j w_j|`` is 2e5-4e5 for a mean of 0.5 m/s, and
the variance ``amp - |k Mt|^2`` is 1e-6 of ``amp``), so the two differ by about 1e-11 m/s in a
velocity and 1e-9 relative in a variance, as much as either differs from the exactly rounded
sums (``math.fsum``); ``tests/motion/test_jit_step.py`` holds them together.

It applies to what the streaming pipeline runs once a terrain is known: one velocity model
whose GPs are all ``c * SE`` with sparse (VFE) posteriors. Anything else (exact GPs, a mixture,
a linear or kinematic term) and a state factor that is not numerically positive definite (the
UKF's jitter schedule, with its warning) take the numpy step.

Used when numba is installed and the environment variable ``TERRAGP_JIT`` is not ``0``
(:func:`enabled`). The first call in a fresh environment compiles (about 2 s, cached on disk by
numba afterwards: 0.3 s); :class:`terragp.motion.pipeline.DynamicPredictor` compiles at
construction, so a live node does not pay it on its first command. A numba that fails to
import or to compile switches the compiled step off for the process, with one warning, and the
numpy step runs.
"""

from __future__ import annotations

import importlib.util
import math
import os
import warnings
from typing import Any

import numpy as np

__all__ = ["enabled", "params_for", "step"]

#: numba is imported (about 0.5 s) only when the first step is compiled
_HAVE_NUMBA = importlib.util.find_spec("numba") is not None


def enabled() -> bool:
    """Whether the compiled step is used: numba is installed (and compiled it),
    ``TERRAGP_JIT`` is not ``0``."""
    return _HAVE_NUMBA and _broken is None and os.environ.get(
        "TERRAGP_JIT", "1").strip().lower() not in ("0", "false", "no", "off")


class JitParams:
    """One compiled model's flat arrays (from a :class:`~terragp.motion.rollout._Fused` of one
    model whose terms are all sparse ``c * SE``)."""

    __slots__ = ("W", "const", "noise", "ops", "shift", "t_amp", "t_c0", "t_c1", "t_col",
                 "t_off", "t_scale", "wval")

    def __init__(self, fused: Any) -> None:
        M = fused.W.shape[1]
        self.shift = np.ascontiguousarray(fused.shift, dtype=float)
        self.W = np.ascontiguousarray(fused.W, dtype=float)
        # each kernel column feeds one mean column (its term's output): its weight there
        self.wval = np.empty(M)
        T = len(fused.se)
        self.t_c0 = np.empty(T, dtype=np.int64)
        self.t_c1 = np.empty(T, dtype=np.int64)
        self.t_col = np.empty(T, dtype=np.int64)
        self.t_off = np.empty(T, dtype=np.int64)
        self.t_amp = np.empty(T)
        self.t_scale = np.empty(T)
        ops = []
        off = 0
        for i, (c0, c1, col, t) in enumerate(fused.se):
            self.wval[c0:c1] = fused.Wm[c0:c1, col]
            self.t_c0[i], self.t_c1[i], self.t_col[i] = c0, c1, col
            self.t_off[i] = off
            self.t_amp[i] = t.amp
            self.t_scale[i] = t.var_scale
            ops.append(np.ascontiguousarray(t.Mt, dtype=float).ravel())
            off += (c1 - c0) ** 2
        self.ops = np.concatenate(ops) if ops else np.zeros(0)
        self.const = np.ascontiguousarray(fused.const, dtype=float)
        self.noise = np.ascontiguousarray(fused.noise, dtype=float)


def params_for(fused: Any) -> JitParams | None:
    """The compiled step's arrays of ``fused`` (a ``CompiledVelocity.single``; cached on it),
    or None when it does not apply (module docstring) or numba is not used."""
    if not enabled():
        return None
    if hasattr(fused, "_jit_params"):
        cached: JitParams | None = fused._jit_params
        return cached
    ok = fused.one_model and all(t.Mt is not None for _, _, _, t in fused.se)
    p = JitParams(fused) if ok else None
    fused._jit_params = p
    return p


# exp by Cody & Waite's reduction x = n ln2 + r, |r| <= ln2 / 2 (the two-part ln2 of fdlibm's
# e_exp.c, exact in n ln2_hi for |n| < 2^11), exp(r) by its Taylor polynomial to degree 13
# (truncation r^14 / 14! < 4e-18 relative), 2^n built in the exponent bits
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_SHIFT = 6755399441055744.0  # 1.5 * 2^52: t = x log2(e) + SHIFT rounds to n in its low bits
_SHIFT_BITS = int(np.array([_SHIFT]).view(np.int64)[0])
_C = [1.0 / math.factorial(k) for k in range(14)]
(_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13) = _C[2:]
#: the fast range; outside it (subnormal or overflowing results, NaN) libm's exp is used
_LO, _HI = -708.0, 708.0


def _vexp_py(x, out, tbuf, sbuf):  # pragma: no cover - compiled
    """``out = exp(x)`` for a 1-D array, in loops that the compiler vectorises (numpy's and
    libm's float64 exp are scalar on CPUs without AVX-512: about 11 ns a value on the 2-core
    machine against about 3 ns here). Within 1 ulp of libm's (``tests/motion/
    test_jit_step.py``); outside ``[-708, 708]`` and for NaN it is libm's."""
    n_ = x.size
    for j in range(n_):
        xj = min(max(x[j], _LO), _HI)
        t = xj * _LOG2E + _SHIFT
        tbuf[j] = t
        n = t - _SHIFT
        r = (xj - n * _LN2_HI) - n * _LN2_LO
        p = _C13 * r + _C12
        p = p * r + _C11
        p = p * r + _C10
        p = p * r + _C9
        p = p * r + _C8
        p = p * r + _C7
        p = p * r + _C6
        p = p * r + _C5
        p = p * r + _C4
        p = p * r + _C3
        p = p * r + _C2
        p = p * r + 1.0
        out[j] = p * r + 1.0
    tb = tbuf.view(np.int64)
    sb = sbuf.view(np.int64)
    for j in range(n_):  # 2^n: n + 1023 in the exponent field
        sb[j] = (tb[j] - _SHIFT_BITS + 1023) << 52
    for j in range(n_):
        out[j] *= sbuf[j]
    for j in range(n_):
        xj = x[j]
        if not _LO <= xj <= _HI:
            out[j] = np.exp(xj)


def _step_py(mean, cov, cmd, dt, shift, W, wval, const, t_c0, t_c1, t_col, t_off,
             t_amp, t_scale, ops, noise, n_lam, sq, wm, wc):  # pragma: no cover - compiled
    """``ukf_step_single``'s arithmetic in loops (compiled by numba; see the module docstring).

    Returns ``ok, mu (5,), P (5, 5), vw0 (2,), var (2,)``; ``ok`` is False (and the arrays
    meaningless) when ``n_lam * cov`` is not numerically positive definite.
    """
    n = 5
    mu = np.zeros(n)
    P = np.zeros((n, n))
    vw0 = np.zeros(2)
    var = np.zeros(2)
    # eq. (3.164): the lower factor of (n + lambda) P, column by column (LAPACK's dpotf2)
    A = np.empty((n, n))
    for i in range(n):
        for j in range(i + 1):
            A[i, j] = n_lam * cov[i, j]
    S = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= S[j, k] * S[j, k]
        if not s > 0.0:  # also NaN: the numpy step's jitter schedule takes over
            return False, mu, P, vw0, var
        d = np.sqrt(s)
        S[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    # the 15 sigma states (ukf.sigma_points' order): mean, + columns (5), noise (2), - columns
    # (5), noise (2)
    Y = np.empty((15, n))
    for d_ in range(n):
        m = mean[d_]
        Y[0, d_] = m
        Y[6, d_] = m
        Y[7, d_] = m
        Y[13, d_] = m
        Y[14, d_] = m
        for j in range(n):
            Y[1 + j, d_] = m + S[d_, j]
            Y[8 + j, d_] = m - S[d_, j]
    # eq. (10): the GP inputs [cmd, v_prev, omega_prev] of the 11 distinct states, as the
    # features [y, y^2, 1] of y = u - shift (_Fused._kernel_rows); the mean first
    M = W.shape[1]
    E = np.empty(11 * M)  # the exponents, row r at r M
    phi = np.empty(13)
    for r in range(11):
        y = r if r < 6 else r + 2  # rows 0-5 and 8-12 (the noise points repeat the mean)
        for d_ in range(4):
            phi[d_] = cmd[d_] - shift[d_]
        phi[4] = Y[y, 3] - shift[4]
        phi[5] = Y[y, 4] - shift[5]
        for d_ in range(6):
            phi[6 + d_] = phi[d_] * phi[d_]
        phi[12] = 1.0
        b = r * M
        for j in range(M):
            e = 0.0
            for k in range(13):
                e += phi[k] * W[k, j]
            E[b + j] = e
    K = np.empty(11 * M)
    vexp(E, K, np.empty(11 * M), np.empty(11 * M))
    mu_all = np.empty((11, 2))
    for r in range(11):
        b = r * M
        m = np.zeros(2)
        for t in range(t_c0.size):  # each term's columns feed its output's mean
            s = 0.0
            for j in range(t_c0[t], t_c1[t]):
                s += K[b + j] * wval[j]
            m[t_col[t]] += s
        mu_all[r, 0] = m[0] + const[0]
        mu_all[r, 1] = m[1] + const[1]
    k0 = K[:M]
    # the predictive variances at the mean: amp - |k Mt|^2 per term, clipped at 0, plus noise
    v = np.zeros(2)
    for t in range(t_c0.size):
        c0 = t_c0[t]
        m_ = t_c1[t] - c0
        Mt = ops[t_off[t]:t_off[t] + m_ * m_].reshape((m_, m_))
        a = np.zeros(m_)
        for i in range(m_):
            ki = k0[c0 + i]
            for j in range(m_):
                a[j] += ki * Mt[i, j]
        q = 0.0
        for j in range(m_):
            q += a[j] * a[j]
        v[t_col[t]] += max(t_amp[t] - q, 0.0) * t_scale[t]
    var[0] = v[0] + noise[0]
    var[1] = v[1] + noise[1]
    sd_v = sq * np.sqrt(max(var[0], 1e-12))
    sd_w = sq * np.sqrt(max(var[1], 1e-12))
    # velocities of the 15 sigma points (the noise points: the mean's, +- the GP's sd)
    vw = np.empty((15, 2))
    for i in range(15):
        r = i if i < 6 else (i - 2 if 8 <= i < 13 else 0)  # rollout._ORDER
        vw[i, 0] = mu_all[r, 0]
        vw[i, 1] = mu_all[r, 1]
    vw[6, 0] += sd_v
    vw[7, 1] += sd_w
    vw[13, 0] -= sd_v
    vw[14, 1] -= sd_w
    # the unicycle kinematics of the step (pipeline._propagate), every sigma point
    ss = 0.0
    cs = 0.0
    for i in range(15):
        th = Y[i, 2]
        dth = vw[i, 1] * dt
        mid = th + 0.5 * dth
        vdt = vw[i, 0] * dt
        Y[i, 0] += vdt * np.cos(mid)
        Y[i, 1] += vdt * np.sin(mid)
        Y[i, 2] = th + dth
        Y[i, 3] = vw[i, 0]
        Y[i, 4] = vw[i, 1]
        ss += wm[i] * np.sin(Y[i, 2])
        cs += wm[i] * np.cos(Y[i, 2])
    for d_ in range(n):
        s = 0.0
        for i in range(15):
            s += wm[i] * Y[i, d_]
        mu[d_] = s
    mu[2] = np.arctan2(ss, cs)  # circular mean
    two_pi = 2.0 * np.pi
    for i in range(15):
        for d_ in range(n):
            Y[i, d_] -= mu[d_]
        Y[i, 2] = np.remainder(Y[i, 2] + np.pi, two_pi) - np.pi  # wrap_angle
    for a_ in range(n):
        for b in range(a_ + 1):
            s = 0.0
            for i in range(15):
                s += wc[i] * Y[i, a_] * Y[i, b]
            P[a_, b] = s
            P[b, a_] = s
    mu[2] = np.remainder(mu[2] + np.pi, two_pi) - np.pi
    vw0[0] = mu_all[0, 0]
    vw0[1] = mu_all[0, 1]
    return True, mu, P, vw0, var


_compiled_step: Any = None
#: the compiled ``_vexp_py`` (set by ``_kernel``; ``_step_py`` calls it by this name)
vexp: Any = None
#: why the compiled step was switched off for this process (None: it was not)
_broken: str | None = None


def _disable(why: str) -> None:
    """Switch the compiled step off for this process, with one warning saying why."""
    global _broken
    if _broken is None:
        _broken = why
        warnings.warn(f"the compiled command step is unavailable ({why}); the streaming "
                      "pipeline uses the numpy step (the same predictions, slower). Reinstall "
                      'numba (pip install "terragp[fast]"), or set TERRAGP_JIT=0 to silence '
                      "this", RuntimeWarning, stacklevel=3)


def _njit(fn: Any) -> Any:
    import numba

    try:  # numba's disk cache next to this file, or its per-user cache directory
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # neither writable: compile in every process
        return numba.njit(cache=False, nogil=True)(fn)


def _kernel() -> Any:
    """The compiled step function (None when it was switched off)."""
    global _compiled_step, vexp
    if _compiled_step is None and _broken is None:
        try:
            vexp = _njit(_vexp_py)
            # no fastmath: sums in program order, the same numbers on every CPU
            _compiled_step = _njit(_step_py)
        except Exception as e:  # an import that fails (a broken numba install)
            _disable(f"{type(e).__name__}: {e}")
    return _compiled_step


def step(mean: np.ndarray, cov: np.ndarray, cmd: np.ndarray, dt: float, p: JitParams,
         weights: tuple[np.ndarray, np.ndarray, float, float]
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """One command step (:func:`~terragp.motion.rollout.ukf_step_single`'s returns), or None
    when the state factor needs the UKF's jitter schedule.

    ``weights`` are ``(wm, wc, n + lambda, sqrt(n + lambda))`` of the 15 sigma points.
    """
    wm, wc, n_lam, sq = weights
    kernel = _kernel()
    if kernel is None:
        return None
    try:
        ok, mu, P, vw0, var = kernel(
            np.ascontiguousarray(mean, dtype=float), np.ascontiguousarray(cov, dtype=float),
            np.ascontiguousarray(cmd, dtype=float), float(dt), p.shift, p.W, p.wval,
            p.const, p.t_c0, p.t_c1, p.t_col, p.t_off, p.t_amp, p.t_scale, p.ops, p.noise,
            n_lam, sq, wm, wc)
    except Exception as e:  # the first call compiles: a numba that cannot (not one we tested)
        _disable(f"{type(e).__name__}: {e}")
        return None
    if not ok:
        return None
    return mu, P, vw0, var
