"""Figures of seed 000 (Fig. 9a ROC, 9b PR, 9c MR vs rejection, 10 entropy) and the map.

matplotlib is imported lazily with the Agg backend, so importing terragp never needs a display.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from terragp.logs import DemonstrationLog
    from terragp.terrain.maps import TraversabilityMap

__all__ = ["LABELS", "map_reliability_figure", "maps_per_method_figure",
           "traversability_figures",
           "traversability_map_figure"]

LABELS = {"gpc_height": "GP Height", "svm_height": "SVM Height", "gpc_gestalt": "GP GESTALT",
          "svm_gestalt": "SVM GESTALT", "heuristic_gestalt": "Heuristic GESTALT",
          "gpc_height_robust": "GP Height robust", "gpc_gestalt_robust": "GP GESTALT robust"}
_COLORS = {"gpc_height": "tab:blue", "svm_height": "tab:orange", "gpc_gestalt": "tab:green",
           "svm_gestalt": "tab:red", "heuristic_gestalt": "tab:purple",
           "gpc_height_robust": "tab:cyan", "gpc_gestalt_robust": "tab:olive"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def traversability_figures(per_method: dict, out_dir: str | Path) -> dict:
    """Write Fig. 9a/9b/9c/10 from pooled test predictions ``per_method[m]["y"], ["p"]``.

    Returns the file names by figure key.
    """
    from terragp.evaluation.classification import (
        misclassification_vs_rejection,
        pr_points,
        roc_points,
    )
    from terragp.terrain.uncertainty import normalized_entropy

    plt = _plt()
    out = Path(out_dir)
    files = {}
    fig, ax = plt.subplots(figsize=(5, 4.5))
    for m, r in per_method.items():
        fpr, tpr = roc_points(r["y"], r["p"])
        ax.plot(fpr, tpr, label=LABELS.get(m, m), color=_COLORS.get(m))
    ax.plot([0, 1], [0, 1], ":", color="grey", lw=0.8)
    ax.set(xlabel="false-positive rate", ylabel="true-positive rate",
           title="(a) ROC (positive = untraversable)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9a_roc.png", dpi=110)
    plt.close(fig)
    files["fig9a"] = "fig9a_roc.png"

    fig, ax = plt.subplots(figsize=(5, 4.5))
    for m, r in per_method.items():
        rec, prec = pr_points(r["y"], r["p"])
        ax.plot(rec, prec, label=LABELS.get(m, m), color=_COLORS.get(m))
    ax.set(xlabel="recall", ylabel="precision", title="(b) precision-recall", ylim=(0, 1.02))
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9b_pr.png", dpi=110)
    plt.close(fig)
    files["fig9b"] = "fig9b_pr.png"

    fig, ax = plt.subplots(figsize=(5, 4.5))
    for m, r in per_method.items():
        c = misclassification_vs_rejection(r["y"], r["p"])
        ax.plot(100 * c.fraction_classified, 100 * c.misclassification_rate, ".-", ms=3,
                label=LABELS.get(m, m), color=_COLORS.get(m))
    ax.invert_xaxis()
    ax.set(xlabel="data classified (%)  [eps from 0 to 0.5 around p = 0.5]",
           ylabel="misclassification rate (%)",
           title="(c) MR when uncertain predictions are rejected")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9c_rejection.png", dpi=110)
    plt.close(fig)
    files["fig9c"] = "fig9c_rejection.png"

    methods = list(per_method)
    fig, axes = plt.subplots(2, len(methods), figsize=(2.6 * len(methods), 4.8), sharex=True,
                             squeeze=False)
    bins = np.linspace(0, 1, 21)
    for j, m in enumerate(methods):
        r = per_method[m]
        h = normalized_entropy(r["p"])
        ok = (r["p"] > 0.5).astype(int) == r["y"]
        for i, (sel, name) in enumerate(((ok, "correct"), (~ok, "misclassified"))):
            ax = axes[i, j]
            if sel.any():
                ax.hist(h[sel], bins=bins, color=_COLORS.get(m), alpha=0.8,
                        weights=np.full(sel.sum(), 100.0 / sel.sum()))
                med = float(np.median(h[sel]))
                ax.axvline(med, color="k", lw=2, zorder=2)
                # the label on the side away from the median line, on a white box
                x_txt, ha = (0.03, "left") if med > 0.5 else (0.97, "right")
                ax.text(x_txt, 0.95, f"median {med:.2f}\nn = {int(sel.sum())}", ha=ha,
                        va="top", transform=ax.transAxes, fontsize=7, zorder=3,
                        bbox={"facecolor": "white", "alpha": 0.9, "edgecolor": "none",
                              "pad": 1.5})
            if j == 0:
                ax.set_ylabel(f"{name} (%)")
            if i == 0:
                ax.set_title(LABELS.get(m, m), fontsize=9)
            if i == 1:
                ax.set_xlabel("normalized entropy")
    fig.suptitle("Fig. 10: normalized entropy of correct (top) and misclassified (bottom) "
                 "test predictions", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fig10_entropy.png", dpi=110)
    plt.close(fig)
    files["fig10"] = "fig10_entropy.png"
    return files


def _heading_rule(tmap: TraversabilityMap) -> str:
    """The caption's words for the heading(s) a map's cells were assessed at."""
    hd = np.degrees(tmap.headings)
    if hd.size > 1:
        return (f"the worst of {hd.size} headings per cell (every {360 / hd.size:.0f} deg from "
                f"{hd[0]:.0f} deg of odom's +x): p is the largest over the headings with a "
                "complete patch, and the ground truth is untraversable if the robot cannot stand "
                "there at any of them")
    return (f"one heading per cell, {hd[0]:.0f} deg from +x of odom (the robot is assumed to "
            "face that way)")


def _colorbar(fig, ax, im, label: str, ticks=None, ticklabels=None):
    """A colour bar exactly as tall as its image axes."""
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    cax = make_axes_locatable(ax).append_axes("right", size="4.5%", pad=0.08)
    cb = fig.colorbar(im, cax=cax)
    if label:
        cb.set_label(label, fontsize=8)
    if ticks is not None:
        cb.set_ticks(ticks)
        cb.set_ticklabels(ticklabels)
    cb.ax.tick_params(labelsize=7)
    return cb


def traversability_map_figure(tmap: TraversabilityMap, log: DemonstrationLog,
                              out_png: str | Path, title: str = "",
                              ground_truth: np.ndarray | None = None) -> Path:
    """Map of p(untraversable), the simulator's ground truth beside it when given, and the
    normalized entropy, with the driven path as the odometry estimated it and the button presses.

    Every axis is in metres of ``odom``; colour bars are as tall as the maps; the legend and the
    caption (cell size, heading rule, what blank cells mean) sit below the panels. The
    ``figure`` that ``terragp traversability map`` passes to
    :func:`terragp.terrain.from_bag.map_traversability_from_bag`; returns ``out_png``.
    """
    from matplotlib.colors import ListedColormap

    from terragp.terrain.gravity import interpolate_poses

    plt = _plt()
    n = 3 if ground_truth is not None else 2
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 4.7), squeeze=False)
    axes = axes[0]
    res = float(tmap.x_m[1] - tmap.x_m[0]) if tmap.x_m.size > 1 else float("nan")
    ext = (tmap.x_m[0] - 0.5 * res, tmap.x_m[-1] + 0.5 * res,
           tmap.y_m[0] - 0.5 * res, tmap.y_m[-1] + 0.5 * res) if np.isfinite(res) else (
        tmap.x_m[0], tmap.x_m[-1], tmap.y_m[0], tmap.y_m[-1])
    pos = np.asarray(log.odometry.position)
    presses = np.asarray(log.button_stamps_ns)
    pp = interpolate_poses(log.odometry, presses)[0] if presses.size else np.zeros((0, 3))
    seen = np.isfinite(tmap.probability)
    panels: list[tuple] = [(tmap.probability, "p(untraversable) of the map", "RdYlGn_r",
               "p(untraversable)", None, None)]
    if ground_truth is not None:
        panels.append((np.where(seen, ground_truth.astype(float), np.nan),
                       "simulator ground truth (in odom)",
                       ListedColormap(["#1a9850", "#d73027"]), "",
                       [0.25, 0.75], ["traversable", "untraversable"]))
    panels.append((tmap.entropy, "normalized entropy of the map", "magma",
                   "normalized entropy (0 = sure, 1 = p 0.5)", None, None))
    for ax, (img, name, cmap, cb_label, ticks, ticklabels) in zip(axes, panels, strict=True):
        im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, vmin=0, vmax=1,
                       interpolation="nearest")
        ax.plot(pos[:, 0], pos[:, 1], "-", color="deepskyblue", lw=0.8,
                label="driven path (odometry estimate)")
        if pp.size:
            ax.plot(pp[:, 0], pp[:, 1], "x", color="k", ms=7, mew=2,
                    label="operator's button press")
        ax.set_title(name, fontsize=10)
        ax.set(xlabel="x in odom (m)", ylabel="y in odom (m)")
        ax.set_aspect("equal")
        _colorbar(fig, ax, im, cb_label, ticks, ticklabels)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(f"traversability map: {title}" if title else "traversability map", fontsize=11)
    caption = (f"Cells of {res:.2f} m, in the odometry frame (odom). Heading: "
               f"{_heading_rule(tmap)}. Blank: the cell's patch was not seen densely enough."
               + (" Ground truth: the simulator's, brought into odom through the estimated "
                  "trajectory." if ground_truth is not None else ""))
    fig.legend(handles, labels, loc="lower left", bbox_to_anchor=(0.01, 0.065), ncol=2,
               fontsize=8, frameon=False)
    width_chars = int(fig.get_figwidth() * 17)  # about 17 characters per inch at 7.5 pt
    fig.text(0.01, 0.012, textwrap.fill(caption, width_chars), fontsize=7.5, ha="left",
             va="bottom")
    fig.tight_layout(rect=(0, 0.15, 1, 0.96))
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def map_reliability_figure(probabilities: dict[str, np.ndarray], ground_truth: np.ndarray,
                           out_png: str | Path, recommended: str | None = None,
                           n_bins: int = 10) -> Path:
    """Reliability diagram of map probabilities against the ground truth of the cells.

    Top: for each method, the share of truly untraversable cells in each of ``n_bins``
    equal-width bins of p(untraversable), at the bins' mean p (a calibrated map lies on the
    diagonal). Bottom: cells per bin (log scale). Only cells with a prediction count.

    Parameters
    ----------
    probabilities : dict
        ``method -> (nx, ny)`` map probabilities.
    ground_truth : ndarray of shape (nx, ny), bool
        1 = untraversable, in the map's frame.
    out_png : str or Path
    recommended : str, optional
        Drawn thicker.
    n_bins : int

    Returns
    -------
    Path
    """
    plt = _plt()
    g = np.asarray(ground_truth, dtype=bool).ravel()
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    fig, (ax, axh) = plt.subplots(2, 1, figsize=(6.8, 6.4), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1.3]})
    ax.plot([0, 1], [0, 1], ":", color="grey", lw=1, label="calibrated")
    centres = 0.5 * (edges[:-1] + edges[1:])
    for m, prob in probabilities.items():
        p = np.asarray(prob, dtype=float).ravel()
        ok = np.isfinite(p)
        b = np.clip(np.digitize(p[ok], edges[1:-1]), 0, n_bins - 1)
        cnt = np.bincount(b, minlength=n_bins)
        mean_p = np.bincount(b, weights=p[ok], minlength=n_bins) / np.maximum(cnt, 1)
        frac = np.bincount(b, weights=g[ok].astype(float), minlength=n_bins) / np.maximum(cnt, 1)
        has = cnt > 0
        lw = 2.6 if m == recommended else 1.2
        name = LABELS.get(m, m) + (" (recommended)" if m == recommended else "")
        ax.plot(mean_p[has], frac[has], "o-", ms=4, lw=lw, color=_COLORS.get(m), label=name)
        axh.step(centres, np.where(cnt > 0, cnt, np.nan), where="mid", color=_COLORS.get(m),
                 lw=lw)
    ax.set(ylabel="share of cells truly untraversable", xlim=(0, 1), ylim=(-0.02, 1.02),
           title="map reliability against the simulator's ground truth")
    axh.set(xlabel="map p(untraversable) (bins of 0.1)", ylabel="cells per bin", yscale="log")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def maps_per_method_figure(maps: dict[str, TraversabilityMap], log: DemonstrationLog,
                           out_png: str | Path, ground_truth: np.ndarray | None = None,
                           scores: dict | None = None, recommended: str | None = None) -> Path:
    """Every method's p(untraversable) map side by side (one colour bar), the ground truth last.

    ``scores[m]["roc_auc_vs_ground_truth"]`` goes into each panel's title when given.
    """
    from matplotlib.colors import ListedColormap

    plt = _plt()
    names = list(maps)
    n = len(names) + (ground_truth is not None)
    ncol = min(n, 3)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol, 4.0 * nrow + 0.6), squeeze=False)
    pos = np.asarray(log.odometry.position)
    first = maps[names[0]]
    res = float(first.x_m[1] - first.x_m[0]) if first.x_m.size > 1 else 0.0
    ext = (first.x_m[0] - 0.5 * res, first.x_m[-1] + 0.5 * res,
           first.y_m[0] - 0.5 * res, first.y_m[-1] + 0.5 * res)
    im = None
    for ax, m in zip(axes.ravel(), names + (["gt"] if ground_truth is not None else []),
                     strict=False):
        if m == "gt" and ground_truth is not None:
            seen = np.isfinite(first.probability)
            ax.imshow(np.where(seen, ground_truth.astype(float), np.nan).T, origin="lower",
                      extent=ext, cmap=ListedColormap(["#1a9850", "#d73027"]), vmin=0, vmax=1,
                      interpolation="nearest")
            ax.set_title("simulator ground truth (in odom; red = untraversable)", fontsize=9)
        else:
            im = ax.imshow(maps[m].probability.T, origin="lower", extent=ext, cmap="RdYlGn_r",
                           vmin=0, vmax=1, interpolation="nearest")
            auc = (scores or {}).get(m, {}).get("roc_auc_vs_ground_truth")
            ax.set_title(LABELS.get(m, m) + (" (recommended)" if m == recommended else "")
                         + (f"\nmap ROC AUC vs ground truth {auc:.3f}" if auc is not None else ""),
                         fontsize=9)
        ax.plot(pos[:, 0], pos[:, 1], "-", color="deepskyblue", lw=0.5)
        ax.set(xlabel="x in odom (m)", ylabel="y in odom (m)")
        ax.set_aspect("equal")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout(rect=(0, 0.05, 0.93, 1))
    if im is not None:
        cax = fig.add_axes((0.94, 0.15, 0.015, 0.7))
        cb = fig.colorbar(im, cax=cax)
        cb.set_label("p(untraversable)", fontsize=8)
    fig.text(0.01, 0.01, "Light blue: the driven path as the odometry estimated it. Cells of "
             f"{res:.2f} m; blank: not seen densely enough.", fontsize=8)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return Path(out_png)
