"""The simulated reproduction end to end on a tiny problem, and the real-data evaluations' errors."""

import json

import pytest

from terragp.errors import LogReadError, OutputExistsError
from terragp.evaluation.motion_experiment import evaluate_borealtc, evaluate_drive, reproduce_motion

MODEL_KEYS = {"mse_v", "smse_v", "mse_omega", "smse_omega", "msde_10"}


def test_reproduce_tiny(tmp_path):
    out = tmp_path / "rep"
    m = reproduce_motion(out, quick=True, seed=1, n_cases=60, n_classifier=60)
    assert set(m) == {"dynamic_gp", "dynamic_svm_knn", "averaged", "field", "grass", "asphalt",
                      "classification"}
    for k in ("dynamic_gp", "dynamic_svm_knn", "averaged", "field", "grass", "asphalt"):
        assert set(m[k]) == MODEL_KEYS
        assert all(v is not None and v >= 0 for v in m[k].values())
    assert set(m["classification"]) == {"accuracy", "per_class", "applied_model_accuracy"}
    assert set(m["classification"]["per_class"]) == {"asphalt", "field", "grass"}
    assert 0 <= m["classification"]["applied_model_accuracy"] <= 1
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk == m
    report = (out / "report.md").read_text()
    assert "Table 1" in report and "Tables 4 and 5" in report and "Simulated data" in report
    for fig in ("fig3_trajectory_ellipses.png", "fig5_trajectories.png", "fig6_classification.png"):
        assert (out / fig).stat().st_size > 1000
        assert fig in report
    with pytest.raises(OutputExistsError, match="--force"):
        reproduce_motion(out, quick=True, seed=1, n_cases=60, n_classifier=60)


def test_real_data_folders_missing(tmp_path):
    with pytest.raises(LogReadError, match="does not exist"):
        evaluate_borealtc(tmp_path / "none", tmp_path / "o1")
    with pytest.raises(LogReadError, match="does not exist"):
        evaluate_drive(tmp_path / "none", tmp_path / "o2")
