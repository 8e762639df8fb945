"""Map scoring in the map's own frame: rigid alignment, per-cell odom -> world, scores,
and a recommendation that never reads the ground truth."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.metrics import average_precision_score, roc_auc_score

from terragp.errors import InputError
from terragp.evaluation import ExperimentConfig, cross_validate
from terragp.evaluation.traversability_mapscore import (
    cell_world_poses,
    ground_truth_map,
    label_evidence,
    map_scores,
    recommend_method,
    rigid_alignment_2d,
)
from terragp.evaluation.traversability_protocol import median_hyperparameters
from terragp.logs import DemonstrationLog, PointCloudFrame, PoseSeries
from terragp.terrain import PatchSet, gestalt_features
from terragp.terrain.gestalt import cell_centres


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_rigid_alignment_recovers_a_known_rotation_and_translation():
    rng = np.random.default_rng(0)
    src = rng.uniform(-20, 20, (200, 2))
    R, t = _rot(0.3), np.array([1.5, -0.7])
    dst = src @ R.T + t + rng.normal(0, 1e-3, src.shape)
    R_hat, t_hat, yaw = rigid_alignment_2d(src, dst)
    assert yaw == pytest.approx(0.3, abs=1e-4)
    np.testing.assert_allclose(R_hat, R, atol=1e-4)
    np.testing.assert_allclose(t_hat, t, atol=2e-3)
    # a reflection never comes out: det(R) = +1 even for mirrored points
    assert np.linalg.det(rigid_alignment_2d(src, src * [1, -1])[0]) == pytest.approx(1.0)
    with pytest.raises(InputError, match="rigid alignment needs"):
        rigid_alignment_2d(src[:1], dst[:1])


def _log(theta: float, t: np.ndarray, n: int = 40) -> DemonstrationLog:
    """A straight drive whose odometry is the truth moved rigidly: world = R(theta) odom + t."""
    stamps = np.arange(n, dtype=np.int64) * 100_000_000
    g = np.stack([np.linspace(0, 8, n), np.linspace(0, 3, n), np.zeros(n)], 1)
    phi = np.full(n, 0.35)
    Rt = _rot(theta)
    o = np.zeros_like(g)
    o[:, :2] = (g[:, :2] - t) @ Rt  # R^T (g - t)
    psi = phi - theta
    truth = PoseSeries(stamps, g, Rotation.from_euler("z", phi[:, None]).as_quat())
    odom = PoseSeries(stamps, o, Rotation.from_euler("z", psi[:, None]).as_quat())
    rng = np.random.default_rng(1)
    clouds = [PointCloudFrame(int(s), np.column_stack([rng.uniform(0.5, 4, 300),
                                                       rng.uniform(-2, 2, 300),
                                                       rng.normal(0, 0.01, 300)]), "base_link")
              for s in stamps]
    return DemonstrationLog(clouds, odom, None, np.zeros(0, np.int64), np.eye(4), truth, {})


def test_cells_come_back_to_the_world_through_the_trajectory():
    theta, t = 0.08, np.array([0.4, -0.25])
    log = _log(theta, t)
    xs, ys = np.arange(-2, 12, 0.5) + 0.25, np.arange(-4, 8, 0.5) + 0.25
    cf = cell_world_poses(log, xs, ys, 0.5)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    want = np.stack([X.ravel(), Y.ravel()], 1) @ _rot(theta).T + t
    own = cf.n_points.ravel() > 0
    assert 0.2 < own.mean() < 1.0  # some cells from their clouds, the rest from the fallback
    np.testing.assert_allclose(cf.x_m.ravel(), want[:, 0], atol=1e-9)  # both exact here
    np.testing.assert_allclose(cf.y_m.ravel(), want[:, 1], atol=1e-9)
    np.testing.assert_allclose(cf.yaw_offset_rad, theta, atol=1e-9)
    assert cf.rigid["yaw_rad"] == pytest.approx(theta, abs=1e-9)
    assert cf.rigid["rms_m"] < 1e-9


class _HalfPlane:
    """Ground truth: untraversable where world x > 5 m (any heading)."""

    def assess(self, x, y, yaw):
        return SimpleNamespace(traversable=np.asarray(x) <= 5.0)


def test_ground_truth_map_in_odom_undoes_the_offset_and_world_does_not():
    theta, t = 0.0, np.array([1.0, 0.0])  # the odometry sits 1 m behind the world in x
    log = _log(theta, t)
    xs, ys = np.arange(0, 10, 0.5) + 0.25, np.arange(-1, 5, 0.5) + 0.25
    gt_odom, info = ground_truth_map(_HalfPlane(), log, xs, ys, 0.5, frame="odom")
    gt_world, _ = ground_truth_map(_HalfPlane(), log, xs, ys, 0.5, frame="world")
    gt_rigid, _ = ground_truth_map(_HalfPlane(), log, xs, ys, 0.5, frame="rigid")
    X = np.meshgrid(xs, ys, indexing="ij")[0]
    np.testing.assert_array_equal(gt_odom, X + 1.0 > 5.0)
    np.testing.assert_array_equal(gt_rigid, X + 1.0 > 5.0)
    np.testing.assert_array_equal(gt_world, X > 5.0)
    assert info["shift_median_m"] == pytest.approx(1.0)
    with pytest.raises(InputError, match="unknown frame"):
        ground_truth_map(_HalfPlane(), log, xs, ys, 0.5, frame="map")
    no_truth = DemonstrationLog(log.clouds, log.odometry, None, log.button_stamps_ns, np.eye(4))
    with pytest.raises(InputError, match="no true poses"):
        ground_truth_map(_HalfPlane(), no_truth, xs, ys, 0.5)


class _SlopeAlongX:
    """Ground truth: untraversable only when the robot faces +-x (|cos yaw| > 0.9)."""

    def assess(self, x, y, yaw):
        return SimpleNamespace(traversable=np.abs(np.cos(np.asarray(yaw))) <= 0.9)


def test_ground_truth_at_several_headings_is_untraversable_at_any_of_them():
    log = _log(0.0, np.zeros(2))
    xs, ys = np.arange(0, 4, 0.5) + 0.25, np.arange(0, 4, 0.5) + 0.25
    facing_y, _ = ground_truth_map(_SlopeAlongX(), log, xs, ys, 0.5, heading_rad=np.pi / 2,
                                   frame="world")
    assert not facing_y.any()
    worst, info = ground_truth_map(_SlopeAlongX(), log, xs, ys, 0.5, heading_rad=np.pi / 2,
                                   frame="world",
                                   headings_rad=np.pi / 2 + np.arange(8) * np.pi / 4)
    assert worst.all() and info["n_headings"] == 8


def test_map_scores_keys_ranges_and_closed_forms():
    rng = np.random.default_rng(3)
    gt = rng.random((30, 20)) < 0.2
    p = np.clip(0.7 * gt + rng.normal(0.15, 0.15, gt.shape), 0, 1)
    p[:5] = np.nan  # unseen cells
    s = map_scores(p, gt)
    ok = np.isfinite(p)
    assert s["coverage"] == pytest.approx(ok.mean())
    assert s["roc_auc_vs_ground_truth"] == pytest.approx(roc_auc_score(gt[ok], p[ok]))
    assert s["average_precision_vs_ground_truth"] == pytest.approx(
        average_precision_score(gt[ok], p[ok]))
    assert s["brier_vs_ground_truth"] == pytest.approx(np.mean((p[ok] - gt[ok]) ** 2))
    assert s["median_p_untraversable_at_untraversable"] == pytest.approx(
        np.median(p[ok & gt]))
    assert s["median_p_untraversable_at_traversable"] == pytest.approx(np.median(p[ok & ~gt]))
    for k in ("roc_auc_vs_ground_truth", "average_precision_vs_ground_truth",
              "brier_vs_ground_truth", "coverage"):
        assert 0.0 <= s[k] <= 1.0
    one_class = map_scores(p, np.zeros_like(gt))
    assert np.isnan(one_class["roc_auc_vs_ground_truth"])
    with pytest.raises(InputError, match="differ in shape"):
        map_scores(p, gt[:3])


def _synthetic(n=300, n_pos=40, seed=0) -> PatchSet:
    rng = np.random.default_rng(seed)
    u, _ = cell_centres(5, 0.25)
    H = rng.normal(0, 0.02, (n, 25))
    H[:n_pos] += rng.uniform(0.4, 0.9, n_pos)[:, None] * u[None, :]
    y = np.zeros(n, dtype=bool)
    y[:n_pos] = True
    z = np.zeros(n)
    return PatchSet(H, gestalt_features(H), y, np.arange(n, dtype=np.int64), np.zeros((n, 3)), z,
                    y.astype(np.int8), np.where(y, 0, -1), z, np.full(n, 100),
                    y.astype(np.int8))


CFG = ExperimentConfig(
    max_train=150, n_select=100,
    gpc_grid={"theta1": [1.0], "theta2": [0.3], "theta3": [3.0], "theta4": [1.0]},
    svm_grid={"C": [10.0], "gamma_factor": [1.0]},
    heuristic_quantiles=(0.9, 0.97), lml_folds=0)


def test_recommendation_never_reads_the_ground_truth():
    ps = _synthetic()
    cv = cross_validate(ps, CFG, random_state=0, show_progress=False)
    best, scores = recommend_method(cv["per_method"])
    assert best in CFG.methods and best.endswith("_robust")  # noise-aware candidates only
    cand = [m for m in scores if scores[m]["candidate"]]
    assert sorted(cand) == sorted(m for m in CFG.methods if m.endswith("_robust"))
    assert scores[best]["validation_label_log_loss"] == min(
        scores[m]["validation_label_log_loss"] for m in cand)
    # without a noise-aware method every method is a candidate
    paper = {m: r for m, r in cv["per_method"].items() if not m.endswith("_robust")}
    best_p, scores_p = recommend_method(paper)
    assert all(v["candidate"] for v in scores_p.values())
    assert scores_p[best_p]["validation_label_log_loss"] == min(
        v["validation_log_loss"] for v in scores_p.values())
    # a robust method's label probability is eps/2 + (1 - eps) p
    m = cand[0]
    y, p = np.asarray(cv["per_method"][m]["y"]), np.asarray(cv["per_method"][m]["p"])
    q = np.clip(0.05 + 0.9 * p, 1e-6, 1 - 1e-6)
    np.testing.assert_allclose(scores[m]["validation_label_log_loss"],
                               -np.mean(y * np.log(q) + (1 - y) * np.log(1 - q)))
    # permute the ground truth (and flip it): the protocol's predictions and the choice stay
    rng = np.random.default_rng(5)
    for gt in (rng.permutation(ps.gt_untraversable), 1 - ps.gt_untraversable):
        ps2 = PatchSet(**{**ps.__dict__, "gt_untraversable": gt.astype(np.int8)})
        cv2 = cross_validate(ps2, CFG, random_state=0, show_progress=False)
        assert recommend_method(cv2["per_method"]) == (best, scores)
    with pytest.raises(InputError, match="no method"):
        recommend_method({})


def test_label_evidence_counts_what_the_labels_say_at_hazards():
    xs = ys = np.arange(4) + 0.5
    gt = np.zeros((4, 4), bool)
    gt[3, :] = True  # the column x = 3.5 is a hazard
    p = np.full((4, 4), 0.1)
    p[3, :] = 0.5
    patch_xy = np.array([[3.5, 0.5], [3.5, 0.6], [0.5, 0.5]])
    ev = label_evidence(patch_xy, np.array([1, 0, 0]), np.array([1, 1, 0]), xs, ys, p, gt,
                        radius_m=0.3)
    assert ev["truly_untraversable_patches"] == 2
    assert ev["share_of_them_labelled_untraversable"] == 0.5
    assert ev["share_of_untraversable_labels_truly_so"] == 1.0
    assert ev["share_hazard_cells_with_labels_nearby"] == 0.25
    assert ev["label_untraversable_share_near_hazard_cells"] == 0.5
    assert ev["median_p_hazard_cells_with_labels"] == 0.5


def test_median_hyperparameters_geometric_arithmetic_and_mode():
    per_fold = [{"C": 1.0, "eps": 0.0, "kind": "a"}, {"C": 100.0, "eps": 0.2, "kind": "b"},
                {"C": 10.0, "eps": 0.1, "kind": "b"}]
    med = median_hyperparameters(per_fold)
    assert med == {"C": pytest.approx(10.0), "eps": pytest.approx(0.1), "kind": "b"}


def test_map_caption_states_the_heading_rule():
    from terragp.evaluation.traversability_plots import _heading_rule
    from terragp.terrain.maps import TraversabilityMap

    x = np.arange(3.0)
    P = np.zeros((8, 3, 3))
    every = TraversabilityMap(x, x, P[0], P[0], 0.0, probability_per_heading=P,
                              headings_rad=np.arange(8) * np.pi / 4)
    assert "worst of 8 headings" in _heading_rule(every)
    assert "every 45 deg" in _heading_rule(every)
    one = TraversabilityMap(x, x, P[0], P[0], np.pi / 2)
    assert _heading_rule(one).startswith("one heading per cell, 90 deg")


def test_recommendation_judges_the_worst_heading_when_turned_patches_were_predicted():
    rng = np.random.default_rng(3)
    y = (rng.random(400) < 0.3).astype(int)
    p_good = np.where(y == 1, 0.8, 0.1)  # both score the same at the labelled heading
    steady = np.stack([p_good, p_good, p_good])  # the same at every heading
    swinging = np.stack([p_good, np.where(y == 0, 0.9, 0.8), p_good])  # unsafe when turned
    swinging[1, :5] = np.nan  # a turned patch that was incomplete is left out
    per = {"a_robust": {"y": y, "p": p_good, "p_headings": swinging},
           "b_robust": {"y": y, "p": p_good, "p_headings": steady}}
    best, scores = recommend_method(per, {"a_robust": 0.1, "b_robust": 0.1})
    assert best == "b_robust"
    assert scores["a_robust"]["worst_heading"] and scores["b_robust"]["worst_heading"]
    own = scores["a_robust"]["validation_label_log_loss_own_heading"]
    assert own == pytest.approx(scores["b_robust"]["validation_label_log_loss_own_heading"])
    assert scores["b_robust"]["validation_label_log_loss"] == pytest.approx(own)
    assert scores["a_robust"]["validation_label_log_loss"] > own + 0.5
    # without turned predictions the two tie and the name breaks the tie
    plain = {m: {"y": r["y"], "p": r["p"]} for m, r in per.items()}
    assert recommend_method(plain, {"a_robust": 0.1, "b_robust": 0.1})[0] == "a_robust"
    with pytest.raises(InputError, match="p_headings has shape"):
        recommend_method({"a_robust": {"y": y, "p": p_good, "p_headings": steady[:, :10]}})


def test_protocol_predicts_the_turned_test_patches_with_the_folds_models():
    ps = _synthetic()
    rng = np.random.default_rng(1)
    turned = np.stack([ps.heights, ps.heights[:, ::-1], ps.heights + rng.normal(0, 0.01,
                                                                               ps.heights.shape)])
    turned[1, :3] = np.nan  # incomplete when turned
    ps2 = PatchSet(**{**ps.__dict__, "heights_at_headings": turned})
    cfg = dataclasses.replace(CFG, methods=("gpc_height_robust", "svm_gestalt"))
    cv = cross_validate(ps2, cfg, random_state=0, show_progress=False)
    for m in cfg.methods:
        r = cv["per_method"][m]
        ph = r["p_headings"]
        assert ph.shape == (3, len(ps))
        np.testing.assert_allclose(ph[0], r["p"], atol=1e-12)  # heading 0 is the patch itself
        idx = np.concatenate([np.asarray(f) for f in cv["folds"]])
        assert np.all(np.isnan(ph[1][np.isin(idx, [0, 1, 2])]))
        assert np.all(np.isfinite(ph[1][~np.isin(idx, [0, 1, 2])]))
    # a set without turned patches gives none, and the same p
    cv1 = cross_validate(ps, cfg, random_state=0, show_progress=False)
    assert "p_headings" not in cv1["per_method"]["svm_gestalt"]
    np.testing.assert_allclose(cv1["per_method"]["svm_gestalt"]["p"],
                               cv["per_method"]["svm_gestalt"]["p"])
