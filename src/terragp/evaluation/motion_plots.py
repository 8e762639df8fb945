"""Figures of the terrain-aware motion experiments (Brunner et al., Figs. 3-9) and of a bag's
prediction.

matplotlib (Agg) is imported lazily; every PNG is written whole or not at all
(:func:`terragp._outdir.atomic_write`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terragp._outdir import atomic_write

if TYPE_CHECKING:
    from terragp.motion.prediction import MotionPrediction

__all__ = [
    "plot_classification",
    "plot_confusions",
    "plot_predicted_path",
    "plot_prediction",
    "plot_reliability",
    "plot_trajectories",
    "plot_trajectory_ellipses",
    "plot_velocities",
]

#: One colour per terrain and per model, never shared within a figure: terrains keep their
#: own colours (grass green, field red, asphalt grey), models get the others.
_COLORS = {"field": "tab:red", "grass": "tab:green", "asphalt": "tab:gray",
           "dynamic_gp": "tab:blue", "dynamic_svm_knn": "tab:orange", "averaged": "tab:purple",
           "kinematic": "tab:brown"}
_SPARE_COLORS = ("tab:pink", "tab:olive", "tab:cyan", "tab:brown", "gold", "navy")
#: The predicted path of a bag's prediction (not a terrain colour: the dots on it are).
_PREDICTION_COLOR = "tab:blue"
_ELLIPSE_COLOR = "tab:purple"


def _colour(name: str, i: int) -> str:
    """The colour of ``name``: its own, else the ``i``-th spare colour."""
    return _COLORS.get(name, _SPARE_COLORS[i % len(_SPARE_COLORS)])


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ellipse_xy(mean: np.ndarray, cov: np.ndarray, n_std: float = 2.0, n: int = 40) -> np.ndarray:
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.maximum(vals, 0.0)
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (vecs @ (n_std * np.sqrt(vals)[:, None] * circle)).T + mean


def _draw_ellipses(ax, mean: np.ndarray, cov: np.ndarray, every: int, label: str) -> None:
    """2-sigma position ellipses of every ``every``-th pose (purple), with one legend entry."""
    for k in range(0, mean.shape[0], every):
        e = _ellipse_xy(mean[k, :2], np.asarray(cov[k])[:2, :2])
        ax.plot(e[:, 0], e[:, 1], "-", color=_ELLIPSE_COLOR, lw=0.6, alpha=0.7)
    ax.plot([], [], "-", color=_ELLIPSE_COLOR, lw=0.6, label=label)


def _save_png(fig, path: str | Path, dpi: int) -> Path:
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return Path(path)


def _save_plan_view(fig, ax, path: str | Path, title: str, legend_size: int = 8) -> Path:
    """Finish an x-y plan view (equal axes, labels, legend) and write it as PNG."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title)
    ax.legend(loc="best", fontsize=legend_size)
    fig.tight_layout()
    return _save_png(fig, path, 110)


def plot_trajectory_ellipses(path: str | Path, true_xy: np.ndarray, mean: np.ndarray,
                             cov: np.ndarray, every: int = 5, title: str = "") -> Path:
    """Fig. 3: true (black) and predicted (blue) trajectory with 2-sigma UKF error ellipses
    (purple)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(true_xy[:, 0], true_xy[:, 1], "k-", label="true")
    ax.plot(mean[:, 0], mean[:, 1], "-", color=_PREDICTION_COLOR, label="predicted (UKF mean)")
    _draw_ellipses(ax, mean, cov, every, "2-sigma error ellipses")
    out = _save_plan_view(fig, ax, path, title)
    plt.close(fig)
    return out


def plot_predicted_path(path: str | Path, mean: np.ndarray, cov: np.ndarray,
                        applied: np.ndarray, odom_xy: np.ndarray | None = None,
                        title: str = "", max_ellipses: int = 30) -> Path:
    """A prediction from a bag: the UKF mean path with 2-sigma position ellipses, the terrain
    model applied at each step, and the bag's odometry path when there is one.

    Parameters
    ----------
    path : str or Path
        PNG to write.
    mean : ndarray of shape (K, >= 2)
        Predicted ``x, y, ...`` at each command stamp.
    cov : ndarray of shape (K, >= 2, >= 2)
        Their covariances (the top-left 2 x 2 block is the position).
    applied : ndarray of shape (K - 1,) of str
        Terrain model of the step that ends at row ``k + 1``.
    odom_xy : ndarray of shape (K, 2), optional
        Measured path (rows of NaN where unknown).
    title : str
    max_ellipses : int
        At most about this many ellipses, evenly spaced.

    Returns
    -------
    Path
    """
    plt = _plt()
    mean = np.asarray(mean, dtype=float)
    applied = np.asarray(applied).astype(str)
    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    if odom_xy is not None and np.size(odom_xy):
        ax.plot(odom_xy[:, 0], odom_xy[:, 1], "k-", lw=1.6, label="odometry (bag)")
    ax.plot(mean[:, 0], mean[:, 1], "-", color=_PREDICTION_COLOR, lw=1.2,
            label="predicted (UKF mean)")
    for i, name in enumerate(sorted(set(applied.tolist()))):
        m = np.flatnonzero(applied == name) + 1  # row k + 1 ends the step k
        ax.plot(mean[m, 0], mean[m, 1], ".", ms=4, color=_colour(name, i),
                label=f"applied model: {name}", zorder=3)
    every = max(1, mean.shape[0] // max(1, int(max_ellipses)))
    _draw_ellipses(ax, mean, cov, every, "2-sigma position ellipses")
    out = _save_plan_view(fig, ax, path, title, legend_size=7)
    plt.close(fig)
    return out


def plot_prediction(path: str | Path, prediction: MotionPrediction) -> Path:
    """:func:`plot_predicted_path` of a bag's prediction
    (:func:`terragp.motion.prediction.predict_motion_from_bag` takes it as ``draw``)."""
    p = prediction
    return plot_predicted_path(path, p.mean, p.cov, p.applied,
                               None if p.odom_xyt is None else p.odom_xyt[:, :2],
                               f"open-loop prediction from the commands ({', '.join(p.terrains)})")


def plot_trajectories(path: str | Path, true_xy: np.ndarray, preds: dict[str, np.ndarray],
                      title: str = "") -> Path:
    """Fig. 5 / 8: the trajectories of all models against the truth."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(true_xy[:, 0], true_xy[:, 1], "k-", lw=2.0, label="true")
    for i, (name, xy) in enumerate(preds.items()):
        ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.0, label=name, color=_colour(name, i))
    out = _save_plan_view(fig, ax, path, title)
    plt.close(fig)
    return out


def plot_velocities(path: str | Path, true_vw: np.ndarray,
                    preds: dict[str, tuple[np.ndarray, np.ndarray]],
                    title: str = "", t_s: np.ndarray | None = None) -> Path:
    """Fig. 4 / 7: translational and rotational velocity estimates with 2-sigma error bars.

    ``preds`` maps a model name to ``(mean (K, 2), var (K, 2))``; ``t_s`` (K,) is the time of
    each step in s (the x axis; the step index where not given).
    """
    plt = _plt()
    n = len(preds)
    fig, axes = plt.subplots(2, n, figsize=(4 * n, 5), squeeze=False, sharex=True)
    k = np.arange(true_vw.shape[0]) if t_s is None else np.asarray(t_s, dtype=float)
    for j, (name, (m, v)) in enumerate(preds.items()):
        for i, lab in enumerate(["v (m/s)", "omega (rad/s)"]):
            ax = axes[i, j]
            ax.plot(k, true_vw[:, i], "k.", ms=3, label="true")
            ax.errorbar(k, m[:, i], yerr=2 * np.sqrt(np.maximum(v[:, i], 0)), fmt="-",
                        color=_colour(name, j), lw=0.8, elinewidth=0.5, ecolor="tab:gray",
                        label=f"{name} (2-sigma bars)")
            ax.set_ylabel(lab)
            if i == 0:
                ax.set_title(name)
            ax.legend(fontsize=7, loc="best")
        axes[1, j].set_xlabel("time on the test drive (s)" if t_s is not None else "step")
    fig.suptitle(title)
    fig.tight_layout()
    _save_png(fig, path, 100)
    plt.close(fig)
    return Path(path)


def plot_classification(path: str | Path, classes: list[str],
                        runs: dict[str, dict[str, np.ndarray]], true_t_s: np.ndarray,
                        true_terrain: np.ndarray, title: str = "") -> Path:
    """Fig. 6 / 9: classifications and applied models over time, per approach.

    ``runs`` maps an approach name to ``{"class_t_s", "class_filtered", "class_raw",
    "step_t_s", "applied"}``.
    """
    plt = _plt()
    idx = {c: i for i, c in enumerate(classes)}
    fig, axes = plt.subplots(2 * len(runs), 1, figsize=(8, 2.2 * 2 * len(runs)), sharex=True)
    axes = np.atleast_1d(axes)
    tt = np.array([idx.get(str(c), -1) for c in true_terrain])
    for r, (name, d) in enumerate(runs.items()):
        ax = axes[2 * r]
        ax.step(true_t_s, tt, "k-", where="post", lw=1.0, label="true terrain")
        ax.plot(d["class_t_s"], [idx[c] for c in d["class_raw"]], "x", color="tab:orange", ms=5,
                label="classifier")
        ax.plot(d["class_t_s"], [idx[c] for c in d["class_filtered"]], "o", mfc="none",
                color="tab:blue", ms=6, label="after Bayes filter")
        ax.set_yticks(range(len(classes)), classes)
        ax.set_title(f"{name}: classifications")
        ax.legend(fontsize=7, loc="best")
        ax = axes[2 * r + 1]
        ax.step(true_t_s, tt, "k-", where="post", lw=1.0, label="true terrain")
        # -1: the belief-weighted mixture of the terrain models, before the first classification
        app = [idx.get(str(c), -1) for c in d["applied"]]
        ax.plot(d["step_t_s"], app, "s", color="tab:green", ms=3, label="applied model")
        extra = ["mixture"] if -1 in app else []
        ax.set_yticks(range(-len(extra), len(classes)), extra + list(classes))
        ax.set_title(f"{name}: applied models")
        ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    _save_png(fig, path, 100)
    plt.close(fig)
    return Path(path)


def plot_confusions(path: str | Path, classes: list[str], mats: dict[str, np.ndarray],
                    title: str = "") -> Path:
    """Row-normalised confusion matrices side by side."""
    plt = _plt()
    n = len(mats)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
    for ax, (name, M) in zip(axes[0], mats.items(), strict=True):
        M = np.asarray(M, dtype=float)
        R = M / np.maximum(M.sum(axis=1, keepdims=True), 1)
        ax.imshow(R, vmin=0, vmax=1, cmap="Blues")
        for i in range(R.shape[0]):
            for j in range(R.shape[1]):
                ax.text(j, i, f"{R[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if R[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(classes)), classes, fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("predicted")
    axes[0, 0].set_ylabel("true")
    fig.suptitle(title)
    fig.tight_layout()
    _save_png(fig, path, 100)
    plt.close(fig)
    return Path(path)


def plot_reliability(path: str | Path, curves: dict[str, tuple[np.ndarray, np.ndarray]],
                     n_bins: int = 10, title: str = "") -> Path:
    """Reliability diagram: accuracy against the confidence of the top label, per method.

    ``curves`` maps a method name to ``(confidence (N,), correct (N,) of 0/1)``. Samples are
    binned into ``n_bins`` equal-width confidence bins (as the expected calibration error of
    :func:`terragp.evaluation.regression.expected_calibration_error`); each bin's accuracy is
    drawn at its mean confidence, the diagonal is a calibrated classifier (below it:
    over-confident, above it: under-confident). The lower panel counts the samples per bin.
    """
    plt = _plt()
    fig, (ax, axn) = plt.subplots(2, 1, figsize=(5.2, 6.0), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="calibrated")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    width = 1.0 / n_bins / (len(curves) + 1)
    for i, (name, (conf, correct)) in enumerate(curves.items()):
        conf = np.asarray(conf, dtype=float)
        correct = np.asarray(correct, dtype=float)
        b = np.clip(np.ceil(conf * n_bins).astype(int) - 1, 0, n_bins - 1)
        cnt = np.bincount(b, minlength=n_bins)
        has = cnt > 0
        mc = np.bincount(b, conf, n_bins)[has] / cnt[has]
        acc = np.bincount(b, correct, n_bins)[has] / cnt[has]
        col = _SPARE_COLORS[i % len(_SPARE_COLORS)]
        ax.plot(mc, acc, "o-", color=col, ms=4, label=name)
        axn.bar(edges[:-1] + (i + 0.5) * width, cnt, width=width, color=col, align="edge")
    ax.set(xlim=(0, 1), ylim=(0, 1), ylabel="accuracy in the bin")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    axn.set(xlabel="confidence of the top label", ylabel="windows")
    fig.tight_layout()
    _save_png(fig, path, 100)
    plt.close(fig)
    return Path(path)
