"""``report.md`` of the reproduction of traversability from demonstration (Berczi et al. 2015):
tables, figures and where it differs from the paper.

:func:`write_report` turns the content of ``metrics.json``
(:func:`terragp.evaluation.traversability_reproduce.reproduce_traversability`) and the figure
names (:func:`terragp.evaluation.traversability_plots.traversability_figures`) into the report;
:data:`PAPER` holds what seed 000 reports, for the comparison.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terragp.evaluation.traversability_plots import LABELS
from terragp.terrain.classifiers import METHODS

__all__ = ["PAPER", "write_report"]

#: What seed 000 reports, for the comparison in the report.
PAPER = {
    "n_patches": 8477, "n_untraversable": 751, "frames": 1783, "path_m": 258, "presses": 16,
    "ranking": "gpc_height > svm_height, gpc_gestalt > svm_gestalt > heuristic_gestalt (ROC, PR)",
    "gpc_train_s": "75 (height), 90 (GESTALT)", "gpc_predict_s": "2", "svm_s": "2",
    "heuristic": "slope 41 deg, clearance 5 cm",
}


def _fmt(x: object, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def _ranking(metrics: dict, key: str, methods: list[str]) -> str:
    order = sorted(methods, key=lambda m: -metrics[m][key])
    return " > ".join(order)


def write_report(path: str | Path, metrics: dict, figs: dict) -> Path:
    """Write ``report.md``: tables, figures, and where the results differ from the paper.

    Parameters
    ----------
    path : str or Path
        The report file.
    metrics : dict
        The content of ``metrics.json``
        (:func:`terragp.evaluation.traversability_reproduce.reproduce_traversability`).
    figs : dict
        Figure file names by key (``fig9a``, ``fig9b``, ``fig9c``, ``fig10``, ``map``), relative
        to the report's folder.

    Returns
    -------
    Path
    """
    methods = [m for m in METHODS if m in metrics]
    ds = metrics["dataset"]
    demo = metrics["demonstration"]
    cfg = metrics["config"]
    t = metrics["timings_s"]
    L = []
    L.append("# Traversability from demonstration (Berczi et al. 2015): reproduction on "
             "simulated data\n")
    L.append(f"Reproduce with: `terragp traversability reproduce"
             f"{' --quick' if metrics['quick'] else ''} --seed {metrics['seed']}` "
             "(--seed: the random seed of this run).\n")
    L.append("**Simulated data.** No public copy of the MarsDome log exists: every number below "
             "comes from terragp's simulated planetary-analogue arena "
             f"(random seed {metrics['seed']}, {'quick' if metrics['quick'] else 'default'} "
             "size), not "
             "from a real robot.\n")
    L.append("## Data set\n")
    L.append("| | this run | paper |\n|---|---|---|")
    L.append(f"| stereo frames | {demo.get('n_frames')} | {PAPER['frames']} |")
    L.append(f"| path length (m) | {demo.get('path_length_m', 0):.0f} | {PAPER['path_m']} |")
    L.append(f"| duration (min) | {demo.get('duration_s', 0) / 60:.1f} | 15 |")
    L.append(f"| button presses | {demo.get('n_presses')} | {PAPER['presses']} |")
    L.append(f"| labelled patches | {metrics['n_patches']} | {PAPER['n_patches']} |")
    pct = 100 * metrics["n_untraversable"] / max(metrics["n_patches"], 1)
    L.append(f"| untraversable | {metrics['n_untraversable']} ({pct:.1f} %) | "
             f"{PAPER['n_untraversable']} (9 %) |")
    c = ds["counts"]
    L.append("")
    L.append(f"Candidate poses {c['candidate_poses']} ({c['candidate_driven']} driven, "
             f"{c['candidate_button']} added ahead of presses); dropped: "
             f"{c['dropped_below_density']} below the density threshold, "
             f"{c['dropped_outside_clouds']} outside every cloud, "
             f"{c['dropped_no_cloud_before_pose']} before the first cloud. Patches kept per "
             f"press: {ds['kept_per_press']}; presses without any patch: "
             f"{ds['presses_without_patches'] or 'none'}; skipped presses: "
             f"{ds['skipped_presses'] or 'none'}. Abandoned approaches: "
             f"{demo.get('n_presses_abandoned')}. VO error at the end of the drive: "
             f"{demo.get('vo_final_error_m', float('nan')):.2f} m.")
    if "label_noise" in ds:
        ln = ds["label_noise"]
        L.append("")
        L.append(f"Label noise against the simulator's ground truth (the labels are what the "
                 "demonstration says, as in the paper): "
                 f"{100 * ln['button_but_traversable']:.1f} % "
                 f"of the poses added ahead of a press are in fact traversable (the operator "
                 "cannot say how far away the hazard is), "
                 f"{100 * ln['driven_but_untraversable']:.2f} % "
                 f"of the driven poses are untraversable by the robot model (estimated poses "
                 f"and a look-ahead operator).")
    L.append("")
    L.append(f"Patch extraction: **{ds['frames_per_s']:.0f} frames/s** (gravity alignment, "
             "placement, rolling local map and all patches of each frame), against the 10 Hz "
             "a camera needs.\n")
    L.append("## Results (10-fold protocol, mean over test folds)\n")
    L.append("| method | ROC AUC | average precision | median H correct | median H wrong | "
             "MR at p=0.5 | train s | predict s | selection |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for m in methods:
        r = metrics[m]
        L.append(f"| {LABELS[m]} (`{m}`) | {r['roc_auc']:.4f} +- {r['roc_auc_std']:.4f} | "
                 f"{r['average_precision']:.4f} +- {r['average_precision_std']:.4f} | "
                 f"{_fmt(r['median_entropy_correct'])} | {_fmt(r['median_entropy_wrong'])} | "
                 f"{100 * r['misclassification_rate']:.2f} % | {r['train_s']:.2f} | "
                 f"{r['predict_s']:.3f} | grid |")
    L.append("")
    n_tr = metrics[methods[0]]["n_train"]
    sub = ("all" if cfg.get("max_train") is None
           else f"a stratified subsample (max_train = {cfg['max_train']}) of")
    n_ind = cfg.get("n_inducing")
    sparse = (f" A GPC on more than {n_ind} patches is the sparse FITC-Laplace GPC of the same "
              f"prior with {n_ind} inducing inputs." if n_ind and n_tr > n_ind else "")
    L.append(f"Every method trains on the same {n_tr} patches, {sub} the 8 training folds, and "
             f"is tested on the whole test fold (about {metrics[methods[0]]['n_test']} "
             f"patches).{sparse} Grid points are scored by a "
             f"fit on {cfg['n_select']} training patches against the whole validation fold. "
             "Timings are wall-clock seconds on the machine that ran this (shared, 2 cores).")
    if any("roc_auc_vs_ground_truth" in metrics[m] for m in methods):
        L.append("")
        vs_gt = {m: metrics[m].get("roc_auc_vs_ground_truth", float("nan")) for m in methods}
        L.append("ROC AUC against the simulator's ground truth instead of the demonstration "
                 "labels: " + ", ".join(f"{m} {v:.3f}" for m, v in vs_gt.items()) + ".")
    L.append("")
    L.append(f"![ROC]({figs['fig9a']}) ![PR]({figs['fig9b']})\n")
    L.append(f"![MR vs rejection]({figs['fig9c']})\n")
    L.append(f"![entropy]({figs['fig10']})\n")
    L.append("### Chosen hyperparameters (median over folds)\n")
    for m in methods:
        hp = ", ".join(f"{k} = {v:.3g}" for k, v in metrics[m]["hyperparameters_median"].items())
        L.append(f"- `{m}`: {hp}")
    L.append("")
    L.append("GPC hyperparameters act on inputs scaled (not centred) so that the training set's "
             "median ||x||^2 is 1; SVM gamma is on standardised inputs.\n")
    lml = metrics["lml_selection"]
    if lml:
        L.append("## LML optimisation instead of the grid (GPC)\n")
        L.append("| method | folds | test AUC (LML) | test AUC (grid, same folds) | "
                 "val AUC LML / grid | LML s | grid s | theta4 at the guard |")
        L.append("|---|---|---|---|---|---|---|---|")
        for m, r in lml.items():
            L.append(f"| `{m}` | {r['folds']} | {r['roc_auc']:.4f} | "
                     f"{r['grid_roc_auc_same_folds']:.4f} | {r['val_auc']:.4f} / "
                     f"{r['grid_val_auc']:.4f} | {r['lml_s']:.1f} | {r['grid_select_s']:.1f} | "
                     f"{r['guard_active_folds']} of {len(r['folds'])} |")
        L.append("")
        L.append(f"Guard: theta4 (the squared length scale) >= {cfg['lml_theta4_floor']} x the "
                 "median squared distance between training inputs. Without it (fold 0):")
        for m, r in lml.items():
            for u in r["unguarded"]:
                same = [t for t in r["theta"] if t["fold"] == u["fold"]]
                g_auc = f"; guarded on the same fold {same[0]['test_auc']:.4f}" if same else ""
                L.append(f"- `{m}`: theta4 = {u['theta4']:.3g} (median squared distance "
                         f"{u['median_sq_dist']:.3g}), test AUC {u['test_auc']:.4f}, "
                         f"LML {u['lml']:.1f}{g_auc}")
        L.append("")
        L.append("The results table uses the grid selection for every method (the paper's "
                 "protocol).\n")
    _map_section(L, metrics["map"], figs)
    if "ask_for_help" in metrics:
        _ask_section(L, metrics["ask_for_help"], figs)
    L.append("## Where this differs from the paper\n")
    L.append(f"- Ranking by ROC AUC here: {_ranking(metrics, 'roc_auc', methods)}; by average "
             f"precision: {_ranking(metrics, 'average_precision', methods)}. The paper: "
             f"{PAPER['ranking']}.")
    gp_gap = {m: metrics[m]["median_entropy_wrong"] - metrics[m]["median_entropy_correct"]
              for m in methods}
    L.append("- Median-entropy gap (wrong minus correct), the paper's introspection measure: "
             + ", ".join(f"{m} {_fmt(v, 2)}" for m, v in gp_gap.items())
             + ". The paper finds the gap larger for the GPCs than for the SVMs.")
    L.append(f"- Training times: the paper's Matlab GPC took {PAPER['gpc_train_s']} s on 6800 "
             f"patches, the SVM about {PAPER['svm_s']} s; here the GPC trains on {n_tr} patches "
             "(the O(n^3) cost is why the final fits are subsampled).")
    hmed = metrics.get("heuristic_gestalt", {}).get("hyperparameters_median")
    if hmed:
        L.append(f"- Heuristic thresholds found: slope {hmed['slope_max_deg']:.1f} deg, step "
                 f"{100 * hmed['step_max_m']:.1f} cm, roughness "
                 f"{100 * hmed['roughness_max_m']:.1f} cm"
                 f" (paper: {PAPER['heuristic']}; the simulated robot's limits are 20 deg tilt and "
                 "25 cm clearance).")
    L.append("- The world is simulated (see docs/traversability.md for its physical models); "
             "hazards are steep gravel hills and boulders drawn from the Golombek-Rapp model. The "
             "simulator was not tuned to make the paper's ranking appear.")
    L.append("- The real monoforce Husky scan in ../shared/data has traversed labels only, so "
             "it checks the patch pipeline (tests/terrain) but cannot score a classifier.\n")
    L.append("## Stage times (s)\n")
    L.append("| " + " | ".join(t) + " |")
    L.append("|" + "---|" * len(t))
    L.append("| " + " | ".join(f"{v:.1f}" for v in t.values()) + " |\n")
    p = Path(path)
    p.write_text("\n".join(L))
    return p


def _map_section(L: list[str], mp: dict, figs: dict) -> None:
    """The map section: every method's map against the ground truth and the recommendation."""
    L.append("## Traversability map\n")
    pm = mp.get("per_method", {mp["method"]: mp})
    L.append(f"Every method is trained on {mp['n_train']} patches of the whole set (its "
             "hyperparameters: the median over the protocol's folds; a GPC on more patches "
             "than its inducing inputs is the sparse FITC-Laplace GPC of the same prior) and "
             f"maps the arena ({mp.get('patches', 'all clouds at once')}). "
             f"Recommended: **`{mp['method']}`**, by {mp.get('recommended_by', 'n/a')}.\n")
    scored = "roc_auc_vs_ground_truth" in mp
    if scored:
        L.append("| method | validation log loss of the label probability (criterion; * "
                 "candidate) | validation ROC AUC | map ROC AUC vs GT | "
                 "AP vs GT | Brier vs GT | median p at untraversable | median p at traversable "
                 "| coverage | map s |")
        L.append("|---|---|---|---|---|---|---|---|---|---|")
        for m, r in pm.items():
            star = " (recommended)" if m == mp["method"] else ""
            crit = r.get("validation_label_log_loss", r.get("validation_log_loss"))
            cand = " *" if r.get("candidate") else ""
            L.append(f"| `{m}`{star} | {_fmt(crit)}{cand} | "
                     f"{_fmt(r.get('validation_roc_auc'))} | "
                     f"{_fmt(r['roc_auc_vs_ground_truth'])} | "
                     f"{_fmt(r['average_precision_vs_ground_truth'])} | "
                     f"{_fmt(r['brier_vs_ground_truth'])} | "
                     f"{_fmt(r['median_p_untraversable_at_untraversable'], 2)} | "
                     f"{_fmt(r['median_p_untraversable_at_traversable'], 2)} | "
                     f"{100 * r['coverage']:.0f} % | {_fmt(r.get('map_s'), 1)} |")
        L.append("")
        L.append("Validation columns: the protocol's pooled test folds against the demonstration "
                 "labels (what the recommendation reads). GT columns: the simulator's ground truth "
                 f"of the {pm[mp['method']]['n_cells']} mapped cells "
                 f"({pm[mp['method']]['n_cells_untraversable']} untraversable), brought into the "
                 "map's odometry frame: " + str(mp.get("ground_truth_frame")) + ".\n")
        fr = mp.get("frames", {})
        if fr.get("odom"):
            o = fr["odom"]
            L.append(f"Frames: the cells move by {o['shift_median_m']:.2f} m (median; at most "
                     f"{o['shift_max_m']:.2f} m) from odom into the world; the rigid alignment "
                     f"of the trajectory leaves {o['rigid']['rms_m']:.2f} m rms. Map ROC AUC vs "
                     "GT in the three frames (odom through the trajectory / one rigid alignment "
                     "/ odom taken as world): " + ", ".join(
                         f"`{m}` " + " / ".join(_fmt(r['roc_auc_vs_ground_truth_by_frame'][f])
                                                for f in ("odom", "rigid", "world"))
                         for m, r in pm.items()) + ".\n")
        ev = mp.get("label_evidence")
        if ev:
            near = ev.get("share_hazard_cells_with_labels_nearby", float("nan"))
            said = ev.get("label_untraversable_share_near_hazard_cells", float("nan"))
            L.append(f"Labels at the hazards: {ev['truly_untraversable_patches']} labelled patches "
                     "are truly untraversable, "
                     f"{100 * ev['share_of_them_labelled_untraversable']:.0f} % of them labelled "
                     "so; "
                     f"{100 * ev['share_of_untraversable_labels_truly_so']:.0f} % of the "
                     "untraversable labels are truly untraversable. Of the truly untraversable "
                     "map cells, "
                     f"{100 * near:.0f} % have a labelled patch within {ev['radius_m']} m, and "
                     f"{100 * said:.0f} % of those patches say untraversable.\n")
    else:
        L.append(f"{100 * mp['coverage']:.0f} % of the cells have a complete patch.\n")
    L.append(f"![map]({figs['map']})\n")
    if "maps_per_method" in figs:
        L.append(f"![every method's map]({figs['maps_per_method']})\n")
    if "map_reliability" in figs:
        L.append(f"![map reliability]({figs['map_reliability']})\n")


def _ask_section(L: list[str], ask: dict, figs: dict) -> None:
    """Map ROC AUC after answered questions against as many random ones."""
    L.append("## Asking for help\n")
    L.append("Questions: the map cells (at their headings) with the highest normalized entropy "
             "times exp(-d^2 / (2 L^2)), d the distance to the driven path; a simulated operator "
             "answers from the ground truth at the cell's true pose; the model is refitted on "
             "its training subsample plus the answers (hyperparameters unchanged) and the map "
             "redrawn. Random: as many random cells with a prediction. Map ROC AUC against the "
             "ground truth in odom:\n")
    for m, r in ask.get("per_method", {ask["method"]: ask}).items():
        L.append(f"`{m}`" + (" (recommended)" if m == ask["method"] else "") + ":\n")
        L.append("| questions | " + " | ".join(str(k) for k in r["n_questions"]) + " |")
        L.append("|---" * (len(r["n_questions"]) + 1) + "|")
        for name in ("answered", "random"):
            L.append(f"| {name} | " + " | ".join(f"{v:.4f}" for v in r[name]) + " |")
        L.append("")
    if ask.get("note"):
        L.append(ask["note"] + ".\n")
    if "ask_for_help" in figs:
        L.append(f"![ask for help]({figs['ask_for_help']})\n")
