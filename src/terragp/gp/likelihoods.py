"""Likelihoods ``p(y | f)`` for the Laplace approximation, with derivatives to third order.

Binary labels are ``y in {-1, +1}`` as in RW ch. 3; ``derivatives(y, f)`` returns
``(log p, d log p/df, d^2 log p/df^2, d^3 log p/df^3)`` element-wise (the likelihoods factorise),
computed without overflow (``log_expit``, ``log_ndtr``). ``predict_proba(mu, var)`` returns
``p(y = +1)`` under a Gaussian latent ``N(mu, var)``.

The one-dimensional predictive integral of seed 000 (Berczi et al. 2015, Sec. III-C; RW eq. 3.25)
``pi* = int sigma(f) N(f | mu, var) df`` is computed by Gauss-Hermite quadrature with
``n_quadrature`` nodes (default 64) when the latent standard deviation is at most 1, and for
wider latents by splitting the sigmoid into a unit step (whose integral is ``Phi(mu / sd)``) plus
a smooth, fast-decaying remainder integrated by Gauss-Legendre. Measured against adaptive
quadrature (``scipy.integrate.quad``, relative tolerance 1e-13) on |mu| <= 30 and
0.1 <= sd <= 100 its absolute error is below 1e-12 (tests/gp/test_likelihoods.py). For the
probit likelihood the integral is exact: ``Phi(mu / sqrt(1 + var))`` (RW eq. 3.80). The
"probit-style" approximation for the logistic (MacKay 1992; RW sec. 3.9) ``sigma(kappa mu)``,
``kappa = (1 + pi var / 8)^-1/2``, is available as ``method="probit_approx"``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.special import expit, log_expit, log_ndtr, ndtr

__all__ = ["Gaussian", "Likelihood", "Logistic", "Probit", "RobustLogistic", "get_likelihood"]

_SQRT2PI = np.sqrt(2.0 * np.pi)


class Likelihood:
    """Base class: element-wise log-likelihood and its derivatives in ``f``."""

    name = "base"

    def derivatives(self, y: np.ndarray, f: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def predict_proba(self, mu: np.ndarray, var: np.ndarray, method: str = "quadrature",
                      n_quadrature: int = 64) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def spec(self) -> str | None:
        """The string :func:`get_likelihood` resolves back to this likelihood, or None when
        there is none (a user's own class, a subclass of ours included): what a model file
        stores. Checked by resolving it: the string must give this class with these
        parameters back."""
        try:
            back = get_likelihood(self._spec_string())
        except ValueError:
            return None
        same = type(back) is type(self) and vars(back) == vars(self)
        return self._spec_string() if same else None

    def _spec_string(self) -> str:
        return self.name

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _frozen(a: np.ndarray) -> np.ndarray:
    """Read-only: the quadrature rules are cached and shared."""
    a.flags.writeable = False
    return a


@lru_cache(maxsize=8)
def _gauss_hermite(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.hermite.hermgauss(n)
    # int g(f) N(f|mu, s^2) df = sum_i w_i/sqrt(pi) g(mu + sqrt(2) s x_i)
    return _frozen(np.sqrt(2.0) * x), _frozen(w / np.sqrt(np.pi))


class Logistic(Likelihood):
    """``p(y | f) = sigma(y f) = 1 / (1 + exp(-y f))`` (RW eq. 3.2, 3.15)."""

    name = "logistic"

    def derivatives(self, y, f):
        t = 0.5 * (y + 1.0)  # RW eq. 3.15: t in {0, 1}
        pi = expit(f)
        lp = log_expit(y * f)
        d1 = t - pi
        w = pi * (1.0 - pi)
        d2 = -w
        d3 = -w * (1.0 - 2.0 * pi)
        return lp, d1, d2, d3

    def predict_proba(self, mu, var, method="quadrature", n_quadrature=64):
        mu = np.asarray(mu, dtype=float)
        var = np.maximum(np.asarray(var, dtype=float), 0.0)
        if method == "probit_approx":
            kappa = 1.0 / np.sqrt(1.0 + np.pi * var / 8.0)  # MacKay (1992), RW sec. 3.9
            return expit(kappa * mu)
        if method != "quadrature":
            raise ValueError(f"method must be 'quadrature' or 'probit_approx', got {method!r}")
        return _logistic_normal_integral(mu, var, n_quadrature)


def _logistic_normal_integral(mu: np.ndarray, var: np.ndarray, n: int = 64) -> np.ndarray:
    """``int sigma(f) N(f | mu, var) df`` to about 1e-15 absolute (see the module doc).

    For ``sd <= 1`` Gauss-Hermite with ``n`` nodes is exact to rounding. For wide Gaussians
    sigma looks like a step: write ``sigma = H + r`` with ``H`` the unit step, so the integral is
    ``Phi(mu / sd) + int r(u) N(u | mu, var) du``; ``r`` is odd, decays like ``exp(-|u|)`` and is
    smooth on each half line, so Gauss-Legendre on ``[0, 40]`` (both halves) is exact to
    rounding.
    """
    mu = np.asarray(mu, dtype=float)
    sd = np.sqrt(np.maximum(np.asarray(var, dtype=float), 0.0))
    mu, sd = np.broadcast_arrays(mu, sd)
    out = np.empty(mu.shape)
    flat_mu, flat_sd, flat_out = mu.ravel(), sd.ravel(), out.reshape(-1)
    z, wz = _gauss_hermite(n)
    u, wu = _legendre_half_line(n)
    for i in range(0, flat_mu.size, 8192):
        m = flat_mu[i:i + 8192]
        s = flat_sd[i:i + 8192]
        res = np.empty(m.shape)
        narrow = s <= 1.0
        if np.any(narrow):
            res[narrow] = expit(m[narrow, None] + s[narrow, None] * z) @ wz
        wide = ~narrow
        if np.any(wide):
            mw, sw = m[wide, None], s[wide, None]
            r = expit(-u)  # |r(u)| on either half line
            pos = (r * np.exp(-0.5 * ((u - mw) / sw) ** 2)) @ wu
            neg = (r * np.exp(-0.5 * ((u + mw) / sw) ** 2)) @ wu
            res[wide] = ndtr(m[wide] / s[wide]) + (neg - pos) / (_SQRT2PI * s[wide])
        flat_out[i:i + 8192] = res
    return np.clip(out, 0.0, 1.0)


@lru_cache(maxsize=8)
def _legendre_half_line(n: int, upper: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return _frozen(0.5 * (x + 1.0) * upper), _frozen(0.5 * upper * w)


class Probit(Likelihood):
    """``p(y | f) = Phi(y f)`` (RW eq. 3.16)."""

    name = "probit"

    def derivatives(self, y, f):
        z = y * f
        lp = log_ndtr(z)
        # r = N(f) / Phi(y f), computed in log space for stability in the tails
        r = np.exp(-0.5 * f * f - np.log(_SQRT2PI) - lp)
        d1 = y * r
        d2 = -r * r - z * r
        # d3 = d/df d2 with dr/df = -r (z + r) y ... derived from d2 = -r^2 - y f r
        dr = -y * r * (z + r)
        d3 = -2.0 * r * dr - y * r - z * dr
        return lp, d1, d2, d3

    def predict_proba(self, mu, var, method="quadrature", n_quadrature=64):
        if method not in ("quadrature", "probit_approx", "exact"):
            raise ValueError(f"unknown method {method!r}")
        return ndtr(np.asarray(mu, dtype=float) / np.sqrt(1.0 + np.maximum(var, 0.0)))


class RobustLogistic(Likelihood):
    """An epsilon-contaminated logistic: ``p(y | f) = eps / 2 + (1 - eps) sigma(y f)``.

    A label is drawn from the logistic model with probability ``1 - eps`` and is a fair coin
    otherwise (RW sec. 3.9 on robust likelihoods; GPML's ``likMix`` of a logistic and a constant
    ``likUni``). The latent ``f`` then describes the class of the input, not of its noisy label:
    a few flipped labels cost at most ``log(2 / eps)`` each instead of growing without bound, so
    they no longer hold the latent near zero.

    Parameters
    ----------
    epsilon : float in (0, 1)
        Share of labels that carry no information.

    Notes
    -----
    With ``s = sigma(y f)``, ``g = s (1 - s)``, ``a = 1 - eps``, ``p = eps/2 + a s`` (y^2 = 1):

    * ``d log p / df = a y g / p``
    * ``d2 = a g (1 - 2 s) / p - a^2 g^2 / p^2``
    * ``d3 = a y g ((1 - 2 s)^2 - 2 g) / p - 3 a^2 y g^2 (1 - 2 s) / p^2 + 2 a^3 y g^3 / p^3``

    The likelihood is not log-concave: ``d2 > 0`` (``W < 0``) for points the latent contradicts
    (``y f`` below about ``log(eps / 2)``). The Laplace code then uses ``W+ = max(W, 0)`` (see
    :mod:`terragp.gp.inference`).

    ``predict_proba(mu, var)`` is the probability of the **class**, ``int sigma(f) N(f | mu, var)
    df`` (the noise-free part; what a map of the terrain needs); :meth:`label_proba` is the
    probability of a noisy label, ``eps / 2 + (1 - eps)`` times it.
    """

    name = "robust_logistic"

    def __init__(self, epsilon: float = 0.1):
        epsilon = float(epsilon)
        if not 0.0 < epsilon < 1.0:
            raise ValueError(f"epsilon={epsilon} must be in (0, 1)")
        self.epsilon = epsilon

    def _spec_string(self) -> str:
        return f"robust_logistic:{self.epsilon:.17g}"

    def derivatives(self, y, f):
        eps = self.epsilon
        a = 1.0 - eps
        z = y * f
        s = expit(z)
        g = s * (1.0 - s)
        lp = np.logaddexp(np.log(0.5 * eps), np.log(a) + log_expit(z))
        p = 0.5 * eps + a * s
        q = a * g / p  # a g / p
        u = 1.0 - 2.0 * s
        d1 = y * q
        d2 = q * u - q * q
        d3 = y * (q * (u * u - 2.0 * g) - 3.0 * q * q * u + 2.0 * q ** 3)
        return lp, d1, d2, d3

    def predict_proba(self, mu, var, method="quadrature", n_quadrature=64):
        return Logistic().predict_proba(mu, var, method=method, n_quadrature=n_quadrature)

    def label_proba(self, mu, var, method="quadrature", n_quadrature=64):
        """``p(label = +1)``: ``eps / 2 + (1 - eps) int sigma(f) N(f | mu, var) df``."""
        return 0.5 * self.epsilon + (1.0 - self.epsilon) * self.predict_proba(
            mu, var, method=method, n_quadrature=n_quadrature)

    def __repr__(self) -> str:
        return f"RobustLogistic(epsilon={self.epsilon:.3g})"


class Gaussian(Likelihood):
    """``p(y | f) = N(y | f, noise_variance)``: Laplace with it is exact regression (tests)."""

    name = "gaussian"

    def __init__(self, noise_variance: float = 1.0):
        self.noise_variance = float(noise_variance)

    def derivatives(self, y, f):
        s2 = self.noise_variance
        r = y - f
        lp = -0.5 * r * r / s2 - 0.5 * np.log(2.0 * np.pi * s2)
        return lp, r / s2, np.full_like(f, -1.0 / s2), np.zeros_like(f)

    def predict_proba(self, mu, var, method="quadrature", n_quadrature=64):
        raise ValueError("the Gaussian likelihood is for regression; it has no class probability")

    def __repr__(self) -> str:
        return f"Gaussian(noise_variance={self.noise_variance:.3g})"


def get_likelihood(likelihood: str | Likelihood) -> Likelihood:
    """Resolve ``"logistic"`` / ``"probit"`` / ``"robust_logistic"`` (``epsilon`` 0.1) /
    ``"robust_logistic:EPS"`` or pass a :class:`Likelihood` through.

    The string form keeps a classifier's constructor parameters JSON-able (model files).
    """
    if isinstance(likelihood, Likelihood):
        return likelihood
    if isinstance(likelihood, str) and likelihood.startswith("robust_logistic"):
        rest = likelihood[len("robust_logistic"):]
        if rest == "":
            return RobustLogistic()
        try:
            if not rest.startswith(":"):
                raise ValueError
            return RobustLogistic(float(rest[1:]))
        except ValueError:
            raise ValueError(f"robust likelihood {likelihood!r}: expected 'robust_logistic' or "
                             "'robust_logistic:EPS' with EPS in (0, 1)") from None
    table = {"logistic": Logistic, "probit": Probit}
    if likelihood not in table:
        raise ValueError(f"likelihood must be one of {sorted(table)} or a Likelihood instance, "
                         f"got {likelihood!r}")
    return table[likelihood]()
