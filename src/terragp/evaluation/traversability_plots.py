"""Figures of seed 000 (Fig. 9a ROC, 9b PR, 9c MR vs rejection, 10 entropy) and the map.

matplotlib is imported lazily with the Agg backend, so importing terragp never needs a display.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from terragp.logs import DemonstrationLog
    from terragp.terrain.maps import TraversabilityMap

__all__ = ["LABELS", "traversability_figures", "traversability_map_figure"]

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


def traversability_map_figure(tmap: TraversabilityMap, log: DemonstrationLog,
                              out_png: str | Path, title: str = "",
                              ground_truth: np.ndarray | None = None) -> Path:
    """Map of p(untraversable) and normalized entropy with the driven (estimated) path and the
    button presses; a third panel shows the simulator's ground truth when given.

    The ``figure`` that ``terragp traversability map`` passes to
    :func:`terragp.terrain.from_bag.map_traversability_from_bag`; returns ``out_png``.
    """
    from terragp.terrain.gravity import interpolate_poses

    plt = _plt()
    n = 3 if ground_truth is not None else 2
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.8), squeeze=False)
    axes = axes[0]
    ext = (tmap.x_m[0], tmap.x_m[-1], tmap.y_m[0], tmap.y_m[-1])
    pos = np.asarray(log.odometry.position)
    presses = np.asarray(log.button_stamps_ns)
    pp = interpolate_poses(log.odometry, presses)[0] if presses.size else np.zeros((0, 3))
    panels = [(tmap.probability, "p(untraversable)", "RdYlGn_r"),
              (tmap.entropy, "normalized entropy", "magma")]
    if ground_truth is not None:
        panels.append((np.where(np.isfinite(tmap.probability), ground_truth.astype(float), np.nan),
                       "simulator ground truth (1 = untraversable)", "RdYlGn_r"))
    for ax, (img, name, cmap) in zip(axes, panels, strict=True):
        im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, vmin=0, vmax=1,
                       interpolation="nearest")
        ax.plot(pos[:, 0], pos[:, 1], "-", color="deepskyblue", lw=0.7, label="driven path (VO)")
        if pp.size:
            ax.plot(pp[:, 0], pp[:, 1], "x", color="k", ms=7, mew=2, label="button press")
        ax.set(title=name, xlabel="x (m)", ylabel="y (m)")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, fraction=0.046)
    axes[0].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"traversability map ({title}; heading +x; blank = not seen densely enough)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)
