"""Asking for help (terragp.terrain.ask): scores, ranking and the refit with answers."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.terrain import TraversabilityMap, extract_patches, gestalt_features
from terragp.terrain.ask import (
    QUESTION_FIELDS,
    add_answers,
    question_scores,
    questions_from_map,
)
from terragp.terrain.classifiers import TraversabilityClassifier
from terragp.terrain.gestalt import cell_centres
from terragp.terrain.uncertainty import normalized_entropy


def _map(p: np.ndarray) -> TraversabilityMap:
    """A 1 m grid over x, y in 0..9 with p (K, nx, ny)."""
    xs = ys = np.arange(10, dtype=float)
    with warnings.catch_warnings():  # all-NaN cells stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        worst, best = np.nanmax(p, axis=0), np.nanmin(p, axis=0)
    hd = 2 * np.pi * np.arange(p.shape[0]) / p.shape[0]
    return TraversabilityMap(xs, ys, worst, normalized_entropy(worst), 0.0,
                             probability_best=best,
                             probability_per_heading=p, headings_rad=hd)


PATH = np.stack([np.arange(10.0), np.zeros(10)], axis=1)  # along y = 0


def test_weights_decrease_with_distance_and_score_is_entropy_times_weight():
    y = np.array([0.0, 0.5, 1.0, 2.0, 4.0, 8.0])
    s = question_scores(np.full(6, 4.0), y, np.full(6, 0.3), PATH, length_scale_m=2.0)
    assert np.all(np.diff(s["weight"]) < 0) and s["weight"][0] == pytest.approx(1.0)
    np.testing.assert_allclose(s["weight"], np.exp(-0.5 * (y / 2.0) ** 2))
    np.testing.assert_allclose(s["score"], s["entropy"] * s["weight"])
    np.testing.assert_allclose(s["distance_to_path_m"], y)
    with pytest.raises(InputError, match="length_scale_m"):
        question_scores(np.zeros(1), np.zeros(1), np.zeros(1), PATH, length_scale_m=0.0)


def test_questions_are_sorted_and_the_uncertain_pose_near_the_path_comes_first():
    p = np.full((2, 10, 10), 0.02)
    p[1, 6, 1] = 0.5  # most uncertain, 1 m from the path, at the second heading
    p[0, 3, 8] = 0.5  # as uncertain, 8 m from the path
    p[0, 2, 0] = 0.2  # on the path, less uncertain
    p[:, 9, 9] = np.nan  # no prediction: no question
    qs = questions_from_map(_map(p), PATH, n=200)
    assert set(qs[0]) == set(QUESTION_FIELDS)
    assert (qs[0]["ix"], qs[0]["iy"], qs[0]["heading_index"]) == (6, 1, 1)
    assert qs[0]["yaw_rad"] == pytest.approx(np.pi) and qs[0]["entropy"] == pytest.approx(1.0)
    assert (qs[1]["ix"], qs[1]["iy"]) == (2, 0)
    scores = [q["score"] for q in qs]
    assert scores == sorted(scores, reverse=True)
    assert len(qs) == 99  # one question per cell with a prediction
    assert len({(q["ix"], q["iy"]) for q in qs}) == 99
    assert len(questions_from_map(_map(p), PATH, n=3)) == 3
    with pytest.raises(InputError, match="n=0"):
        questions_from_map(_map(p), PATH, n=0)


def _ground(slope: float) -> np.ndarray:
    """A plane z = slope * x, 5 cm point spacing, over -3..3 m."""
    g = np.arange(-3.0, 3.0, 0.05)
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), slope * X.ravel()], axis=1)


def test_answers_grow_the_training_set_and_move_the_prediction_toward_the_answer():
    rng = np.random.default_rng(0)
    u, _ = cell_centres(5, 0.25)
    n, n_pos = 160, 40
    H = rng.normal(0, 0.02, (n, 25))
    H[:n_pos] += rng.uniform(0.4, 0.9, n_pos)[:, None] * u[None, :]
    y = (np.arange(n) < n_pos).astype(np.int64)
    G = gestalt_features(H)
    clf = TraversabilityClassifier("gpc_gestalt", {"theta1": 1.0, "theta2": 0.3,
                                                   "theta3": 3.0, "theta4": 1.0}).fit(G, y)
    pts = _ground(0.3)  # between the classes' slopes: the model is unsure
    q = [{"x_m": 0.3, "y_m": -0.2, "yaw_rad": 0.7}]
    h, _ = extract_patches(pts, np.array([[0.3, -0.2, 0.0]]), np.array([0.7]))
    xq = gestalt_features(h)
    p0 = clf.predict_proba(xq)[0]
    assert 0.01 < p0 < 0.9
    new, X2, y2 = add_answers(clf, G, y, pts, q * 3, np.ones(3, dtype=int))
    assert X2.shape == (n + 3, 3) and y2.sum() == y.sum() + 3
    assert new is not clf and clf.predict_proba(xq)[0] == p0  # the old model is unchanged
    assert new.predict_proba(xq)[0] > p0 + 0.05
    with pytest.raises(InputError, match="labels"):
        add_answers(clf, G, y, pts, q, np.array([2]))
    with pytest.raises(InputError, match="2 labels for 1 questions"):
        add_answers(clf, G, y, pts, q, np.array([1, 0]))
