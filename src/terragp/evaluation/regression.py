"""Prediction-quality metrics of seed 001, Sec. 5.1: MSE, SMSE, MSDE, classification accuracy.

* MSE and SMSE (the MSE divided by the variance of the test targets, so it does not depend on
  their scale; RW2006 Sec. 2.5).
* MSDE, the mean segment distance error: the true and predicted trajectories are cut into
  segments of a fixed number of positions, each pair is moved to a common start position and
  heading, and the distance between the segments' end points is averaged. Errors early in a drive
  therefore do not dominate every later position (seed 001, Sec. 5.1; segment size 10).
* Classification accuracy overall and per class, and the share of steps at which the model of the
  true terrain was applied (seed 001, Table 2).
* For probabilistic classifiers: the expected calibration error of the top label (Guo et al.
  2017, "On calibration of modern neural networks", ICML, eq. 3) and the log loss.
* :func:`mean_sd` of a metric over repeated splits or seeds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from terragp.errors import InputError

__all__ = [
    "accuracy_per_class",
    "applied_model_accuracy",
    "balanced_accuracy",
    "confusion_matrix",
    "expected_calibration_error",
    "log_loss",
    "mean_sd",
    "msde",
    "mse",
    "segment_end_errors",
    "smse",
]


def _pair(y_true, y_pred, name: str) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(y_true, dtype=float)
    b = np.asarray(y_pred, dtype=float)
    if a.shape != b.shape or a.size == 0:
        raise InputError(f"{name}: y_true and y_pred must have the same non-empty shape, got "
                         f"{a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError(f"{name}: inputs contain NaN or inf")
    return a, b


def mse(y_true, y_pred) -> float:
    """Mean squared error."""
    a, b = _pair(y_true, y_pred, "mse")
    return float(np.mean((a - b) ** 2))


def smse(y_true, y_pred) -> float:
    """Standardised MSE: the MSE over the variance of ``y_true`` (RW2006, Sec. 2.5)."""
    a, b = _pair(y_true, y_pred, "smse")
    var = float(np.var(a))
    if var <= 0:
        raise InputError("smse: the test targets have zero variance; the SMSE is undefined")
    return float(np.mean((a - b) ** 2) / var)


def _relative(seg: np.ndarray) -> np.ndarray:
    """Express positions of a segment in the frame of its first pose (x, y, theta)."""
    x0, y0, th0 = seg[0]
    c, s = np.cos(th0), np.sin(th0)
    d = seg[:, :2] - [x0, y0]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def segment_end_errors(true_xyt: np.ndarray, pred_xyt: np.ndarray, segment: int = 10) -> np.ndarray:
    """End-point distance of every segment pair after aligning their start poses.

    Parameters
    ----------
    true_xyt, pred_xyt : ndarray of shape (K, 3)
        Positions and headings ``x, y, theta`` at the same stamps.
    segment : int
        Positions per segment; consecutive segments share no position, a shorter tail is dropped.
    """
    a, b = _pair(true_xyt, pred_xyt, "msde")
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"msde needs (K, 3) arrays of x, y, theta, got {a.shape}")
    segment = int(segment)
    if segment < 2:
        raise InputError(f"segment size must be at least 2 positions, got {segment}")
    n = a.shape[0] // segment
    if n == 0:
        raise InputError(f"a trajectory of {a.shape[0]} positions has no segment of {segment}")
    out = np.empty(n)
    for i in range(n):
        sl = slice(i * segment, (i + 1) * segment)
        # seed 001 Sec. 5.1: normalise both segments to the same start position and heading
        ra, rb = _relative(a[sl]), _relative(b[sl])
        out[i] = np.hypot(*(ra[-1] - rb[-1]))
    return out


def msde(true_xyt: np.ndarray, pred_xyt: np.ndarray, segment: int = 10) -> float:
    """Mean segment distance error (m) with ``segment`` positions per segment (seed 001: 10)."""
    return float(np.mean(segment_end_errors(true_xyt, pred_xyt, segment)))


def accuracy_per_class(y_true: np.ndarray | Sequence, y_pred: np.ndarray | Sequence,
                       classes: Sequence[str] | None = None) -> tuple[float, dict[str, float]]:
    """Overall accuracy and the accuracy of every true class, ``p(y = c | x in c)``."""
    t = np.asarray(y_true).astype(str)
    p = np.asarray(y_pred).astype(str)
    if t.shape != p.shape:
        raise InputError(f"labels differ in length: {t.shape} vs {p.shape}")
    if t.size == 0:
        return float("nan"), {}
    cls = list(classes) if classes is not None else sorted(set(t))
    per = {}
    for c in cls:
        m = t == c
        per[str(c)] = float(np.mean(p[m] == c)) if np.any(m) else float("nan")
    return float(np.mean(t == p)), per


def applied_model_accuracy(true_terrain: np.ndarray | Sequence,
                           applied: np.ndarray | Sequence) -> float:
    """Share of steps at which the true terrain's model was applied (seed 001, Table 2)."""
    t = np.asarray(true_terrain).astype(str)
    a = np.asarray(applied).astype(str)
    if t.shape != a.shape or t.size == 0:
        raise InputError(
            f"need equally long non-empty label sequences, got {t.shape} and {a.shape}")
    return float(np.mean(t == a))


def confusion_matrix(y_true: np.ndarray | Sequence, y_pred: np.ndarray | Sequence,
                     classes: Sequence[str]) -> np.ndarray:
    """Counts ``M[i, j]``: true ``classes[i]`` predicted as ``classes[j]``."""
    cls = [str(c) for c in classes]
    t = np.asarray(y_true).astype(str)
    p = np.asarray(y_pred).astype(str)
    unknown = (set(t) | set(p)) - set(cls)
    if unknown:
        raise InputError(f"labels {sorted(unknown)} are not among the classes {cls}")
    idx = {c: i for i, c in enumerate(cls)}
    M = np.zeros((len(cls), len(cls)), dtype=int)
    for a, b in zip(t, p, strict=True):
        M[idx[a], idx[b]] += 1
    return M


def balanced_accuracy(y_true: np.ndarray | Sequence, y_pred: np.ndarray | Sequence,
                      classes: Sequence[str] | None = None) -> float:
    """Mean of the per-class recalls over the classes present in ``y_true``."""
    _, per = accuracy_per_class(y_true, y_pred, classes)
    vals = [v for v in per.values() if np.isfinite(v)]
    if not vals:
        raise InputError("balanced_accuracy: no labels given")
    return float(np.mean(vals))


def _proba_labels(y_true: np.ndarray | Sequence, proba: np.ndarray,
                  classes: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Class indices of ``y_true`` in ``classes`` and the probabilities (N, C), checked."""
    cls = [str(c) for c in classes]
    t = np.asarray(y_true).astype(str)
    P = np.asarray(proba, dtype=float)
    if P.ndim != 2 or P.shape != (t.size, len(cls)):
        raise InputError(f"probabilities must be (N, C) = ({t.size}, {len(cls)}), got {P.shape}")
    if t.size == 0:
        raise InputError("no labels given")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise InputError("probabilities must be finite and non-negative")
    unknown = set(t) - set(cls)
    if unknown:
        raise InputError(f"labels {sorted(unknown)} are not among the classes {cls}")
    idx = {c: i for i, c in enumerate(cls)}
    s = P.sum(axis=1, keepdims=True)
    if np.any(s <= 0):
        raise InputError("every row of probabilities needs a positive sum")
    return np.array([idx[c] for c in t]), P / s


def expected_calibration_error(y_true: np.ndarray | Sequence, proba: np.ndarray,
                               classes: Sequence[str], n_bins: int = 10) -> float:
    """Expected calibration error of the top label with ``n_bins`` equal-width bins.

    ``ECE = sum_b |B_b| / N * |acc(B_b) - conf(B_b)|`` where ``B_b`` holds the samples whose
    highest probability falls in bin ``b`` (Guo et al. 2017, eq. 3). 0 for a calibrated
    classifier; an under-confident one has ``acc > conf`` in most bins.

    Parameters
    ----------
    y_true : sequence of str, (N,)
    proba : ndarray of shape (N, C)
        Class probabilities in the order of ``classes`` (rows are renormalised).
    classes : sequence of str
    n_bins : int
    """
    y, P = _proba_labels(y_true, proba, classes)
    if int(n_bins) < 1:
        raise InputError(f"n_bins must be at least 1, got {n_bins}")
    conf = P.max(axis=1)
    correct = (np.argmax(P, axis=1) == y).astype(float)
    # bin b holds conf in ((b - 1) / n, b / n]; conf = 0 cannot occur for a normalised row
    b = np.clip(np.ceil(conf * n_bins).astype(int) - 1, 0, n_bins - 1)
    ece = 0.0
    for k in range(int(n_bins)):
        m = b == k
        if np.any(m):
            ece += m.mean() * abs(correct[m].mean() - conf[m].mean())
    return float(ece)


def log_loss(y_true: np.ndarray | Sequence, proba: np.ndarray, classes: Sequence[str],
             eps: float = 1e-15) -> float:
    """Mean negative log probability of the true class, ``-1/N sum_n log p(y_n | x_n)``, with
    probabilities clipped to ``[eps, 1]`` (as scikit-learn's ``log_loss``)."""
    y, P = _proba_labels(y_true, proba, classes)
    return float(-np.mean(np.log(np.clip(P[np.arange(y.size), y], eps, 1.0))))


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (``ddof = 1``; 0 for a single value) of the finite
    values of a metric over repeats; ``(nan, nan)`` when none is finite."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0
