"""Asking for help, measured: questions, a simulated operator, and the map before and after.

* :func:`simulated_answers`: the operator of a simulated demonstration answers a question from
  the arena's ground truth at the question's true pose (its map cell brought from ``odom`` to
  the world by :func:`terragp.evaluation.traversability_mapscore.cell_world_poses`, the same
  per-cell transform :func:`~terragp.evaluation.traversability_mapscore.ground_truth_map` uses,
  and its heading turned by the same offset).
* :func:`ask_for_help_experiment`: ``reproduce``'s stage. From the recommended method's fit and
  map, the :data:`N_QUESTIONS` best questions (:func:`terragp.terrain.ask.questions_from_map`)
  are answered by the simulated operator and added to the training set (the first 10, 20, 50:
  one batch of questions from the first map, nested), the model is refitted on the union
  (hyperparameters unchanged) and the map redrawn and scored against the ground truth in
  ``odom``; the same is done with as many random questions (uniform over the same candidate
  set: the cells with a prediction, each at a random heading with a complete patch; seeded).
* :func:`write_questions`: ``terragp traversability ask`` (questions.csv, questions.json,
  questions.png, staged).
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from terragp._outdir import staged_output_dir
from terragp._rng import as_generator
from terragp.errors import InputError
from terragp.evaluation.traversability_mapscore import cell_world_poses, map_scores
from terragp.logs import DemonstrationLog
from terragp.terrain.ask import (
    DEFAULT_LENGTH_SCALE_M,
    QUESTION_FIELDS,
    add_answers,
    candidates_from_map,
    propose_questions,
    questions_from_map,
)
from terragp.terrain.classifiers import TraversabilityClassifier
from terragp.terrain.maps import MapPatches, TraversabilityMap, traversability_map

__all__ = ["N_QUESTIONS", "QUESTION_OUTPUTS", "ask_for_help_experiment", "ask_for_help_figure",
           "random_questions", "simulated_answers", "write_questions"]

#: Answered questions at which ``reproduce`` scores the map.
N_QUESTIONS = (0, 10, 20, 50)
#: What ``terragp traversability ask`` writes into its folder.
QUESTION_OUTPUTS = ("questions.csv", "questions.json", "questions.png")


def simulated_answers(arena, log: DemonstrationLog, tmap: TraversabilityMap,
                      questions: list[dict]) -> np.ndarray:
    """The simulated operator's labels (1 = untraversable) of questions on a map's cells."""
    if not questions:
        return np.zeros(0, dtype=np.int64)
    res = float(tmap.x_m[1] - tmap.x_m[0]) if tmap.x_m.size > 1 else 0.5
    cf = cell_world_poses(log, tmap.x_m, tmap.y_m, res)
    ix = np.array([q["ix"] for q in questions])
    iy = np.array([q["iy"] for q in questions])
    yaw = np.array([q["yaw_rad"] for q in questions]) + cf.yaw_offset_rad[ix, iy]
    ok = np.asarray(arena.assess(cf.x_m[ix, iy], cf.y_m[ix, iy], yaw).traversable, dtype=bool)
    return (~ok).astype(np.int64)


def random_questions(tmap: TraversabilityMap, n: int, random_state: int = 0) -> list[dict]:
    """``n`` random cells of a map with a prediction (distinct), each at a random heading with
    a complete patch (the questions' candidate set, drawn uniformly; seeded)."""
    c = candidates_from_map(tmap)
    if c["ix"].size == 0:
        return []
    rng = as_generator(random_state)
    cell = c["ix"] * tmap.y_m.size + c["iy"]
    order = rng.permutation(cell.size)  # a random heading per cell: its first in this order
    _, first = np.unique(cell[order], return_index=True)
    pick = order[first][rng.permutation(first.size)[: int(n)]]
    return [{"x_m": float(c["x_m"][i]), "y_m": float(c["y_m"][i]),
             "yaw_rad": float(c["yaw_rad"][i]), "p_untraversable": float(c["p_untraversable"][i]),
             "ix": int(c["ix"][i]), "iy": int(c["iy"][i]),
             "heading_index": int(c["heading_index"][i])} for i in pick]


def ask_for_help_experiment(classifier: TraversabilityClassifier, X_train: np.ndarray,
                            y_train: np.ndarray, points: np.ndarray | None,
                            tmap: TraversabilityMap,
                            gt_odom: np.ndarray, arena, log: DemonstrationLog,
                            resolution_m: float, extent, patch_config=None,
                            n_questions: tuple[int, ...] = N_QUESTIONS,
                            length_scale_m: float = DEFAULT_LENGTH_SCALE_M,
                            random_state: int = 0, patches: MapPatches | None = None) -> dict:
    """Map ROC AUC after answered and after random questions (module docstring).

    ``patches`` (:func:`terragp.terrain.maps.map_patches` of the same grid as ``tmap``) lets
    every refit's map reuse the cut patches instead of cutting them again.

    Returns
    -------
    dict
        ``n_questions``, ``answered`` and ``random`` (map ROC AUC vs ground truth, ``odom``),
        ``method``, ``share_untraversable_answers`` (of the 50 answered / random questions),
        ``questions`` (the answered ones, with their answers), ``length_scale_m``, ``seconds``.
    """
    t0 = time.perf_counter()
    path = np.asarray(log.odometry.position, dtype=float)[:, :2]
    kmax = max(n_questions)
    asked = questions_from_map(tmap, path, kmax, length_scale_m) if kmax else []
    rand = random_questions(tmap, kmax, random_state)
    base = map_scores(tmap.probability, gt_odom)["roc_auc_vs_ground_truth"]
    out: dict = {"n_questions": list(n_questions), "answered": [], "random": [],
                 "method": classifier.method, "length_scale_m": float(length_scale_m),
                 "weight": "exp(-d^2 / (2 L^2)), d the distance to the driven (odometry) path",
                 "candidates": "map cells with a prediction, at their headings; one question "
                               "per cell (its highest-score heading)",
                 "random_questions": "uniform over the same cells, a random heading each",
                 "refit": "on the union of the map model's training subsample and the answers, "
                          "hyperparameters unchanged"}
    for name, qs in (("answered", asked), ("random", rand)):
        labels = simulated_answers(arena, log, tmap, qs)
        out[f"share_untraversable_{name}"] = float(labels.mean()) if labels.size else float("nan")
        for k in n_questions:
            if k == 0:
                out[name].append(base)
                continue
            clf, _, _ = add_answers(classifier, X_train, y_train, points, qs[:k], labels[:k],
                                    patch_config, patches=patches)
            m = traversability_map(points, clf.predict_proba, clf.representation, patch_config,
                                   resolution_m=resolution_m, extent=extent,
                                   heading_rad=tmap.heading_rad, n_headings=tmap.headings.size,
                                   patches=patches)
            out[name].append(map_scores(m.probability, gt_odom)["roc_auc_vs_ground_truth"])
        if name == "answered":
            out["questions"] = [dict(q, answer=int(a)) for q, a in zip(qs, labels, strict=True)]
    out["seconds"] = time.perf_counter() - t0
    return out


def ask_for_help_figure(results: dict, out_png: str | Path) -> Path:
    """Map ROC AUC against the number of questions, answered and random, per method."""
    from terragp.evaluation.traversability_plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    for i, (m, r) in enumerate(results.items()):
        n, c = r["n_questions"], f"C{i}"  # one colour per method; solid: asked, dashed: random
        ax.plot(n, r["answered"], "o-", color=c, label=f"{m}: most uncertain near the path")
        ax.plot(n, r["random"], "s--", color=c, mfc="none", label=f"{m}: random cells")
    ax.set_xlabel("questions answered by the (simulated) operator")
    ax.set_ylabel("map ROC AUC vs ground truth (odom)")
    ax.set_title("asking for help: the map after the operator's answers", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=8, ncol=1)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(out_png)


def _questions_figure(tmap: TraversabilityMap, log: DemonstrationLog, questions: list[dict],
                      out_png: Path, title: str) -> None:
    from terragp.evaluation.traversability_plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    res = float(tmap.x_m[1] - tmap.x_m[0]) if tmap.x_m.size > 1 else 0.5
    ext = (tmap.x_m[0] - 0.5 * res, tmap.x_m[-1] + 0.5 * res,
           tmap.y_m[0] - 0.5 * res, tmap.y_m[-1] + 0.5 * res)
    im = ax.imshow(tmap.entropy.T, origin="lower", extent=ext, cmap="magma", vmin=0, vmax=1,
                   interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04,
                 label="normalized entropy of the map (worst heading)")
    pos = np.asarray(log.odometry.position)
    ax.plot(pos[:, 0], pos[:, 1], "-", color="deepskyblue", lw=0.8,
            label="driven path (odometry estimate)")
    if questions:
        qx = np.array([q["x_m"] for q in questions])
        qy = np.array([q["y_m"] for q in questions])
        qa = np.array([q["yaw_rad"] for q in questions])
        ax.quiver(qx, qy, np.cos(qa), np.sin(qa), color="lime", scale=25, width=0.005,
                  label="question: pose and heading")
        for r, q in enumerate(questions, start=1):
            ax.annotate(str(r), (q["x_m"], q["y_m"]), color="white", fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("x (m, odom)")
    ax.set_ylabel("y (m, odom)")
    ax.set_title(title)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_questions(model_path: str | Path, log_path: str | Path, out_dir: str | Path,
                    n: int = 20, force: bool = False,
                    length_scale_m: float = DEFAULT_LENGTH_SCALE_M,
                    resolution_m: float = 0.5) -> dict:
    """``terragp traversability ask``: the ``n`` best questions of a model over a log's area.

    Writes :data:`QUESTION_OUTPUTS` into ``out_dir`` at once (staged; nothing is replaced
    without ``force``): the questions (rank order, :data:`terragp.terrain.ask.QUESTION_FIELDS`)
    as CSV and JSON, and the map's entropy with the questions drawn on it.

    Returns
    -------
    dict
        ``n_questions``, ``method``, ``out``, ``top`` (the first question or None),
        ``length_scale_m``.
    """
    from terragp.evaluation.traversability_reproduce import _load
    from terragp.terrain.logfile import load_demonstration

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n={n!r} must be an integer >= 1 (the number of questions)")
    tm = _load(model_path)
    log = load_demonstration(log_path)
    with staged_output_dir(out_dir, QUESTION_OUTPUTS, force, what="questions") as stage:
        qs, tmap = propose_questions(tm, log, int(n), length_scale_m=length_scale_m,
                                     resolution_m=resolution_m)
        with open(stage / "questions.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=["rank", *QUESTION_FIELDS])
            w.writeheader()
            for r, q in enumerate(qs, start=1):
                w.writerow({"rank": r, **q})
        info = {"method": tm.method, "n_questions": len(qs), "length_scale_m": length_scale_m,
                "weight": "exp(-d^2 / (2 L^2)), d the distance to the driven (odometry) path",
                "score": "normalized entropy * weight", "frame": "odom",
                "questions": qs}
        (stage / "questions.json").write_text(json.dumps(info, indent=2))
        _questions_figure(tmap, log, qs, stage / "questions.png",
                          f"{tm.method}: {len(qs)} questions (most uncertain near the path)")
    return {"n_questions": len(qs), "method": tm.method, "out": str(out_dir),
            "top": qs[0] if qs else None, "length_scale_m": length_scale_m}
