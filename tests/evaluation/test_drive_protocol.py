"""The DRIVE protocol on small synthetic DRIVE folders (issue 9): repeated training seeds,
``--test`` folders, any terrain set, the optional steady-state table, nothing half-written."""

import gzip
import json

import numpy as np
import pytest

from terragp.cli import main
from terragp.errors import InputError, LogReadError
from terragp.evaluation import drive_protocol as D
from terragp.io.drive import RUN_COLUMNS

SMALL = {"n_max": 60, "n_hyper": 60, "n_restarts": 0}


def _write_run(path, gain, seed, duration_s=15.0):
    """A 20 Hz DRIVE run: piecewise-constant commands, a first-order lag to ``gain`` times the
    command, the pose integrated from it; every row in the calibration protocol."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * 20)
    t = np.arange(n) * 0.05
    step = (t // 2.0).astype(int)
    cv = rng.uniform(0.3, 1.5, step.max() + 1)[step]
    cw = rng.uniform(-0.8, 0.8, step.max() + 1)[step]
    v = np.zeros(n)
    w = np.zeros(n)
    x = np.zeros(n)
    y = np.zeros(n)
    th = np.zeros(n)
    for i in range(1, n):
        v[i] = v[i - 1] + 0.3 * (gain * cv[i - 1] - v[i - 1])
        w[i] = w[i - 1] + 0.3 * (0.5 * gain * cw[i - 1] - w[i - 1])
        th[i] = th[i - 1] + w[i] * 0.05
        x[i] = x[i - 1] + v[i] * 0.05 * np.cos(th[i])
        y[i] = y[i - 1] + v[i] * 0.05 * np.sin(th[i])
    cols = {"ros_time": (1_000_000_000 + t * 1e9).astype(np.int64), "cmd_vel_x": cv,
            "cmd_vel_omega": cw, "icp_index": np.arange(1, n + 1) // 2 + 1,
            "icp_pos_x": x, "icp_pos_y": y, "icp_pos_z": np.zeros(n),
            "icp_quat_x": np.zeros(n), "icp_quat_y": np.zeros(n),
            "icp_quat_z": np.sin(th / 2), "icp_quat_w": np.cos(th / 2),
            "imu_x": np.zeros(n), "imu_y": np.zeros(n), "imu_z": w,
            "imu_acceleration_x": np.zeros(n), "imu_acceleration_y": np.zeros(n),
            "imu_acceleration_z": np.full(n, 9.81),
            "meas_left_vel": v - 0.55 * w, "meas_right_vel": v + 0.55 * w}
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [*RUN_COLUMNS, "meas_left_vel", "meas_right_vel"]
    with gzip.open(path, "wt") as fh:
        fh.write(",".join([*names, "calib_state"]) + "\n")
        for i in range(n):
            fh.write(",".join(str(cols[c][i]) for c in names) + ",calib\n")


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    train = root / "train"
    _write_run(train / "runs" / "warthog_wheels_grass_a.csv.gz", 0.7, 1)
    _write_run(train / "runs" / "warthog_wheels_grass_b.csv.gz", 0.7, 2)
    _write_run(train / "runs" / "warthog_wheels_grass_c.csv.gz", 0.7, 3)
    _write_run(train / "runs" / "warthog_wheels_asphalt_a.csv.gz", 0.9, 4, duration_s=25.0)
    test = root / "test"
    _write_run(test / "runs" / "warthog_wheels_grass_d.csv.gz", 0.7, 5)
    _write_run(test / "runs" / "warthog_wheels_gravel_a.csv.gz", 0.3, 6)
    return train, test


def test_run_grouped_repeats(folders, tmp_path):
    train, _ = folders
    out = tmp_path / "o"
    m = D.evaluate_drive(train, out, repeats=2, **SMALL)
    assert m["n_repeats"] == 2
    models = [k for k in m if k not in ("n_repeats", "per_run")]
    assert models == ["terrain_aware", "terrain_only", "averaged", "pooled", "kinematic",
                      "asphalt", "grass"]
    for k in models:
        assert set(m[k]) == ({*D.METRICS, *(f"{x}_sd" for x in D.METRICS)}
                             | {"msde_10_per_seed"})
        assert len(m[k]["msde_10_per_seed"]) == 2
        assert m[k]["msde_10"] == pytest.approx(np.mean(m[k]["msde_10_per_seed"]))
        assert m[k]["msde_10_sd"] == pytest.approx(np.std(m[k]["msde_10_per_seed"], ddof=1))
    assert m["kinematic"]["msde_10_sd"] == 0.0  # nothing is fitted
    # one grass run of three held out whole (min(2, 3 - 1) = 2 of them), the asphalt run split
    names = list(m["per_run"])
    assert sum("grass" in n for n in {n.split(" #")[0] for n in names}) == 2
    assert any("asphalt_a" in n and "last part" in n for n in names)
    assert json.loads((out / "metrics.json").read_text()) == m
    report = (out / "report.md").read_text()
    assert "steady-state table (steady_state_all_terrain.csv.gz) is missing" in report
    assert "+-" in report and "2 training seed(s)" in report
    assert (out / "figures" / "trajectories_0.png").stat().st_size > 1000


def test_test_folder_and_a_terrain_without_training_runs(folders, tmp_path):
    train, test = folders
    with pytest.warns(UserWarning, match="'gravel' has 0 training cases"):
        m = D.evaluate_drive(train, tmp_path / "o", repeats=1, test_dir=test, **SMALL)
    runs = m["per_run"]
    assert sorted({n.split(" #")[0] for n in runs}) == ["warthog_wheels_grass_d",
                                                       "warthog_wheels_gravel_a"]
    gravel = next(v for n, v in runs.items() if "gravel" in n)
    # no gravel data: the terrain-aware model is the pooled model there
    for k in D.METRICS:
        assert gravel["terrain_aware"][k] == pytest.approx(gravel["pooled"][k], rel=1e-12)
    report = (tmp_path / "o" / "report.md").read_text()
    assert "predicted with the pooled model" in report and "held-out runs from" in report


def test_bad_inputs_leave_nothing(folders, tmp_path, monkeypatch):
    train, _ = folders
    with pytest.raises(InputError, match="repeats must be at least 1"):
        D.evaluate_drive(train, tmp_path / "o", repeats=0)
    with pytest.raises(InputError, match="unknown velocity kernel"):
        D.evaluate_drive(train, tmp_path / "o", kernel="rbf")
    with pytest.raises(LogReadError, match="no DRIVE runs found"):
        D.evaluate_drive(train, tmp_path / "o", test_dir=tmp_path)
    assert not (tmp_path / "o").exists()

    from terragp.evaluation import motion_plots

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(motion_plots, "plot_trajectories", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        D.evaluate_drive(train, tmp_path / "o", repeats=1, **SMALL)
    assert not (tmp_path / "o").exists()  # staged: nothing half-written


def test_cli_repeats_and_test(folders, tmp_path, capsys):
    train, test = folders
    out = tmp_path / "cli"
    # trained on the small folder, scored on the larger one
    assert main(["motion", "evaluate-drive", str(test), "--test", str(train), "--repeats", "1",
                 "--quick", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 training seeds" in text and "terrain_aware: MSDE_10" in text
    assert (out / "metrics.json").is_file()
    with pytest.raises(SystemExit) as exc:
        main(["motion", "evaluate-drive", str(train), "--repeats", "0", "--out",
              str(tmp_path / "x")])
    assert exc.value.code == 2
    assert "--repeats: must be between 1 and 100" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
