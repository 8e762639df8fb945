"""`terragp motion evaluate-borealtc` on data sets it was not written for (issue 9, items 1, 2, 6):
another IMU rate, other class names, a class with one run, runs without pro files, broken files;
repeated splits with mean and sd, recall per class, calibration; the BorealTC paper's protocol."""

import json
from pathlib import Path

import numpy as np
import pytest

from terragp.cli import main
from terragp.errors import InputError
from terragp.evaluation.borealtc_protocol import evaluate_borealtc
from terragp.io.borealtc import write_synthetic_borealtc

METHODS = {"gpc", "gpc_bayes", "svm", "knn", "knn_bayes", "logreg"}


@pytest.fixture(scope="module")
def set50(tmp_path_factory) -> Path:
    """50 Hz, terrain names BorealTC does not have, MOSS with a single run, one run without its
    pro file."""
    root = tmp_path_factory.mktemp("syn") / "set50"
    return write_synthetic_borealtc(root, {"GRAVEL": 3, "MUD": 3, "MOSS": 1, "ROCK": 3},
                                    rate_hz=50.0, duration_s=16.0, without_pro=["MUD/imu_01"],
                                    random_state=3)


def test_cli_on_a_50_hz_set_with_a_single_run_class(set50, tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["motion", "evaluate-borealtc", str(set50), "--out", str(out), "--quick",
               "--repeats", "2", "--seed", "4"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "Traceback" not in cap.err
    assert "class MOSS left out" in cap.err  # named, not an error
    assert "MUD/imu_01" in cap.err  # the run without its pro file: no speed threshold
    assert "2 repeat(s), 128-sample windows = 2.56 s" in cap.out
    m = json.loads((out / "metrics.json").read_text())
    assert m["classes"] == ["GRAVEL", "MUD", "ROCK"]
    assert set(m["classes_left_out"]) == {"MOSS"}
    assert m["rate_hz"]["median"] == pytest.approx(50.0)
    assert m["window_s"] == pytest.approx(2.56)
    assert m["n_repeats"] == 2 and len(m["repeats"]) == 2
    assert [r["seed"] for r in m["repeats"]] == [4, 5]
    for key in ("balanced_accuracy", "balanced_accuracy_sd", "accuracy", "ece", "log_loss",
                "recall"):
        assert set(m[key]) == METHODS, key
    for k in METHODS:
        mean = np.mean([r["balanced_accuracy"][k] for r in m["repeats"]])
        assert m["balanced_accuracy"][k] == pytest.approx(mean)
        assert m["balanced_accuracy_sd"][k] == pytest.approx(
            np.std([r["balanced_accuracy"][k] for r in m["repeats"]], ddof=1))
        assert set(m["recall"][k]) == set(m["classes"])
        assert 0 <= m["ece"][k] <= 1 and m["log_loss"][k] > 0
        summed = np.sum([r["confusion"][k] for r in m["repeats"]], axis=0)
        np.testing.assert_array_equal(m["confusion"][k], summed)
        assert summed.sum() == sum(r["n_test_windows"] for r in m["repeats"])
    # three learnable synthetic terrains: the raw GP is far above chance (1/3)
    assert m["balanced_accuracy"]["gpc"] > 0.6
    report = (out / "report.md").read_text()
    assert "128 samples = 2.56 s at 50 Hz" in report and "MOSS left out" in report
    assert "mean +- sd over 2 repeat(s)" in report
    for fig in ("confusion.png", "reliability.png"):
        assert (out / fig).stat().st_size > 1000 and fig in report
    # the same seed gives the same numbers
    again = evaluate_borealtc(set50, tmp_path / "o2", random_state=4, quick=True, n_repeats=2)
    assert again["balanced_accuracy"] == m["balanced_accuracy"]


def test_imu6_and_the_borealtc_protocol(set50, tmp_path):
    with pytest.warns(UserWarning, match="leave out the motor currents"):
        m = evaluate_borealtc(set50, tmp_path / "a", quick=True, n_repeats=1, features="imu6")
    assert m["n_features"] == 6 * 64  # a run lacks its pro file: IMU spectra only
    # the paper's protocol: 1.7 s windows (85 samples at 50 Hz) in 5 s partitions, 5 folds
    m = evaluate_borealtc(set50, tmp_path / "b", quick=True, n_repeats=2, protocol="borealtc")
    assert m["window_samples"] == 85 and m["n_features"] == 42
    assert set(m["balanced_accuracy"]) == METHODS - {"gpc_bayes", "knn_bayes"}
    assert "MOSS" in m["classes_left_out"]  # one 16 s run: 3 partitions of 5 s, fewer than 5 folds
    assert "93.96" in (tmp_path / "b" / "report.md").read_text()


def test_imu6_with_pro_files(tmp_path):
    root = write_synthetic_borealtc(tmp_path / "s", {"A": 2, "B": 2}, rate_hz=100.0,
                                    duration_s=8.0, random_state=1)
    m = evaluate_borealtc(root, tmp_path / "o", quick=True, n_repeats=1, features="imu6")
    assert m["n_features"] == 6 * 64 + 8 and m["rate_hz"]["median"] == pytest.approx(100.0)
    assert m["window_s"] == pytest.approx(1.28)


def _gone(p: Path) -> bool:
    return not p.exists()


def test_bad_inputs_are_one_line_errors_with_nothing_written(set50, tmp_path, capsys):
    # fewer than two classes with enough runs
    one = write_synthetic_borealtc(tmp_path / "one", {"A": 3, "B": 1}, rate_hz=50.0,
                                   duration_s=12.0)
    out = tmp_path / "o1"
    assert main(["motion", "evaluate-borealtc", str(one), "--out", str(out), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "fewer than two classes" in err and "B (1 run" in err and "Traceback" not in err
    assert _gone(out)
    # stamps that go backwards: the file is named
    bad = write_synthetic_borealtc(tmp_path / "bad", {"A": 2, "B": 2}, rate_hz=50.0,
                                   duration_s=8.0)
    f = bad / "B" / "imu_01.csv"
    lines = f.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o2"
    assert main(["motion", "evaluate-borealtc", str(bad), "--out", str(out), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("terragp: error: ") and "imu_01.csv" in err[-1]
    assert "increase strictly" in err[-1] and _gone(out)
    # an existing report is not overwritten without --force
    out = tmp_path / "o3"
    out.mkdir()
    (out / "report.md").write_text("old")
    assert main(["motion", "evaluate-borealtc", str(set50), "--out", str(out), "--quick"]) == 2
    assert "--force" in capsys.readouterr().err and (out / "report.md").read_text() == "old"
    with pytest.raises(InputError, match="at most 5 folds"):
        evaluate_borealtc(set50, tmp_path / "o4", n_repeats=6, protocol="borealtc")
    with pytest.raises(InputError, match="unknown feature set"):
        evaluate_borealtc(set50, tmp_path / "o4", features="fft")
    assert _gone(tmp_path / "o4")


def test_runs_at_different_rates_are_reported(tmp_path):
    write_synthetic_borealtc(tmp_path / "x", {"A": 2}, rate_hz=50.0, duration_s=16.0)
    write_synthetic_borealtc(tmp_path / "y", {"B": 2}, rate_hz=100.0, duration_s=8.0)
    root = tmp_path / "mixed"
    root.mkdir()
    (tmp_path / "x" / "A").rename(root / "A")
    (tmp_path / "y" / "B").rename(root / "B")
    m = evaluate_borealtc(root, tmp_path / "o", quick=True, n_repeats=1)
    assert m["rate_hz"]["min"] == pytest.approx(50.0) and m["rate_hz"]["max"] == pytest.approx(100)
    report = (tmp_path / "o" / "report.md").read_text()
    assert "per run 50 to 100 Hz" in report and "the window lasts 1.28 to 2.56 s" in report
