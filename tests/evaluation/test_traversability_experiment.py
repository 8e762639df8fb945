"""Seed 000's protocol on a synthetic patch set, and the whole reproduction on a tiny run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terragp.errors import InputError, OutputExistsError
from terragp.evaluation import ExperimentConfig, cross_validate, reproduce_traversability
from terragp.terrain import PatchSet, gestalt_features
from terragp.terrain.classifiers import METHODS, TraversabilityClassifier
from terragp.terrain.gestalt import cell_centres

TINY = ExperimentConfig(
    max_train=150, n_select=100,
    gpc_grid={"theta1": [1.0], "theta2": [0.3], "theta3": [3.0], "theta4": [1.0, 3.0]},
    svm_grid={"C": [10.0], "gamma_factor": [1.0]},
    heuristic_quantiles=(0.9, 0.97), lml_folds=1, lml_maxiter=3, map_resolution_m=1.0)


def _synthetic(n=300, n_pos=40, seed=0) -> PatchSet:
    rng = np.random.default_rng(seed)
    u, _ = cell_centres(5, 0.25)
    H = rng.normal(0, 0.02, (n, 25))
    slope = rng.uniform(0.4, 0.9, n_pos)
    H[:n_pos] += slope[:, None] * u[None, :]  # steep patches are the untraversable ones
    y = np.zeros(n, dtype=bool)
    y[:n_pos] = True
    z = np.zeros(n)
    return PatchSet(H, gestalt_features(H), y, np.arange(n, dtype=np.int64), np.zeros((n, 3)), z,
                    y.astype(np.int8), np.where(y, 0, -1), z, np.full(n, 100),
                    y.astype(np.int8))


def test_protocol_tests_every_patch_once_and_records_selection():
    ps = _synthetic()
    cv = cross_validate(ps, TINY, random_state=0, show_progress=False)
    for m in METHODS:
        r = cv["per_method"][m]
        assert len(r["folds"]) == 10
        assert r["y"].size == len(ps)  # the test folds partition the set
        assert sorted(np.bincount(r["fold_id"]).tolist())[0] >= 29
        assert all("params" in f and f["train_s"] >= 0 for f in r["folds"])
    assert np.mean([f["roc_auc"] for f in cv["per_method"]["gpc_height"]["folds"]]) > 0.9
    lml = cv["lml"]["gpc_height"]
    assert {row["guard"] for row in lml} == {True, False}
    guarded = [row for row in lml if row["guard"]][0]
    assert guarded["theta4"] >= guarded["theta4_floor"] * 0.999


def test_too_few_untraversable_patches_for_ten_folds():
    with pytest.raises(InputError, match="stratified folds need at least"):
        cross_validate(_synthetic(n=100, n_pos=5), TINY, show_progress=False)


def test_unknown_method_names():
    with pytest.raises(InputError, match="unknown method 'gpc_lidar'"):
        ExperimentConfig(methods=("gpc_lidar",))
    with pytest.raises(InputError, match="unknown method"):
        TraversabilityClassifier("svm", {})
    with pytest.raises(InputError, match="unknown representation"):
        _synthetic().features("colour")


def test_classifier_needs_both_classes():
    ps = _synthetic()
    with pytest.raises(InputError, match="both traversable and untraversable"):
        TraversabilityClassifier("svm_height", {"C": 1.0, "gamma": 0.1}).fit(
            ps.heights[50:], ps.y[50:])


FAST = ExperimentConfig(
    max_train=150, n_select=100,
    gpc_grid={"theta1": [1.0], "theta2": [0.3], "theta3": [3.0], "theta4": [1.0]},
    svm_grid={"C": [10.0], "gamma_factor": [1.0]},
    heuristic_quantiles=(0.9, 0.97), lml_folds=0, map_resolution_m=1.0)


def test_quick_reproduction_end_to_end(tmp_path):
    out = tmp_path / "rep"
    m = reproduce_traversability(out, quick=True, random_state=1, config=FAST)
    saved = json.loads((out / "metrics.json").read_text())
    for k in METHODS:
        for key in ("roc_auc", "average_precision", "median_entropy_correct",
                    "median_entropy_wrong", "train_s", "predict_s"):
            assert key in saved[k]
        assert 0.0 <= saved[k]["roc_auc"] <= 1.0
        assert saved[k]["selection"].startswith("grid")
    assert saved["n_patches"] == m["n_patches"] > 300
    assert 0 < saved["n_untraversable"] < saved["n_patches"]
    assert set(saved["timings_s"]) >= {"simulate", "patches", "cross_validation", "map", "total"}
    mp = saved["map"]
    keys = ("roc_auc_vs_ground_truth", "average_precision_vs_ground_truth",
            "brier_vs_ground_truth", "median_p_untraversable_at_untraversable",
            "median_p_untraversable_at_traversable", "coverage")
    assert set(mp["per_method"]) == set(METHODS)  # every method's map is drawn and scored
    for k in METHODS:
        r = mp["per_method"][k]
        for key in keys:
            assert 0.0 <= r[key] <= 1.0, (k, key)
        assert set(r["roc_auc_vs_ground_truth_by_frame"]) == {"odom", "rigid", "world"}
        assert r["validation_log_loss"] > 0
    cand = [k for k in METHODS if mp["per_method"][k]["candidate"]]
    assert sorted(cand) == sorted(k for k in METHODS if k.endswith("_robust"))
    best = min(cand, key=lambda k: mp["per_method"][k]["validation_label_log_loss"])
    assert mp["method"] == best  # the recommendation is the validation criterion's choice
    for key in keys:
        assert mp[key] == mp["per_method"][best][key]
    assert "log loss" in mp["recommended_by"] and mp["frames"]["odom"]["shift_max_m"] >= 0
    report = (out / "report.md").read_text()
    for f in ("fig9a_roc.png", "fig9b_pr.png", "fig9c_rejection.png", "fig10_entropy.png",
              "map.png", "map_reliability.png", "maps_per_method.png"):
        assert (out / f).stat().st_size > 1000
        assert f"({f})" in report
    assert "differs from the paper" in report
    ask = saved["ask_for_help"]  # issue 10 item 4: map ROC AUC after answered / random questions
    assert ask["n_questions"] == [0, 10, 20, 50] and ask["method"] == mp["method"]
    assert len(ask["answered"]) == len(ask["random"]) == 4
    assert ask["answered"][0] == ask["random"][0] == mp["roc_auc_vs_ground_truth"]
    assert all(0.0 <= v <= 1.0 for v in ask["answered"] + ask["random"])
    assert (out / "ask_for_help.png").stat().st_size > 1000 and "Asking for help" in report
    with pytest.raises(OutputExistsError, match="--force"):
        reproduce_traversability(out, quick=True, random_state=1, config=FAST)


def test_lml_guard_holds_the_length_scale_and_reports_it():
    from terragp.terrain.selection import select_lml

    ps = _synthetic()
    sel = np.arange(0, 300, 3)
    cfg = ExperimentConfig(lml_maxiter=5, lml_theta4_floor=100.0)  # a floor far up
    out = select_lml("gpc_height", ps.heights, ps.y, sel, cfg, random_state=0, guard=True)
    assert out["theta4_floor"] == pytest.approx(100.0 * out["median_sq_dist"])
    assert out["theta4"] >= out["theta4_floor"] * 0.999
    assert out["guard_active"] == (out["theta4"] <= 1.02 * out["theta4_floor"])
    free = select_lml("gpc_height", ps.heights, ps.y, sel, cfg, random_state=0, guard=False)
    assert not free["guard_active"] and free["theta4_floor"] == 1e-6


def test_protocol_is_deterministic_for_a_seed():
    ps = _synthetic(seed=2)
    cfg = ExperimentConfig(max_train=150, n_select=100,
                           methods=("svm_gestalt", "heuristic_gestalt"),
                           svm_grid={"C": [1.0, 10.0], "gamma_factor": [1.0]},
                           heuristic_quantiles=(0.9, 0.97), lml_folds=0)
    a = cross_validate(ps, cfg, random_state=4, show_progress=False)
    b = cross_validate(ps, cfg, random_state=4, show_progress=False)
    for m in cfg.methods:
        np.testing.assert_array_equal(a["per_method"][m]["p"], b["per_method"][m]["p"])
