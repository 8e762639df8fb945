"""BorealTC loader: the real published files, and clear errors on broken ones."""

from pathlib import Path

import numpy as np
import pytest

from terragp.errors import LogReadError
from terragp.io.borealtc import (
    list_borealtc_runs,
    load_borealtc_imu,
    load_borealtc_pro,
    load_borealtc_speed,
)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "borealtc"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"BorealTC not present at {DATA}")


@needs_data
def test_real_runs():
    runs = list_borealtc_runs(DATA)
    classes = sorted({r.terrain for r in runs})
    assert classes == ["ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW"]  # MIXED has no IMU
    imu = load_borealtc_imu(runs[0].imu_path)
    d = np.diff(imu.stamp_ns)
    assert np.median(d) == pytest.approx(1e7, rel=0.01)  # 100 Hz
    assert 9.0 < np.median(imu.linear_acceleration[:, 2]) < 10.6  # z up, gravity included
    pro = load_borealtc_pro(runs[0].pro_path)
    assert set(pro) == {"time", "curL", "curR", "velL", "velR"}
    t, speed = load_borealtc_speed(runs[0].pro_path)
    np.testing.assert_array_equal(t, np.round(pro["time"] * 1e9).astype(np.int64))
    np.testing.assert_allclose(speed, 0.5 * np.abs(pro["velL"] + pro["velR"]))


def _write(p: Path, text: str) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_missing_columns_and_files(tmp_path):
    bad = _write(tmp_path / "GRAVEL" / "imu_00.csv", "time,wx,wy,wz,ax,ay\n0,0,0,0,0,0\n")
    with pytest.raises(LogReadError, match=r"lacks column\(s\) \['az'\]"):
        load_borealtc_imu(bad)
    with pytest.raises(LogReadError, match="does not exist"):
        load_borealtc_imu(tmp_path / "nope.csv")
    with pytest.raises(LogReadError, match="does not exist"):
        list_borealtc_runs(tmp_path / "nowhere")
    with pytest.raises(LogReadError, match=r"unknown BorealTC class\(es\) \['SAND'\]"):
        list_borealtc_runs(tmp_path, classes=["SAND"])
    empty = _write(tmp_path / "EMPTY" / "imu_00.csv", "")
    with pytest.raises(LogReadError, match="empty"):
        load_borealtc_imu(empty)
    ragged = _write(tmp_path / "R" / "imu_00.csv", "time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,x,9.8\n")
    with pytest.raises(LogReadError, match="non-numeric"):
        load_borealtc_imu(ragged)


def test_time_must_increase_and_hidden_folders_are_skipped(tmp_path):
    f = _write(tmp_path / "MUD" / "imu_00.csv",
               "time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.02,0,0,0,0,0,9.8\n0.02,0,0,0,0,0,9.8\n")
    with pytest.raises(LogReadError, match=r"imu_00.csv: time must increase strictly; row 3"):
        load_borealtc_imu(f)
    p = _write(tmp_path / "MUD" / "pro_00.csv", "time,curL,curR,velL,velR\n1,0,0,0,0\n0,0,0,0,0\n")
    with pytest.raises(LogReadError, match="pro_00.csv: time must increase"):
        load_borealtc_pro(p)
    _write(tmp_path / ".cache" / "imu_00.csv", "junk")
    runs = list_borealtc_runs(tmp_path)
    assert [(r.terrain, r.run_id) for r in runs] == [("MUD", "MUD/imu_00")]


def test_synthetic_set_has_the_layout_and_rate(tmp_path):
    from terragp.errors import OutputExistsError
    from terragp.io.borealtc import write_synthetic_borealtc

    root = write_synthetic_borealtc(tmp_path / "s", {"GRAVEL": 2, "MOSS": 1}, rate_hz=50.0,
                                    duration_s=4.0, without_pro=["GRAVEL/imu_01"])
    runs = list_borealtc_runs(root)
    assert [(r.run_id, r.pro_path is not None) for r in runs] == [
        ("GRAVEL/imu_00", True), ("GRAVEL/imu_01", False), ("MOSS/imu_00", True)]
    imu = load_borealtc_imu(runs[0].imu_path)
    assert imu.stamp_ns.size == 200 and np.median(np.diff(imu.stamp_ns)) == pytest.approx(2e7)
    t, speed = load_borealtc_speed(runs[0].pro_path)
    assert np.all(speed[t < 1e9] == 0) and np.all(speed[t > 1e9] > 0.2)
    with pytest.raises(OutputExistsError, match="--force"):
        write_synthetic_borealtc(root, {"GRAVEL": 2})
