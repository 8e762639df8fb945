"""Asking for help (seed 000's future work): the poses the model is least sure of, near the path.

A **question** is a hypothetical robot pose ``(x, y, yaw)`` in ``odom`` whose patch the model is
least sure of, weighted by how close it is to where the robot drives; the **answer** is the
operator's label of that pose (1 = untraversable).

Candidates are the cells of the model's traversability map (:func:`terragp.terrain.maps.
traversability_map`) at each of its headings with a complete patch. Each candidate gets

* its normalized entropy ``H = -p log2 p - (1 - p) log2 (1 - p)`` (seed 000, Sec. V;
  :func:`terragp.terrain.normalized_entropy`), in [0, 1];
* a weight ``w = exp(-d^2 / (2 L^2))`` that decays with the distance ``d`` (m) from the cell
  centre to the nearest pose of the driven path (the demonstration's odometry, the route the
  robot drives again), with ``L`` = :data:`DEFAULT_LENGTH_SCALE_M` = 2 m (about one and a half
  patch sides: a hazard that near the route is one the robot may meet);
* the score ``H * w``.

:func:`question_scores` computes them from arrays; :func:`questions_from_map` keeps the best
heading of each cell (one question per cell: eight headings of the same cell would otherwise
fill the list) and returns the ``n`` best, sorted by score; :func:`propose_questions` maps a log
with a model file's model first. :func:`add_answers` cuts the answered poses' patches from the
same points, appends them with their labels to the training set and refits the classifier on
the union with its hyperparameters unchanged (an O(n^3) refit for a GPC: incremental updates
belong to the scale issue).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.classifiers import TraversabilityClassifier
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.maps import (
    DEFAULT_N_HEADINGS,
    MapPatches,
    TraversabilityMap,
    map_demonstration,
)
from terragp.terrain.model import TraversabilityModel
from terragp.terrain.patches import PatchConfig, extract_patches
from terragp.terrain.uncertainty import normalized_entropy

__all__ = [
    "DEFAULT_LENGTH_SCALE_M",
    "QUESTION_FIELDS",
    "add_answers",
    "best_per_cell",
    "can_update",
    "candidates_from_map",
    "propose_questions",
    "question_features",
    "question_scores",
    "questions_from_map",
]

#: ``L`` of the weight ``exp(-d^2 / (2 L^2))`` on the distance to the driven path (m).
DEFAULT_LENGTH_SCALE_M = 2.0
#: The fields of a question, in the order of ``questions.csv``.
QUESTION_FIELDS = ("x_m", "y_m", "yaw_rad", "p_untraversable", "entropy", "weight",
                   "distance_to_path_m", "score", "ix", "iy", "heading_index")


def _path_distance(x: np.ndarray, y: np.ndarray, path_xy: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    path = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    path = path[np.all(np.isfinite(path), axis=1)]
    if path.shape[0] == 0:
        raise InputError("the driven path has no finite pose; a question is weighted by its "
                         "distance to the path")
    d, _ = cKDTree(path).query(np.stack([np.ravel(x), np.ravel(y)], axis=1))
    return np.asarray(d, dtype=float).reshape(np.shape(x))


def question_scores(x: np.ndarray, y: np.ndarray, p: np.ndarray, path_xy: np.ndarray,
                    length_scale_m: float = DEFAULT_LENGTH_SCALE_M) -> dict[str, np.ndarray]:
    """Entropy, weight and score of candidate poses (module docstring).

    Parameters
    ----------
    x, y : ndarray of shape (N,)
        Candidate positions (m, ``odom``).
    p : ndarray of shape (N,)
        The model's p(untraversable) there.
    path_xy : ndarray of shape (T, 2)
        The driven path.
    length_scale_m : float
        ``L`` of the weight ``exp(-d^2 / (2 L^2))`` (> 0).

    Returns
    -------
    dict
        ``entropy``, ``distance_to_path_m``, ``weight`` and ``score = entropy * weight``, (N,).
    """
    if not (np.isfinite(length_scale_m) and length_scale_m > 0):
        raise InputError(f"length_scale_m={length_scale_m} must be a positive number")
    p = np.asarray(p, dtype=float)
    ent = normalized_entropy(p)
    d = _path_distance(np.asarray(x, float), np.asarray(y, float), path_xy)
    w = np.exp(-0.5 * (d / float(length_scale_m)) ** 2)
    return {"entropy": ent, "distance_to_path_m": d, "weight": w, "score": ent * w}


def candidates_from_map(tmap: TraversabilityMap) -> dict[str, np.ndarray]:
    """Every (cell, heading) of a map with a prediction: ``ix``, ``iy``, ``heading_index``,
    ``x_m``, ``y_m``, ``yaw_rad``, ``p_untraversable`` (flat arrays)."""
    per = tmap.p_per_heading
    k, ix, iy = np.nonzero(np.isfinite(per))
    return {"ix": ix, "iy": iy, "heading_index": k, "x_m": tmap.x_m[ix], "y_m": tmap.y_m[iy],
            "yaw_rad": tmap.headings[k], "p_untraversable": per[k, ix, iy]}


def best_per_cell(cell: np.ndarray, score: np.ndarray, n: int) -> np.ndarray:
    """Indices of the ``n`` best candidates, one per cell (its highest ``score``), sorted by
    score (highest first; ties by cell index). ``cell`` (N,) int names each candidate's cell."""
    # best heading per cell: sort by (cell, -score), keep each cell's first
    order = np.lexsort((-score, cell))
    first = order[np.concatenate([[True], cell[order][1:] != cell[order][:-1]])]
    return first[np.lexsort((cell[first], -score[first]))][:n]


def questions_from_map(tmap: TraversabilityMap, path_xy: np.ndarray, n: int = 20,
                       length_scale_m: float = DEFAULT_LENGTH_SCALE_M) -> list[dict]:
    """The ``n`` best questions of a map: one per cell (its highest-score heading), sorted by
    score (highest first; ties by cell index).

    Parameters
    ----------
    tmap : TraversabilityMap
    path_xy : ndarray of shape (T, 2)
        The driven path (``odom``).
    n : int
        Questions (>= 1); fewer when the map has fewer cells with a prediction.
    length_scale_m : float

    Returns
    -------
    list of dict
        Each with :data:`QUESTION_FIELDS`.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n={n!r} must be an integer >= 1 (the number of questions)")
    c = candidates_from_map(tmap)
    if c["ix"].size == 0:
        return []
    s = question_scores(c["x_m"], c["y_m"], c["p_untraversable"], path_xy, length_scale_m)
    c.update(s)
    best = best_per_cell(c["ix"] * tmap.y_m.size + c["iy"], c["score"], int(n))
    return [{f: (int(c[f][i]) if f in ("ix", "iy", "heading_index") else float(c[f][i]))
             for f in QUESTION_FIELDS} for i in best]


def propose_questions(model: TraversabilityModel, log: DemonstrationLog, n: int = 20, *,
                      length_scale_m: float = DEFAULT_LENGTH_SCALE_M, resolution_m: float = 0.5,
                      n_headings: int = DEFAULT_N_HEADINGS
                      ) -> tuple[list[dict], TraversabilityMap]:
    """The ``n`` best questions of a fitted model over the area a demonstration saw.

    Maps the log with the model (:func:`terragp.terrain.map_demonstration`, ``n_headings``
    headings per cell) and ranks its cells (:func:`questions_from_map`) against the log's
    odometry path.

    Returns
    -------
    questions : list of dict
    tmap : TraversabilityMap
        The map the questions were read from.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n={n!r} must be an integer >= 1 (the number of questions)")
    tmap = map_demonstration(log, model, resolution_m=resolution_m, n_headings=n_headings)
    path = np.asarray(log.odometry.position, dtype=float)[:, :2]
    return questions_from_map(tmap, path, n, length_scale_m), tmap


def question_features(points: np.ndarray | None, questions: list[dict], representation: str,
                      config: PatchConfig | None = None, patches: MapPatches | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The features of the questions' poses, cut from ``points`` as the map cut them, or taken
    from the map's own patches (``patches``: the cell ``ix, iy`` at ``heading_index``, which
    a map cut by visit needs: its patches are not those of all points at once).

    Returns
    -------
    X : ndarray of shape (M, D)
        Features of the questions with a complete patch.
    ok : ndarray of shape (len(questions),), bool
        Which questions have one.
    """
    cfg = config or PatchConfig()
    if not questions:
        return np.zeros((0, cfg.n_cells ** 2 if representation == "height" else 3)), \
            np.zeros(0, dtype=bool)
    if patches is not None:
        ny = patches.y_m.size
        h = np.stack([patches.heights[int(q["heading_index"]), int(q["ix"]) * ny + int(q["iy"])]
                      for q in questions])
    elif points is None:
        raise InputError("question_features needs the points or the map's patches")
    else:
        pos = np.array([[q["x_m"], q["y_m"], 0.0] for q in questions])
        yaw = np.array([q["yaw_rad"] for q in questions])
        h, _ = extract_patches(points, pos, yaw, cfg)
    ok = np.all(np.isfinite(h), axis=1)
    X = h[ok] if representation == "height" else gestalt_features(h[ok], cfg.cell_size_m)
    return X, ok


def add_answers(classifier: TraversabilityClassifier, X_train: np.ndarray, y_train: np.ndarray,
                points: np.ndarray | None, questions: list[dict], labels: np.ndarray,
                config: PatchConfig | None = None, patches: MapPatches | None = None,
                incremental: bool = True
                ) -> tuple[TraversabilityClassifier, np.ndarray, np.ndarray]:
    """Add answered questions to a training set and update or refit the classifier.

    A GPC (:func:`can_update`) takes the answers by an incremental update of its posterior
    (:meth:`terragp.gp.GPClassifier.update`), on a copy; any
    other classifier is refitted on the union with the same method, hyperparameters
    (``classifier.params``, the log mean of a robust GPC included) and ``random_state``. Both
    keep the hyperparameters; the update also keeps the input scaling, the refit recomputes it
    on the union.

    Parameters
    ----------
    classifier : TraversabilityClassifier
        Fitted on ``X_train``, ``y_train`` (left unchanged).
    X_train, y_train : ndarray
        Its training set.
    points : ndarray of shape (M, 3)
        The points the questions' patches are cut from (:func:`terragp.terrain.global_points`).
    questions : list of dict
        From :func:`questions_from_map` (``x_m``, ``y_m``, ``yaw_rad``).
    labels : ndarray of shape (len(questions),)
        The answers, 1 = untraversable.
    config : PatchConfig, optional
    patches : MapPatches, optional
        The map's patches the questions were asked on (:func:`question_features`).
    incremental : bool
        Update a GPC that can (default) instead of refitting it.

    Returns
    -------
    classifier : TraversabilityClassifier
        A new one, fitted on the union.
    X, y : ndarray
        The union (questions without a complete patch are left out).
    """
    lab = np.asarray(labels).astype(np.int64).ravel()
    if lab.size != len(questions):
        raise InputError(f"{lab.size} labels for {len(questions)} questions")
    if not np.all(np.isin(lab, (0, 1))):
        raise InputError("labels must be 0 (traversable) or 1 (untraversable)")
    Xq, ok = question_features(points, questions, classifier.representation, config, patches)
    X = np.vstack([np.asarray(X_train, dtype=float), Xq])
    y = np.concatenate([np.asarray(y_train).astype(np.int64), lab[ok]])
    if incremental and can_update(classifier):
        return copy.deepcopy(classifier).update(Xq, lab[ok]), X, y
    new = replace(classifier, params=dict(classifier.params), scaler_=None, estimator_=None,
                  fitted_params_={})
    return new.fit(X, y), X, y


def can_update(classifier: TraversabilityClassifier) -> bool:
    """Whether a trained classifier takes new labels by an incremental update of its GP
    posterior (:meth:`TraversabilityClassifier.update`, :meth:`terragp.gp.GPClassifier.update`:
    exact or sparse, binary) rather than a refit."""
    est = classifier.estimator_
    return (classifier.method.startswith("gpc") and est is not None
            and callable(getattr(est, "update", None)))
