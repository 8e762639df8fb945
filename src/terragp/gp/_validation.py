"""Boundary checks for the GP estimators: clear messages, never a deep numpy traceback.

Two kinds: the data given to ``fit`` and ``predict`` (:func:`check_X`,
:func:`check_y_regression`, :func:`check_y_classification`, :func:`check_finite_prediction`), and
a saved state given to ``from_state`` (:func:`check_classifier_state`,
:func:`check_regressor_state`), which a model file may carry edited by hand: its metadata and the
shapes of its arrays are checked before any kernel matrix is built.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from terragp.errors import InputError

__all__ = [
    "MAX_GP_TRAIN",
    "MAX_HYPERPARAMETER",
    "ArrayShapes",
    "check_X",
    "check_classifier_state",
    "check_finite_kernel",
    "check_finite_prediction",
    "check_regressor_state",
    "check_same_length",
    "check_y_classification",
    "check_y_regression",
    "shapes_of",
]

#: Most training points a saved GP state may hold (its kernel matrix: 8 N^2 bytes, 3.2 GB).
MAX_GP_TRAIN = 20_000
#: Most training points a saved sparse GP state may hold (its N x M factor: 8 N M bytes).
MAX_SPARSE_TRAIN = 2_000_000
#: Most inducing inputs of a saved sparse GP state; N x M is at most ``MAX_SPARSE_TRAIN * 500``.
MAX_INDUCING = 20_000
#: Largest magnitude of a saved hyperparameter; non-zero ones are at least its inverse.
MAX_HYPERPARAMETER = 1e12
_MAX_FEATURES = 100_000
_MAX_SPEC_DEPTH = 16

#: Array name -> (shape, dtype), what a state check needs of the arrays (not their data).
ArrayShapes = Mapping[str, tuple[tuple[int, ...], np.dtype]]


def _as_array(v: Any, name: str) -> np.ndarray:
    if isinstance(v, np.ndarray):
        return v
    try:
        return np.asarray(v)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise InputError(f"{name} must be an array (rows of equal length); numpy could not "
                         f"make one of it ({err})") from None


def _dtype_problem(arr: np.ndarray, name: str) -> str | None:
    kind = arr.dtype.kind
    if kind == "c":
        return (f"{name} is complex ({arr.dtype}); GP inputs and targets must be real: pass "
                f"{name}.real or np.abs({name}) explicitly")
    if kind in "US":
        return (f"{name} holds strings ({arr.dtype}); convert them to numbers first (e.g. "
                f"np.asarray({name}, dtype=float) if they are numerals)")
    if kind in "mMV":
        return f"{name} has dtype {arr.dtype}; expected real numbers"
    if kind == "O":
        for v in arr.flat:
            if isinstance(v, (complex, np.complexfloating)):
                return f"{name} holds a complex value ({v!r}); GP data must be real"
            if isinstance(v, (str, bytes)):
                return f"{name} holds a string ({v!r}); convert it to a number first"
            if v is None:
                return f"{name} holds None; remove or impute the missing values first"
    return None


def check_X(X, name: str = "X", n_features: int | None = None) -> np.ndarray:
    """Return ``X`` as a finite float64 (N, D) array or raise :class:`InputError`."""
    raw = _as_array(X, name)
    problem = _dtype_problem(raw, name) if raw.dtype.kind != "f" else None
    if problem:
        raise InputError(problem)
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name} must be a numeric array of shape (n_samples, n_features); "
                         f"could not convert it to floats ({err})") from None
    if arr.ndim == 1:
        raise InputError(f"{name} must be 2-D (n_samples, n_features), got a 1-D array of "
                         f"length {arr.shape[0]}; use X.reshape(-1, 1) for a single feature or "
                         "X.reshape(1, -1) for a single sample")
    if arr.ndim != 2:
        raise InputError(f"{name} must be 2-D (n_samples, n_features), got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise InputError(f"{name} has no samples (shape {arr.shape})")
    if arr.shape[1] == 0:
        raise InputError(f"{name} has no features (shape {arr.shape})")
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1))
        kind = "NaN" if np.isnan(arr[bad]).any() else "infinite"
        raise InputError(f"{name} contains {kind} values in {rows.size} row(s) (first at row "
                         f"{rows[0]}); remove or impute them first")
    if n_features is not None and arr.shape[1] != n_features:
        raise InputError(f"{name} has {arr.shape[1]} features, but the model was fitted with "
                         f"{n_features}")
    return arr


def check_same_length(X: np.ndarray, y: np.ndarray) -> None:
    if X.shape[0] != y.shape[0]:
        raise InputError(f"X and y have mismatched lengths: X has {X.shape[0]} samples, y has "
                         f"{y.shape[0]}; they must have one target per row of X")


def check_y_regression(y) -> np.ndarray:
    """Return ``y`` as a finite float64 (N,) or (N, K) array, K >= 1, or raise InputError."""
    raw = _as_array(y, "y")
    problem = _dtype_problem(raw, "y") if raw.dtype.kind != "f" else None
    if problem:
        raise InputError(problem)
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"y must be numeric targets; could not convert to floats ({err})") \
            from None
    if arr.ndim not in (1, 2):
        raise InputError(f"y must have shape (n_samples,) or (n_samples, n_outputs), "
                         f"got {arr.shape}")
    if arr.ndim == 2 and arr.shape[1] == 0:
        raise InputError(f"y has no outputs (shape {arr.shape}); give at least one target "
                         "column, or y of shape (n_samples,)")
    if not np.all(np.isfinite(arr)):
        raise InputError("y contains NaN or infinite values; remove those samples first")
    return arr


def check_y_classification(y) -> np.ndarray:
    """Return the class labels ``y`` (N,) or raise InputError.

    Labels are numbers (finite), booleans or strings, of one type; ``None``, NaN, infinite,
    complex and mixed labels are refused (``np.unique`` would fail or make a class of them).
    """
    arr = _as_array(y, "y")
    if arr.ndim != 1:
        raise InputError(f"y must be a 1-D array of class labels, got shape {arr.shape}")
    kind = arr.dtype.kind
    if kind in "cmMV":
        raise InputError(f"y has dtype {arr.dtype}; class labels must be integers, booleans "
                         "or strings")
    if kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError("y contains NaN or infinite labels; remove those samples first")
    if kind == "O":
        types = set()
        for i, v in enumerate(arr):
            if v is None:
                raise InputError(f"y holds None at index {i}; every sample needs a class label "
                                 "(remove the unlabelled samples first)")
            if isinstance(v, (float, np.floating)) and not math.isfinite(v):
                raise InputError(f"y holds {v} at index {i}; remove the unlabelled samples "
                                 "first")
            if isinstance(v, (complex, np.complexfloating)):
                raise InputError(f"y holds a complex label ({v!r}) at index {i}; class labels "
                                 "must be integers, booleans or strings")
            types.add(str if isinstance(v, (str, np.str_)) else
                      bytes if isinstance(v, bytes) else
                      "number" if isinstance(v, (int, float, np.number, bool, np.bool_))
                      else type(v))
        if len(types) > 1:
            raise InputError("y mixes label types (e.g. numbers and strings); give every class "
                             "label the same type")
        if types and next(iter(types)) not in (str, bytes, "number"):
            raise InputError(f"y holds labels of type {type(arr[0]).__name__}; class labels "
                             "must be integers, booleans or strings")
    return arr


def check_finite_prediction(X: np.ndarray, *outputs: np.ndarray, what: str) -> None:
    """Raise InputError if a prediction is NaN or infinite (the inputs were out of range).

    A kernel evaluated far from the training data can overflow (distances of inputs near 1e300,
    a length scale near 1e-10): the estimator says so instead of returning NaN.
    """
    for out in outputs:
        bad = ~np.isfinite(out)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))
            big = float(np.max(np.abs(X[rows]))) if rows.size else float("nan")
            raise InputError(
                f"the {what} is NaN or infinite at {rows.size} of {X.shape[0]} test point(s) "
                f"(first at row {rows[0]}, largest |x| there {big:.3g}): the kernel overflowed; "
                "scale the inputs, or check the kernel's length scales")


def check_finite_kernel(K: np.ndarray, X: np.ndarray) -> None:
    """Raise InputError if the training kernel matrix ``K`` is NaN or infinite somewhere.

    Its diagonal is checked by the Cholesky factorisation; an overflow between two far-apart
    inputs (distances of inputs near 1e300) shows off the diagonal only.
    """
    if not np.all(np.isfinite(K)):
        raise InputError(
            f"the kernel matrix of X is NaN or infinite (largest |x| {np.max(np.abs(X)):.3g}): "
            "the inputs overflow the kernel; scale X, or check the kernel's hyperparameters")


# ---------------------------------------------------------------------------- saved states

def shapes_of(arrays: Mapping[str, np.ndarray]) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """The :data:`ArrayShapes` of loaded arrays."""
    return {k: (tuple(np.shape(v)), np.asarray(v).dtype) for k, v in arrays.items()}


def _state_error(where: str, what: str) -> InputError:
    return InputError(f"GP state: {where} {what}")


def _number(v: Any, where: str, *, positive: bool = False, nonneg: bool = False,
            lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _state_error(where, f"is {type(v).__name__} {str(v)[:40]}, expected a number")
    x = float(v)
    if not math.isfinite(x):
        raise _state_error(where, f"is {x}, expected a finite number")
    if positive and x <= 0:
        raise _state_error(where, f"is {x:g}, expected a positive number")
    if nonneg and x < 0:
        raise _state_error(where, f"is {x:g}, expected a non-negative number")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        low = "-inf" if lo is None else f"{lo:g}"
        high = "inf" if hi is None else f"{hi:g}"
        raise _state_error(where, f"is {x:g}, outside [{low}, {high}] (the limit)")
    return x


def _integer(v: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _state_error(where, f"is {type(v).__name__} {str(v)[:40]}, expected an integer")
    if not lo <= v <= hi:
        raise _state_error(where, f"is {v}, outside [{lo}, {hi}] (the limit)")
    return v


def _hyperparameter(v: Any, where: str, positive: bool) -> None:
    x = _number(v, where, positive=positive)
    if abs(x) > MAX_HYPERPARAMETER or (x != 0 and abs(x) < 1 / MAX_HYPERPARAMETER):
        raise _state_error(where, f"is {x:g}; a hyperparameter's magnitude must lie within "
                                  f"[{1 / MAX_HYPERPARAMETER:g}, {MAX_HYPERPARAMETER:g}] (or be "
                                  "0): the limit is exceeded")


def _bounds(v: Any, where: str, positive: bool = True) -> None:
    """``"fixed"`` or finite ``[low, high]`` pairs (positive for log-space hyperparameters)."""
    if v == "fixed":
        return
    pairs = v if isinstance(v, list) and v and isinstance(v[0], list) else [v]
    if len(pairs) > _MAX_FEATURES:
        raise _state_error(where, f"holds {len(pairs)} pairs")
    for pair in pairs:
        if not isinstance(pair, list) or len(pair) != 2:
            raise _state_error(where, f"is {str(v)[:60]}; expected 'fixed' or [low, high]")
        lo = _number(pair[0], where, positive=positive)
        hi = _number(pair[1], where, positive=positive)
        if lo > hi:
            raise _state_error(where, f"has low {lo:g} above high {hi:g}")


_POSITIVE_PARAMS = frozenset({"constant_value", "length_scale", "noise_level", "theta2",
                              "min_sq_norm"})


def check_spec(spec: Any, where: str, family: str, depth: int = 0) -> None:
    """A kernel or mean spec (``{"type": ..., "params": {...}}``, see ``Kernel.to_spec``):
    known types, finite hyperparameters of sane magnitude, valid bounds."""
    from terragp.gp.kernels import _KERNEL_TYPES
    from terragp.gp.means import ConstantMean, LogMean, ZeroMean

    known = (_KERNEL_TYPES if family == "kernel"
             else {c.__name__: c for c in (ZeroMean, ConstantMean, LogMean)})
    if depth > _MAX_SPEC_DEPTH:
        raise _state_error(where, f"nests kernels more than {_MAX_SPEC_DEPTH} deep")
    if not isinstance(spec, dict) or set(spec) != {"type", "params"}:
        raise _state_error(where, f"is not a {family} spec {{type, params}}")
    if spec["type"] not in known:
        raise _state_error(where, f"has unknown {family} type {str(spec['type'])[:40]!r}; "
                                  f"known: {', '.join(sorted(known))}")
    params = spec["params"]
    if not isinstance(params, dict):
        raise _state_error(where, f"params is a {type(params).__name__}, expected an object")
    for key, val in params.items():
        w = f"{where}.{key}"
        if isinstance(val, dict):
            if family != "kernel":
                raise _state_error(w, "is an object, expected a number")
            check_spec(val, w, family, depth + 1)
        elif key.endswith("_bounds"):
            _bounds(val, w, positive=family == "kernel")
        elif isinstance(val, list):
            if not val or len(val) > _MAX_FEATURES:
                raise _state_error(w, f"is a list of {len(val)} values")
            for i, x in enumerate(val):
                _hyperparameter(x, f"{w}[{i}]", key in _POSITIVE_PARAMS)
        else:
            _hyperparameter(val, w, key in _POSITIVE_PARAMS)


def _choice(v: Any, where: str, choices: tuple[Any, ...]) -> None:
    if isinstance(v, (dict, list)) or v not in choices:
        raise _state_error(where, f"is {str(v)[:40]!r}; expected one of "
                                  f"{', '.join(map(repr, choices))}")


def _likelihood_name(v: Any, where: str) -> None:
    """``"logistic"``, ``"probit"`` or ``"robust_logistic[:EPS]"`` (EPS in (0, 1))."""
    if isinstance(v, str) and v.startswith("robust_logistic"):
        from terragp.gp.likelihoods import get_likelihood

        try:
            get_likelihood(v)
        except ValueError:
            raise _state_error(where, f"is {v[:40]!r}; expected 'robust_logistic' or "
                                      "'robust_logistic:EPS' with EPS in (0, 1)") from None
        return
    _choice(v, where, ("logistic", "probit", "robust_logistic"))


_CLASSIFIER_PARAMS = {
    "likelihood": lambda v, w: _likelihood_name(v, w),
    "optimizer": lambda v, w: _choice(v, w, (None, "fmin_l_bfgs_b")),
    "n_restarts_optimizer": lambda v, w: _integer(v, w, 0, 1000),
    "max_iter_newton": lambda v, w: _integer(v, w, 1, 100_000),
    "newton_tol": lambda v, w: _number(v, w, positive=True, hi=1.0),
    "solver": lambda v, w: _choice(v, w, ("auto", "cholesky", "cg")),
    "proba_method": lambda v, w: _choice(v, w, ("auto", "quadrature", "probit_approx", "mc",
                                                "qmc", "gauss_hermite")),
    "n_samples": lambda v, w: _integer(v, w, 1, 10**6),
    "warm_start": lambda v, w: _choice(v, w, (True, False)),
    # sparse classifier (issue 12)
    "n_inducing": lambda v, w: None if v is None else _integer(v, w, 1, MAX_INDUCING),
    "inducing": lambda v, w: _choice(v, w, ("kmeans++", "pivoted_cholesky")),
}
_REGRESSOR_PARAMS = {
    "noise_variance": lambda v, w: _number(v, w, nonneg=True, hi=MAX_HYPERPARAMETER),
    "noise_variance_bounds": _bounds,
    "optimizer": lambda v, w: _choice(v, w, (None, "fmin_l_bfgs_b")),
    "n_restarts_optimizer": lambda v, w: _integer(v, w, 0, 1000),
    "normalize_y": lambda v, w: _choice(v, w, (True, False)),
}


def _params(meta: Mapping[str, Any], checks: Mapping[str, Any]) -> None:
    params = meta.get("params", {})
    if not isinstance(params, dict):
        raise _state_error("params", f"is a {type(params).__name__}, expected an object")
    for key, val in params.items():
        if key not in checks:
            raise _state_error(f"params.{str(key)[:40]}", "is not a parameter of the estimator")
        checks[key](val, f"params.{key}")


def _shape(shapes: ArrayShapes, name: str, want: tuple[int | None, ...],
           kinds: str = "f") -> tuple[int, ...]:
    if name not in shapes:
        raise _state_error(f"array {name!r}", "is missing")
    shape, dtype = shapes[name]
    if len(shape) != len(want) or any(w is not None and s != w
                                      for s, w in zip(shape, want, strict=True)):
        pretty = tuple("n" if w is None else w for w in want)
        raise _state_error(f"array {name!r}", f"has shape {list(shape)}, expected {pretty}")
    if dtype.kind not in kinds:
        raise _state_error(f"array {name!r}", f"has dtype {dtype.str}, expected kind {kinds!r}")
    return shape


def _train_inputs(shapes: ArrayShapes, sparse: bool = False) -> tuple[int, int]:
    n, d = _shape(shapes, "X_train", (None, None))
    if sparse:  # issue 12: the sparse classifier holds N x M, not N x N
        z, _ = _shape(shapes, "Z", (None, d))
        if not 1 <= n <= MAX_SPARSE_TRAIN or not 1 <= z <= min(n, MAX_INDUCING) \
                or n * z > MAX_SPARSE_TRAIN * 500:
            raise _state_error("array 'X_train'", f"holds {n} training points and 'Z' {z} "
                                                  f"inducing inputs; a sparse GP state holds "
                                                  f"1 <= M <= N <= {MAX_SPARSE_TRAIN}, "
                                                  f"N M <= {MAX_SPARSE_TRAIN * 500}")
        return n, d
    if not 1 <= n <= MAX_GP_TRAIN:
        raise _state_error("array 'X_train'", f"holds {n} training points; a GP state holds "
                                              f"1 to {MAX_GP_TRAIN} (the limit; its kernel "
                                              f"matrix would need {8 * n * n / 1e9:.3g} GB)")
    if not 1 <= d <= _MAX_FEATURES:
        raise _state_error("array 'X_train'", f"has {d} features, expected 1 to "
                                              f"{_MAX_FEATURES}")
    return n, d


def _only(shapes: ArrayShapes, names: set[str]) -> None:
    extra = sorted(set(shapes) - names)
    if extra:
        raise _state_error("arrays", f"include unexpected {extra[:5]}")


def _version(meta: Any, kind: str) -> None:
    from terragp.gp._estimator import check_state

    if not isinstance(meta, dict):
        raise _state_error("meta", f"is a {type(meta).__name__}, expected an object")
    check_state(meta, kind)


def check_classifier_state(shapes: ArrayShapes, meta: Any) -> None:
    """Check a :meth:`GPClassifier.to_state` (its arrays' shapes and its meta) before use.

    Raises
    ------
    InputError
        (a ValueError) saying which entry is wrong.
    """
    _version(meta, "GPClassifier")
    for key in ("kernel", "mean"):
        if key not in meta:
            raise _state_error(key, "is missing")
        check_spec(meta[key], key, key)
    _params(meta, _CLASSIFIER_PARAMS)
    if "proba_seed" in meta:
        _integer(meta["proba_seed"], "proba_seed", 0, 2**63 - 1)
    if "n_newton" in meta:
        _integer(meta["n_newton"], "n_newton", 0, 10**7)
    if "converged" in meta:
        _choice(meta["converged"], "converged", (True, False))
    sparse = isinstance(meta.get("params"), dict) and meta["params"].get("n_inducing") is not None
    n, _ = _train_inputs(shapes, sparse=sparse)
    (c,) = _shape(shapes, "classes", (None,), kinds="biuUS")
    if c < 2:
        raise _state_error("array 'classes'", f"holds {c} class(es); at least 2 are needed")
    if c == 2:
        _shape(shapes, "y_pm", (n,))
        a_shape: tuple[int, ...] = (n,)
        names = {"X_train", "a", "f_hat", "classes", "y_pm"}
    else:
        _shape(shapes, "Y", (n, c))
        a_shape = (n, c)
        names = {"X_train", "a", "f_hat", "classes", "Y"}
    if sparse:
        names.add("Z")
    _shape(shapes, "a", a_shape)
    if "f_hat" in shapes:
        _shape(shapes, "f_hat", a_shape)
    _only(shapes, names)


def check_regressor_state(shapes: ArrayShapes, meta: Any) -> None:
    """Check a :meth:`GPRegressor.to_state` (its arrays' shapes and its meta) before use.

    Raises
    ------
    InputError
        (a ValueError) saying which entry is wrong.
    """
    _version(meta, "GPRegressor")
    _params(meta, _REGRESSOR_PARAMS)
    outs = meta.get("outputs")
    if not isinstance(outs, list) or not 1 <= len(outs) <= 1000:
        raise _state_error("outputs", "must be a list of 1 to 1000 outputs")
    y_2d = meta.get("y_2d", False)
    _choice(y_2d, "y_2d", (True, False))
    if not y_2d and len(outs) != 1:
        raise _state_error("outputs", f"has {len(outs)} entries for a 1-D y")
    for j, out in enumerate(outs):
        w = f"outputs[{j}]"
        if not isinstance(out, dict):
            raise _state_error(w, f"is a {type(out).__name__}, expected an object")
        for key in ("kernel", "mean", "noise_variance", "y_shift", "y_scale"):
            if key not in out:
                raise _state_error(f"{w}.{key}", "is missing")
        check_spec(out["kernel"], f"{w}.kernel", "kernel")
        check_spec(out["mean"], f"{w}.mean", "mean")
        _number(out["noise_variance"], f"{w}.noise_variance", nonneg=True,
                hi=MAX_HYPERPARAMETER)
        _number(out["y_shift"], f"{w}.y_shift", lo=-MAX_HYPERPARAMETER, hi=MAX_HYPERPARAMETER)
        _number(out["y_scale"], f"{w}.y_scale", positive=True, hi=MAX_HYPERPARAMETER)
    n, _ = _train_inputs(shapes)
    _shape(shapes, "y_train", (n, len(outs)) if y_2d else (n,))
    for j in range(len(outs)):
        _shape(shapes, f"alpha_{j}", (n,))
    _only(shapes, {"X_train", "y_train"} | {f"alpha_{j}" for j in range(len(outs))})
