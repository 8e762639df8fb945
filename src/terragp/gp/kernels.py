"""Covariance functions with log-space hyperparameters and analytic gradients.

A kernel maps inputs ``X`` (N, D) and ``Y`` (M, D) to a covariance matrix (N, M). Positive
hyperparameters are optimised in log space: ``kernel.theta`` holds ``log`` of every free
hyperparameter (in the order of :attr:`Kernel.hyperparameters`), and ``kernel.gradient(X)`` yields
``dK/dtheta_j`` one (N, N) matrix at a time, so the LML gradient never holds an (N, N, P) tensor.
Kernels compose with ``+`` and ``*`` (a number times a kernel is a :class:`ConstantKernel` product).

Seed 000's covariance (Berczi et al. 2015, Sec. III-C)::

    k(xi, xj) = theta3 * exp(-||xi - xj||^2 / (2 theta4)) * xi.T xj

is ``ConstantKernel(theta3) * SquaredExponential(sqrt(theta4)) * DotProduct(sigma_0=0)``, built by
:func:`berczi_kernel`.

References
----------
Rasmussen, C. E. and Williams, C. K. I. (2006). Gaussian Processes for Machine Learning, ch. 4
(eq. 4.9 squared exponential, eq. 4.17 dot product).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any, Literal, NamedTuple, overload

import numpy as np
from sklearn.base import BaseEstimator

__all__ = [
    "GradientTerm",
    "Hyperparameter",
    "Kernel",
    "ConstantKernel",
    "SquaredExponential",
    "DotProduct",
    "WhiteKernel",
    "Sum",
    "Product",
    "berczi_kernel",
]

Bounds = tuple[float, float] | str


class Hyperparameter(NamedTuple):
    """A kernel hyperparameter: its name, size, bounds (natural units) and whether it is fixed."""

    name: str
    n_elements: int
    bounds: np.ndarray  # (n_elements, 2), natural (not log) units
    fixed: bool


class GradientTerm(NamedTuple):
    """One ``dK/dtheta_j`` in the cheapest form a kernel knows (:meth:`Kernel.value_and_gradient`).

    ``matrix`` None: ``dK = scale * K``. ``is_factor``: ``dK = scale * K * matrix()``
    element-wise, and the factor ``matrix()`` returns is the caller's (it may overwrite it).
    Otherwise ``dK = scale * matrix()``, read only. ``matrix()`` returns a symmetric array;
    call it at most once, in theta order.
    """

    scale: float = 1.0
    matrix: Callable[[], np.ndarray] | None = None
    is_factor: bool = False


def _as_2d(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[:, None]
    return X


def _half_neg_sq_dist(X: np.ndarray) -> np.ndarray:
    """``-||x_i - x_j||^2 / 2`` (N, N) in one buffer and four passes: the exponent of the
    squared exponential, ``x_i . x_j - |x_i|^2 / 2 - |x_j|^2 / 2``, clipped at 0 (rounding)
    with an exact 0 diagonal."""
    hx = 0.5 * np.einsum("ij,ij->i", X, X)
    Z = X @ X.T  # [N, N]; numpy computes X X^T with syrk: exactly symmetric
    Z -= hx[:, None]
    Z -= hx[None, :]
    np.minimum(Z, 0.0, out=Z)
    np.fill_diagonal(Z, 0.0)
    return Z


def _sq_dist(X: np.ndarray, Y: np.ndarray | None) -> np.ndarray:
    """Squared Euclidean distances (N, M), in one buffer (no N x M temporaries)."""
    xx = np.einsum("ij,ij->i", X, X)
    if Y is None:
        D = X @ X.T  # [N, N]; numpy computes X X^T with syrk: exactly symmetric
        D *= -2.0
        D += xx[:, None]
        D += xx[None, :]
        np.fill_diagonal(D, 0.0)
    else:
        yy = np.einsum("ij,ij->i", Y, Y)
        D = X @ Y.T  # [N, M]
        D *= -2.0
        D += xx[:, None]
        D += yy[None, :]
    np.maximum(D, 0.0, out=D)
    return D


class Kernel(BaseEstimator):
    """Base class. Subclasses implement ``_hyperparameters``, ``_K``, ``_gradient`` and ``diag``.

    Constructor arguments are stored unchanged (scikit-learn convention), so ``get_params``,
    ``set_params`` and ``sklearn.base.clone`` work, including nested names such as
    ``k1__length_scale`` for composite kernels.
    """

    # --- hyperparameters -------------------------------------------------------------------
    @property
    def hyperparameters(self) -> list[Hyperparameter]:
        """Free and fixed hyperparameters in theta order."""
        return self._hyperparameters()

    def _hyperparameters(self) -> list[Hyperparameter]:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def n_dims(self) -> int:
        """Number of free (log-space) hyperparameters."""
        return sum(h.n_elements for h in self.hyperparameters if not h.fixed)

    @property
    def theta(self) -> np.ndarray:
        """Log of the free hyperparameters, flattened (P,)."""
        vals = [np.log(np.atleast_1d(np.asarray(getattr(self, h.name), dtype=float)))
                for h in self.hyperparameters if not h.fixed]
        return np.concatenate(vals) if vals else np.zeros(0)

    @theta.setter
    def theta(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_dims,):
            raise ValueError(f"theta must have shape ({self.n_dims},), got {theta.shape}")
        i = 0
        for h in self.hyperparameters:
            if h.fixed:
                continue
            seg = np.exp(theta[i:i + h.n_elements])
            old = getattr(self, h.name)
            if np.ndim(old) == 0 and h.n_elements == 1:
                setattr(self, h.name, float(seg[0]))
            else:
                setattr(self, h.name, seg.copy())
            i += h.n_elements

    @property
    def bounds(self) -> np.ndarray:
        """Log-space bounds of the free hyperparameters (P, 2)."""
        b = [np.log(h.bounds) for h in self.hyperparameters if not h.fixed]
        return np.vstack(b) if b else np.zeros((0, 2))

    def clone_with_theta(self, theta: np.ndarray) -> Kernel:
        """A copy of this kernel with ``theta`` set."""
        from sklearn.base import clone

        k = clone(self)
        k.theta = theta
        return k

    # --- evaluation ------------------------------------------------------------------------
    @overload
    def __call__(self, X: np.ndarray, Y: np.ndarray | None = None,
                 eval_gradient: Literal[False] = False) -> np.ndarray: ...

    @overload
    def __call__(self, X: np.ndarray, Y: np.ndarray | None = None, *,
                 eval_gradient: Literal[True]) -> tuple[np.ndarray, np.ndarray]: ...

    def __call__(self, X: np.ndarray, Y: np.ndarray | None = None,
                 eval_gradient: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Covariance ``K(X, Y)``; with ``eval_gradient`` also ``dK/dtheta`` as (N, N, P).

        ``eval_gradient`` is only defined for ``Y is None`` (as in scikit-learn). Prefer
        :meth:`gradient` for large N: it yields one (N, N) matrix at a time.
        """
        X = _as_2d(X)
        Y = None if Y is None else _as_2d(Y)
        if Y is not None and Y.shape[1] != X.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features but Y has {Y.shape[1]}")
        K = self._K(X, Y)
        if not eval_gradient:
            return K
        if Y is not None:
            raise ValueError("eval_gradient=True is only supported when Y is None")
        n = X.shape[0]
        G = np.empty((n, n, self.n_dims))
        for j, dK in enumerate(self._gradient(X)):
            G[:, :, j] = dK
        return K, G

    def gradient(self, X: np.ndarray) -> Iterator[np.ndarray]:
        """Yield ``dK(X, X)/dtheta_j`` (N, N) for each free log-hyperparameter, in theta order."""
        yield from self._gradient(_as_2d(X))

    def value_and_gradient(self, X: np.ndarray) -> tuple[np.ndarray, Iterator[GradientTerm]]:
        """``K(X, X)`` and its derivatives ``dK/dtheta_j`` (theta order) as :class:`GradientTerm`.

        Where a kernel's derivatives are ``K`` times a scalar or an element-wise factor (a
        constant's ``dK/dlog c = K``, the squared exponential's ``dK/dlog l = K * r^2 / l^2``,
        and products of such kernels), the terms say so and reuse what the evaluation of ``K``
        computed: an LML gradient then needs no ``dK`` matrix for a scale and one factor
        matrix for a length scale (seed 000's kernel: one N x N matrix instead of two full
        derivative evaluations). Other kernels yield their :meth:`gradient` matrices, lazily.
        """
        X = _as_2d(X)
        K, terms = self._K_terms(X)
        if terms is None:
            return K, (GradientTerm(matrix=_owned(dK)) for dK in self._gradient(X))
        return K, iter(terms)

    def _K_terms(self, X: np.ndarray) -> tuple[np.ndarray, list[GradientTerm] | None]:
        """``K(X, X)`` and its derivatives as scale or factor terms; ``None`` where some
        derivative is neither (then :meth:`value_and_gradient` falls back on ``_gradient``)."""
        return self._K(X, None), None

    def _K(self, X: np.ndarray, Y: np.ndarray | None) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _gradient(self, X: np.ndarray) -> Iterator[np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def diag(self, X: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """``diag(K(X, X))`` (N,) without forming the matrix."""
        raise NotImplementedError

    # --- algebra ---------------------------------------------------------------------------
    def __add__(self, other: Any) -> Kernel:
        if not isinstance(other, Kernel):
            other = ConstantKernel(float(other), constant_value_bounds="fixed")
        return Sum(self, other)

    def __radd__(self, other: Any) -> Kernel:
        if not isinstance(other, Kernel):
            other = ConstantKernel(float(other), constant_value_bounds="fixed")
        return Sum(other, self)

    def __mul__(self, other: Any) -> Kernel:
        if not isinstance(other, Kernel):
            other = ConstantKernel(float(other))
        return Product(self, other)

    def __rmul__(self, other: Any) -> Kernel:
        if not isinstance(other, Kernel):
            other = ConstantKernel(float(other))
        return Product(other, self)

    # --- serialisation (JSON-able specs, never pickle) --------------------------------------
    def to_spec(self) -> dict:
        """A JSON-able description ``{"type": name, "params": {...}}`` of this kernel."""
        params: dict[str, Any] = {}
        for key, val in self.get_params(deep=False).items():
            if isinstance(val, Kernel):
                params[key] = val.to_spec()
            elif isinstance(val, np.ndarray):
                params[key] = val.tolist()
            elif isinstance(val, tuple):
                params[key] = list(val)
            else:
                params[key] = val
        return {"type": type(self).__name__, "params": params}

    @staticmethod
    def from_spec(spec: dict) -> Kernel:
        """Rebuild a kernel from :meth:`to_spec` output (only terragp's kernel types)."""
        try:
            cls = _KERNEL_TYPES[spec["type"]]
        except KeyError:
            raise ValueError(f"unknown kernel type {spec.get('type')!r}; known: "
                             f"{sorted(_KERNEL_TYPES)}") from None
        params: dict[str, Any] = {}
        for key, val in spec["params"].items():
            if isinstance(val, dict) and "type" in val:
                params[key] = Kernel.from_spec(val)
            elif key.endswith("_bounds") and isinstance(val, list):
                params[key] = tuple(val)
            elif isinstance(val, list):
                params[key] = np.asarray(val, dtype=float)
            else:
                params[key] = val
        return cls(**params)


def _owned(A: np.ndarray) -> Callable[[], np.ndarray]:
    return lambda: A


def _bounds_array(bounds: Bounds, n: int) -> tuple[np.ndarray, bool]:
    if isinstance(bounds, str):
        if bounds != "fixed":
            raise ValueError(f"bounds must be a (low, high) pair or 'fixed', got {bounds!r}")
        return np.ones((n, 2)), True
    b = np.asarray(bounds, dtype=float)
    if b.shape == (2,):
        b = np.tile(b, (n, 1))
    if b.shape != (n, 2) or np.any(b <= 0) or np.any(b[:, 0] > b[:, 1]):
        raise ValueError(f"bounds must be positive (low, high) pairs, got {bounds!r}")
    return b, False


class ConstantKernel(Kernel):
    """``k(x, y) = constant_value`` (a scale when multiplied with another kernel)."""

    def __init__(self, constant_value: float = 1.0, constant_value_bounds: Bounds = (1e-5, 1e5)):
        self.constant_value = constant_value
        self.constant_value_bounds = constant_value_bounds

    def _hyperparameters(self):
        b, fixed = _bounds_array(self.constant_value_bounds, 1)
        return [Hyperparameter("constant_value", 1, b, fixed)]

    def _K(self, X, Y):
        m = X.shape[0] if Y is None else Y.shape[0]
        return np.full((X.shape[0], m), float(self.constant_value))

    def _gradient(self, X):
        if not self.hyperparameters[0].fixed:
            # d c / d log c = c
            yield np.full((X.shape[0], X.shape[0]), float(self.constant_value))

    def _K_terms(self, X):
        return self._K(X, None), ([] if self.hyperparameters[0].fixed else [GradientTerm()])

    def diag(self, X):
        return np.full(_as_2d(X).shape[0], float(self.constant_value))

    def __repr__(self) -> str:
        return f"{math.sqrt(self.constant_value):.3g}**2"


class SquaredExponential(Kernel):
    """``k(x, y) = exp(-1/2 sum_d (x_d - y_d)^2 / length_scale_d^2)`` (RW eq. 4.9).

    ``length_scale`` a float is isotropic; an array of D values gives one per input dimension
    (automatic relevance determination).
    """

    def __init__(self, length_scale: float | np.ndarray = 1.0,
                 length_scale_bounds: Bounds = (1e-5, 1e5)):
        self.length_scale = length_scale
        self.length_scale_bounds = length_scale_bounds

    @property
    def anisotropic(self) -> bool:
        return np.ndim(self.length_scale) > 0 and np.size(self.length_scale) > 1

    def _hyperparameters(self):
        n = int(np.size(self.length_scale))
        b, fixed = _bounds_array(self.length_scale_bounds, n)
        return [Hyperparameter("length_scale", n, b, fixed)]

    def _scaled(self, X):
        ls = np.asarray(self.length_scale, dtype=float)
        if self.anisotropic and ls.shape[0] != X.shape[1]:
            raise ValueError(f"SquaredExponential has {ls.shape[0]} length scales but the "
                             f"input has {X.shape[1]} dimensions")
        return X / ls

    def _K(self, X, Y):
        Xs = self._scaled(X)
        if Y is None:
            Z = _half_neg_sq_dist(Xs)  # -r^2 / (2 l^2)
            np.exp(Z, out=Z)
            return Z
        K = _sq_dist(Xs, self._scaled(Y))  # r^2 / l^2
        K *= -0.5
        np.exp(K, out=K)
        return K

    def _K_terms(self, X):
        if self.hyperparameters[0].fixed:
            return self._K(X, None), []
        Xs = self._scaled(X)
        if self.anisotropic:
            def factor(d: int) -> Callable[[], np.ndarray]:
                def f() -> np.ndarray:  # dK/dlog l_d = K (x_d - y_d)^2 / l_d^2
                    diff = Xs[:, d:d + 1] - Xs[:, d:d + 1].T
                    diff *= diff
                    return diff
                return f
            return self._K(X, None), [GradientTerm(matrix=factor(d), is_factor=True)
                                      for d in range(X.shape[1])]
        Z = _half_neg_sq_dist(Xs)  # -r^2 / (2 l^2), kept for the factor

        def r2() -> np.ndarray:  # dK/dlog l = K r^2 / l^2
            return np.multiply(Z, -2.0, out=Z)

        return np.exp(Z), [GradientTerm(matrix=r2, is_factor=True)]

    def _gradient(self, X):
        if self.hyperparameters[0].fixed:
            return
        Xs = self._scaled(X)
        if not self.anisotropic:
            R = _sq_dist(Xs, None)
            K = np.exp(-0.5 * R)
            # dK/dlog l = K * r^2 / l^2
            R *= K
            yield R
        else:
            K = self._K(X, None)
            for d in range(X.shape[1]):
                diff = Xs[:, d:d + 1] - Xs[:, d:d + 1].T
                diff *= diff
                diff *= K  # dK/dlog l_d = K (x_d - y_d)^2 / l_d^2
                yield diff

    def diag(self, X):
        return np.ones(_as_2d(X).shape[0])

    def __repr__(self) -> str:
        ls = self.length_scale
        if np.ndim(ls) == 0:
            return f"SE(length_scale={float(ls):.3g})"
        return f"SE(length_scale=[{', '.join(f'{v:.3g}' for v in np.ravel(ls))}])"


class DotProduct(Kernel):
    """``k(x, y) = sigma_0^2 + x . y`` (RW eq. 4.17, homogeneous when ``sigma_0 = 0``).

    With ``sigma_0 = 0`` (the default) the kernel has no free hyperparameter.
    """

    def __init__(self, sigma_0: float = 0.0, sigma_0_bounds: Bounds = (1e-5, 1e5)):
        self.sigma_0 = sigma_0
        self.sigma_0_bounds = sigma_0_bounds

    def _hyperparameters(self):
        b, fixed = _bounds_array(self.sigma_0_bounds, 1)
        return [Hyperparameter("sigma_0", 1, b, fixed or float(self.sigma_0) == 0.0)]

    def _K(self, X, Y):
        K = X @ (X if Y is None else Y).T
        if float(self.sigma_0) != 0.0:
            K += float(self.sigma_0) ** 2
        return K

    def _gradient(self, X):
        if not self.hyperparameters[0].fixed:
            yield np.full((X.shape[0], X.shape[0]), 2.0 * float(self.sigma_0) ** 2)

    def _K_terms(self, X):
        return self._K(X, None), ([] if self.hyperparameters[0].fixed else None)

    def diag(self, X):
        X = _as_2d(X)
        return np.einsum("ij,ij->i", X, X) + float(self.sigma_0) ** 2

    def __repr__(self) -> str:
        return f"DotProduct(sigma_0={float(self.sigma_0):.3g})"


class WhiteKernel(Kernel):
    """``k(x, y) = noise_level`` if ``x`` and ``y`` are the same training point, else 0.

    As in scikit-learn, ``K(X)`` is ``noise_level * I`` and ``K(X, Y)`` is zero for test inputs.
    """

    def __init__(self, noise_level: float = 1.0, noise_level_bounds: Bounds = (1e-5, 1e5)):
        self.noise_level = noise_level
        self.noise_level_bounds = noise_level_bounds

    def _hyperparameters(self):
        b, fixed = _bounds_array(self.noise_level_bounds, 1)
        return [Hyperparameter("noise_level", 1, b, fixed)]

    def _K(self, X, Y):
        if Y is None:
            return float(self.noise_level) * np.eye(X.shape[0])
        return np.zeros((X.shape[0], Y.shape[0]))

    def _gradient(self, X):
        if not self.hyperparameters[0].fixed:
            yield float(self.noise_level) * np.eye(X.shape[0])

    def _K_terms(self, X):  # dK/dlog s = s I = K
        return self._K(X, None), ([] if self.hyperparameters[0].fixed else [GradientTerm()])

    def diag(self, X):
        return np.full(_as_2d(X).shape[0], float(self.noise_level))

    def __repr__(self) -> str:
        return f"WhiteKernel(noise_level={float(self.noise_level):.3g})"


class _Binary(Kernel):
    def __init__(self, k1: Kernel, k2: Kernel):
        self.k1 = k1
        self.k2 = k2

    def _hyperparameters(self):
        out = []
        for pre, k in (("k1__", self.k1), ("k2__", self.k2)):
            out += [h._replace(name=pre + h.name) for h in k.hyperparameters]
        return out

    @property
    def theta(self) -> np.ndarray:
        return np.concatenate([self.k1.theta, self.k2.theta])

    @theta.setter
    def theta(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_dims,):
            raise ValueError(f"theta must have shape ({self.n_dims},), got {theta.shape}")
        n1 = self.k1.n_dims
        self.k1.theta = theta[:n1]
        self.k2.theta = theta[n1:]

    @property
    def bounds(self) -> np.ndarray:
        return np.vstack([self.k1.bounds, self.k2.bounds])


class Sum(_Binary):
    """``k1 + k2``."""

    def _K(self, X, Y):
        K = self.k1._K(X, Y)
        K += self.k2._K(X, Y)
        return K

    def _gradient(self, X):
        yield from self.k1._gradient(X)
        yield from self.k2._gradient(X)

    def diag(self, X):
        return self.k1.diag(X) + self.k2.diag(X)

    def __repr__(self) -> str:
        return f"{self.k1!r} + {self.k2!r}"


class Product(_Binary):
    """``k1 * k2`` (element-wise), evaluated in place: a constant factor only scales."""

    def _K(self, X, Y):
        flat = _se_dot_factors(self)
        if flat is not None:
            return _se_dot_eval(flat, X, Y, keep_exponent=False)[0]
        if isinstance(self.k1, ConstantKernel):
            K = self.k2._K(X, Y)
            K *= float(self.k1.constant_value)
            return K
        if isinstance(self.k2, ConstantKernel):
            K = self.k1._K(X, Y)
            K *= float(self.k2.constant_value)
            return K
        K = self.k1._K(X, Y)
        K2 = self.k2._K(X, Y)
        K *= K2
        return K

    def _K_terms(self, X):
        flat = _se_dot_factors(self)
        if flat is not None:  # seed 000's kernel: one fused evaluation, the exponent kept
            K, Z = _se_dot_eval(flat, X, None, keep_exponent=True)
            assert Z is not None
            terms: list[GradientTerm] = []
            for f in flat:
                if isinstance(f, ConstantKernel) and not f.hyperparameters[0].fixed:
                    terms.append(GradientTerm())  # dK/dlog c = K
                elif isinstance(f, SquaredExponential) and not f.hyperparameters[0].fixed:
                    # dK/dlog l = K r^2 / l^2 = -2 K Z
                    terms.append(GradientTerm(scale=-2.0, matrix=_owned(Z), is_factor=True))
            return K, terms
        # d(K1 * K2)/dtheta_1 = (K1 * F) * K2 = K * F: scale and factor terms carry over
        for kc, ko in ((self.k1, self.k2), (self.k2, self.k1)):
            if isinstance(kc, ConstantKernel):
                K, to = ko._K_terms(X)
                K *= float(kc.constant_value)
                tc = [] if kc.hyperparameters[0].fixed else [GradientTerm()]
                if to is None:
                    return K, None
                return K, (tc + to if kc is self.k1 else to + tc)
        K, t1 = self.k1._K_terms(X)
        K2, t2 = self.k2._K_terms(X)
        K *= K2
        del K2
        if t1 is None or t2 is None:
            return K, None
        return K, t1 + t2

    def _gradient(self, X):
        if self.k1.n_dims:
            K2 = self.k2._K(X, None)
            for dK in self.k1._gradient(X):
                dK *= K2
                yield dK
            del K2
        if self.k2.n_dims:
            K1 = self.k1._K(X, None)
            for dK in self.k2._gradient(X):
                dK *= K1
                yield dK

    def diag(self, X):
        return self.k1.diag(X) * self.k2.diag(X)

    def __repr__(self) -> str:
        return f"{self.k1!r} * {self.k2!r}"


def _flat_product(k: Kernel) -> list[Kernel]:
    if isinstance(k, Product):
        return _flat_product(k.k1) + _flat_product(k.k2)
    return [k]


def _se_dot_factors(k: Product) -> list[Kernel] | None:
    """The factors of a product of constants, one isotropic squared exponential and at most
    one dot product without a free hyperparameter (seed 000's kernel and its kin), in theta
    order; ``None`` for any other product."""
    flat = _flat_product(k)
    kinds = [type(f) for f in flat]
    if kinds.count(SquaredExponential) != 1 or kinds.count(DotProduct) > 1:
        return None
    if any(t not in (ConstantKernel, SquaredExponential, DotProduct) for t in kinds):
        return None
    for f in flat:
        if isinstance(f, SquaredExponential) and f.anisotropic:
            return None
        if isinstance(f, DotProduct) and not f.hyperparameters[0].fixed:
            return None
    return flat


#: Elements per row block of the fused evaluation (a block stays in cache).
_FUSED_BLOCK = 1 << 15


def _se_dot_eval(flat: list[Kernel], X: np.ndarray, Y: np.ndarray | None,
                 keep_exponent: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """``c exp(-r^2 / (2 l^2)) (x . y + s0^2)`` from one Gram matrix ``G = X Y^T``.

    The squared exponential's exponent is ``(G - |x|^2 / 2 - |y|^2 / 2) / l^2`` and the dot
    product is ``G`` itself: one ``X Y^T`` instead of two, and the element-wise work done row
    block by row block in cache (the exponent, its exponential, the product) instead of
    full-matrix passes. ``keep_exponent`` also returns the exponent ``-r^2 / (2 l^2)`` as an
    N x M array (the length-scale derivative's factor is ``-2`` times it).
    """
    c = 1.0
    se: SquaredExponential | None = None
    dot: DotProduct | None = None
    for f in flat:
        if isinstance(f, ConstantKernel):
            c *= float(f.constant_value)
        elif isinstance(f, SquaredExponential):
            se = f
        elif isinstance(f, DotProduct):
            dot = f
    assert se is not None
    inv_l2 = 1.0 / float(se.length_scale) ** 2
    sym = Y is None
    Yv = X if Y is None else Y
    if Yv.shape[1] != X.shape[1]:
        raise ValueError(f"X has {X.shape[1]} features but Y has {Yv.shape[1]}")
    hx = (0.5 * inv_l2) * np.einsum("ij,ij->i", X, X)
    hy = hx if sym else (0.5 * inv_l2) * np.einsum("ij,ij->i", Yv, Yv)
    G = X @ Yv.T  # [N, M]; X X^T by syrk: exactly symmetric
    n, m = G.shape
    Z = np.empty_like(G) if keep_exponent else None
    K = G if (dot is not None or Z is None) else np.empty_like(G)
    s0 = float(dot.sigma_0) ** 2 if dot is not None else 0.0
    rows = max(1, _FUSED_BLOCK // max(m, 1))
    for i0 in range(0, n, rows):
        i1 = min(n, i0 + rows)
        g = G[i0:i1]
        z = g * inv_l2 if Z is None else np.multiply(g, inv_l2, out=Z[i0:i1])
        z -= hx[i0:i1, None]
        z -= hy[None, :]
        np.minimum(z, 0.0, out=z)  # r^2 >= 0 despite rounding
        if sym:
            np.fill_diagonal(z[:, i0:i1], 0.0)
        e = np.exp(z, out=z) if Z is None else np.exp(z)
        if c != 1.0:
            e *= c
        if dot is None:
            K[i0:i1] = e
        else:
            if s0 != 0.0:
                g += s0
            g *= e
    return K, Z


_KERNEL_TYPES = {c.__name__: c for c in
                 (ConstantKernel, SquaredExponential, DotProduct, WhiteKernel, Sum, Product)}


def berczi_kernel(theta3: float = 1.0, theta4: float = 1.0, *,
                  theta3_bounds: Bounds = (1e-5, 1e5),
                  theta4_bounds: Bounds = (1e-6, 1e6)) -> Kernel:
    """Seed 000's covariance ``theta3 * exp(-||xi - xj||^2 / (2 theta4)) * xi.T xj``.

    Built as ``ConstantKernel(theta3) * SquaredExponential(sqrt(theta4)) * DotProduct(0)``: the
    paper's ``theta4`` is the squared length scale. ``theta3`` sets how fast the prior variance
    grows away from the origin, ``theta4`` the smoothness (Berczi et al. 2015, Sec. III-C).
    """
    if theta3 <= 0 or theta4 <= 0:
        raise ValueError(f"theta3 and theta4 must be positive, got {theta3}, {theta4}")
    ls_bounds = (theta4_bounds if isinstance(theta4_bounds, str)
                 else (math.sqrt(theta4_bounds[0]), math.sqrt(theta4_bounds[1])))
    return Product(
        Product(ConstantKernel(theta3, theta3_bounds),
                SquaredExponential(math.sqrt(theta4), ls_bounds)),
        DotProduct(sigma_0=0.0),
    )
