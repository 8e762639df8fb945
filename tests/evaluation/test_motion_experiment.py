"""The simulated reproduction (evaluation.motion_reproduce) end to end on a tiny problem, and the
real-data protocols (evaluation.borealtc_protocol, drive_protocol) and their errors."""

import json

import pytest

from terragp.errors import LogReadError, OutputExistsError
from terragp.evaluation.borealtc_protocol import evaluate_borealtc
from terragp.evaluation.drive_protocol import evaluate_drive
from terragp.evaluation.motion_reproduce import reproduce_motion

MODEL_KEYS = {"mse_v", "smse_v", "mse_omega", "smse_omega", "msde_10"}


def test_reproduce_tiny(tmp_path):
    out = tmp_path / "rep"
    m = reproduce_motion(out, quick=True, random_state=1, n_cases=60, n_classifier=60)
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
        reproduce_motion(out, quick=True, random_state=1, n_cases=60, n_classifier=60)
    # deterministic for a seed: --force rewrites the same numbers
    again = reproduce_motion(out, quick=True, random_state=1, n_cases=60, n_classifier=60,
                             force=True)
    assert again == m


def test_real_data_folders_missing(tmp_path):
    with pytest.raises(LogReadError, match="does not exist"):
        evaluate_borealtc(tmp_path / "none", tmp_path / "o1")
    with pytest.raises(LogReadError, match="does not exist"):
        evaluate_drive(tmp_path / "none", tmp_path / "o2")


DATA = __import__("pathlib").Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.mark.skipif(not (DATA / "borealtc").is_dir(), reason=f"BorealTC not present at {DATA}")
def test_borealtc_small_run_grouped(tmp_path):
    # issue 9: repeated splits, so the metrics carry sd, recall per class and calibration too
    m = evaluate_borealtc(DATA / "borealtc", tmp_path / "b", n_train=100, random_state=0,
                          n_repeats=1)
    assert {"balanced_accuracy", "balanced_accuracy_sd", "recall", "ece", "log_loss",
            "n_repeats", "confusion", "repeats"} <= set(m)
    assert set(m["balanced_accuracy"]) == {"gpc", "gpc_bayes", "svm", "knn", "knn_bayes", "logreg"}
    assert m["confusion"]["labels"] == ["ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW"]
    assert m["classes_left_out"] == {} and m["n_repeats"] == 1
    # the shared set is logged at 100 Hz: 128 samples are the paper's 1.28 s
    assert m["rate_hz"]["median"] == pytest.approx(100.0, rel=1e-3)
    assert m["window_s"] == pytest.approx(1.28, rel=1e-3)
    # five classes: chance is 0.2; even 100 training windows do clearly better
    assert m["balanced_accuracy"]["gpc"] > 0.3
    report = (tmp_path / "b" / "report.md").read_text()
    assert report.count("run") > 3 and "1.28 s at 100 Hz" in report


@pytest.mark.skipif(not (DATA / "drive").is_dir(), reason=f"DRIVE data not present at {DATA}")
def test_drive_quick_open_loop(tmp_path):
    m = evaluate_drive(DATA / "drive", tmp_path / "d", n_max=60, n_hyper=60, n_restarts=0,
                       repeats=2, random_state=0)
    # issue 9: the hierarchical terrain-aware model, seed 001's per-terrain one (terrain_only),
    # averaged, pooled, kinematic and one model per terrain, each mean and sd over 2 seeds
    models = {"terrain_aware", "terrain_only", "averaged", "pooled", "kinematic", "asphalt",
              "grass"}
    assert set(m) == models | {"n_repeats", "per_run"} and m["n_repeats"] == 2
    for k in models:
        assert MODEL_KEYS | {"msde_10s"} <= set(m[k])
        assert {f"{x}_sd" for x in MODEL_KEYS} <= set(m[k])
        assert m[k]["msde_10"] > 0 and m[k]["msde_10_sd"] >= 0
    assert len(m["per_run"]) >= 2
    report = (tmp_path / "d" / "report.md").read_text()
    assert "Steady-state check" in report and "same command" in report
