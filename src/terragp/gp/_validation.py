"""Boundary checks for the GP estimators: clear messages, never a deep numpy traceback."""

from __future__ import annotations

import numpy as np

from terragp.errors import InputError

__all__ = ["check_X", "check_y_regression", "check_same_length"]


def check_X(X, name: str = "X", n_features: int | None = None) -> np.ndarray:
    """Return ``X`` as a finite float64 (N, D) array or raise :class:`InputError`."""
    try:
        arr = np.asarray(X, dtype=np.float64)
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
    try:
        arr = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"y must be numeric targets; could not convert to floats ({err})") \
            from None
    if arr.ndim not in (1, 2):
        raise InputError(f"y must have shape (n_samples,) or (n_samples, n_outputs), "
                         f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("y contains NaN or infinite values; remove those samples first")
    return arr
