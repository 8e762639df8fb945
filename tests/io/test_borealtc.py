"""BorealTC loader: the real published files, and clear errors on broken ones."""

from pathlib import Path

import numpy as np
import pytest

from terragp.errors import LogReadError
from terragp.io.borealtc import (
    borealtc_windows,
    list_borealtc_runs,
    load_borealtc_imu,
    load_borealtc_pro,
)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "borealtc"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"BorealTC not present at {DATA}")


@needs_data
def test_real_runs_and_windows():
    runs = list_borealtc_runs(DATA)
    classes = sorted({r.terrain for r in runs})
    assert classes == ["ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW"]  # MIXED has no IMU
    imu = load_borealtc_imu(runs[0].imu_path)
    d = np.diff(imu.stamp_ns)
    assert np.median(d) == pytest.approx(1e7, rel=0.01)  # 100 Hz
    assert 9.0 < np.median(imu.linear_acceleration[:, 2]) < 10.6  # z up, gravity included
    pro = load_borealtc_pro(runs[0].pro_path)
    assert set(pro) == {"time", "curL", "curR", "velL", "velR"}
    W = borealtc_windows(DATA, classes=["ASPHALT"])
    assert W.features.shape[1] == 64
    assert set(W.labels.tolist()) == {"ASPHALT"}
    assert len(set(W.runs.tolist())) >= 2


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


def test_small_synthetic_tree(tmp_path):
    rng = np.random.default_rng(0)
    for c in ("A", "B"):
        (tmp_path / c).mkdir()
        for r in range(2):
            t = np.arange(600) * 0.01
            rows = np.column_stack([t, np.zeros((600, 5)), 9.81 + rng.normal(0, 0.1, 600)])
            np.savetxt(tmp_path / c / f"imu_0{r}.csv", rows, delimiter=",",
                       header="time,wx,wy,wz,ax,ay,az", comments="")
    with pytest.warns(UserWarning, match="no pro file"):
        W = borealtc_windows(tmp_path)
    assert W.features.shape == (4 * 4, 64)
    assert sorted(set(W.runs.tolist())) == ["A/imu_00", "A/imu_01", "B/imu_00", "B/imu_01"]
