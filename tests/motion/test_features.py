"""Vibration features (seed 001, eq. 11) and their bad-input handling; the BorealTC windows."""

from pathlib import Path

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.logs import ImuSeries, PoseSeries
from terragp.motion.features import (
    GapWarning,
    borealtc_windows,
    fft_features,
    speed_from_pose,
    vibration_windows,
)

BOREALTC = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "borealtc"


def _imu(n, rate=100.0, az=None):
    t = (np.arange(n) * 1e9 / rate).astype(np.int64)
    a = np.zeros((n, 3))
    a[:, 2] = 9.81 if az is None else az
    return ImuSeries(t, a, np.zeros((n, 3)))


def test_fft_features_of_a_sinusoid():
    k = 10  # 10 cycles per 128 samples
    w = 9.81 + np.sin(2 * np.pi * k * np.arange(128) / 128)
    f = fft_features(w)
    assert f.shape == (64,)
    assert np.argmax(f[1:]) + 1 == k
    assert f[k] == pytest.approx(64.0)  # |FFT| of a unit sine: N / 2
    assert f[0] == pytest.approx(9.81 * 128)


def test_one_window_equals_its_row_of_a_batch():
    # the 1-D path (the streaming pipeline's) against the 2-D one, to the bit
    rng = np.random.default_rng(3)
    W = 9.81 + rng.normal(0, 2.0, (5, 128))
    B = fft_features(W)
    for i in range(5):
        assert np.array_equal(fft_features(W[i]), B[i])
    w = W[0].copy()
    w[7] = np.inf
    with pytest.raises(InputError, match="NaN or inf"):
        fft_features(w)
    w = np.full(128, 1e307)  # finite samples whose sum overflows: the 2-D path checks them
    assert np.array_equal(fft_features(w), fft_features(w[None])[0], equal_nan=True)


def test_windows_and_speed_threshold():
    n = 128 * 6
    imu = _imu(n, az=9.81 + np.random.default_rng(0).normal(0, 0.1, n))
    w = vibration_windows(imu)
    assert w.features.shape == (6, 64)
    # the robot is slow in the first half: those windows are omitted (tau)
    speed = np.where(np.arange(n) < n // 2, 0.05, 1.0)
    w = vibration_windows(imu, speed_stamp_ns=imu.stamp_ns, speed_mps=speed, tau_mps=0.3)
    assert w.features.shape[0] == 3
    assert np.all(w.speed_mps >= 0.3)


def test_short_window_is_refused():
    with pytest.raises(InputError, match="needs 128 samples"):
        fft_features(np.zeros(100))
    with pytest.raises(InputError, match="fewer than one window of 128"):
        vibration_windows(_imu(100))


def test_nan_samples():
    with pytest.raises(InputError, match="NaN"):
        fft_features(np.full(128, np.nan))
    az = np.full(128 * 3, 9.81)
    az[130] = np.nan
    with pytest.warns(GapWarning, match="NaN"):
        w = vibration_windows(_imu(az.size, az=az))
    assert w.features.shape[0] == 2  # the window holding the NaN is dropped


def test_timestamps_backwards_and_gaps():
    imu = _imu(128 * 3)
    t = imu.stamp_ns.copy()
    t[200] = t[198]
    with pytest.raises(InputError, match="increase strictly"):
        vibration_windows(ImuSeries(t, imu.linear_acceleration, imu.angular_velocity))
    t = imu.stamp_ns.copy()
    t[200:] += 500_000_000  # a 0.5 s gap inside the second window
    with pytest.warns(GapWarning, match="gap"):
        w = vibration_windows(ImuSeries(t, imu.linear_acceleration, imu.angular_velocity))
    assert w.features.shape[0] == 2


def test_speed_from_pose():
    t = np.array([0, 10, 30], dtype=np.int64) * 10**8  # 0, 1, 3 s
    pos = np.array([[0.0, 0.0, 5.0], [3.0, 4.0, 0.0], [3.0, 4.0, 0.0]])
    st, v = speed_from_pose(PoseSeries(t, pos, np.tile([0.0, 0, 0, 1], (3, 1))))
    np.testing.assert_array_equal(st, [5 * 10**8, 20 * 10**8])  # interval midpoints
    np.testing.assert_allclose(v, [5.0, 0.0])  # planar: z is ignored
    with pytest.raises(InputError, match="at least two poses"):
        speed_from_pose(PoseSeries(t[:1], pos[:1], np.array([[0.0, 0, 0, 1]])))


@pytest.mark.skipif(not BOREALTC.is_dir(), reason=f"BorealTC not present at {BOREALTC}")
def test_borealtc_windows_of_real_runs():
    W = borealtc_windows(BOREALTC, classes=["ASPHALT"])
    assert W.features.shape[1] == 64
    assert set(W.labels.tolist()) == {"ASPHALT"}
    assert len(set(W.runs.tolist())) >= 2


def test_borealtc_windows_of_a_small_synthetic_tree(tmp_path):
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


def test_measured_rate_and_spectra():
    from terragp.motion.features import measured_rate_hz, spectra

    t = (np.arange(300) * 2e7).astype(np.int64)  # 50 Hz
    t[100:] += 10**9  # one gap: the median period ignores it
    assert measured_rate_hz(t) == pytest.approx(50.0)
    with pytest.raises(InputError, match="at least two samples"):
        measured_rate_hz(t[:1])
    rng = np.random.default_rng(1)
    w = rng.normal(size=(3, 128, 2))
    S = spectra(w)
    assert S.shape == (3, 128)  # 2 channels x 64 magnitudes, channel by channel
    np.testing.assert_allclose(S[:, :64], fft_features(w[:, :, 0]))
    np.testing.assert_allclose(S[:, 64:], fft_features(w[:, :, 1]))


def _tree(root, rate, n, classes=("A", "B"), runs=2, pro=True):
    rng = np.random.default_rng(0)
    for c in classes:
        (root / c).mkdir(parents=True)
        for r in range(runs):
            t = np.arange(n) / rate
            rows = np.column_stack([t, rng.normal(0, 0.1, (n, 5)), 9.81 + rng.normal(0, 0.1, n)])
            np.savetxt(root / c / f"imu_0{r}.csv", rows, delimiter=",",
                       header="time,wx,wy,wz,ax,ay,az", comments="")
            if pro:
                tp = np.arange(0, n / rate, 1 / 6.5)
                v = np.where(tp < 3.0, 0.0, 0.5)  # standing still for the first 3 s
                rows = np.column_stack([tp, 2 + 0 * tp, 3 + 0 * tp, v, v])
                np.savetxt(root / c / f"pro_0{r}.csv", rows, delimiter=",",
                           header="time,curL,curR,velL,velR", comments="")


def test_borealtc_windows_at_50_hz_measure_the_rate(tmp_path):
    # issue 9: a 50 Hz set made every window a "gap" against a hard-coded 100 Hz
    _tree(tmp_path, 50.0, 128 * 4)
    W = borealtc_windows(tmp_path)
    assert W.rate_hz == {k: pytest.approx(50.0) for k in ("A/imu_00", "A/imu_01", "B/imu_00",
                                                           "B/imu_01")}
    # 4 windows of 2.56 s per run, the first dropped (standing still: slower than tau)
    assert W.features.shape == (4 * 3, 64) and W.window == 128
    np.testing.assert_allclose(np.unique(W.start_time_s), [2.56, 5.12, 7.68])
    np.testing.assert_array_equal(W.partitions, W.runs)
    # all six axes and the proprioception summaries
    W6 = borealtc_windows(tmp_path, features="imu6")
    assert W6.features.shape == (12, 6 * 64 + 8) and len(W6.feature_names) == 6 * 64 + 8
    np.testing.assert_allclose(W6.features[:, 5 * 64:6 * 64], W.features)  # az block = seed
    pro = W6.features[:, 6 * 64:]
    np.testing.assert_allclose(pro[:, [0, 2]], [[2.0, 3.0]] * 12, atol=1e-9)  # mean |cur|
    np.testing.assert_allclose(pro[:, [1, 3]], 0.0, atol=1e-6)  # constant currents: sd 0
    moving = W6.start_time_s > 3.0  # after the start: 0.5 m/s throughout the window
    np.testing.assert_allclose(pro[moving][:, [4, 5, 6, 7]], [[0.5, 0.0, 0.5, 0.0]] * 8,
                               atol=1e-6)
    ramp = pro[~moving][:, 4]  # the window where it sets off: between 0 and 0.5, with an sd
    assert np.all((ramp > 0.1) & (ramp < 0.5)) and np.all(pro[~moving][:, 5] > 0.1)
    with pytest.raises(InputError, match="unknown feature set"):
        borealtc_windows(tmp_path, features="fft")


def test_borealtc_windows_in_partitions_and_seconds(tmp_path):
    _tree(tmp_path, 50.0, 50 * 16, pro=False)  # 16 s runs, no pro files
    with pytest.warns(UserWarning, match="no pro file"):
        W = borealtc_windows(tmp_path, window_s=1.7, hop_s=0.5, partition_s=5.0)
    assert W.window == 85  # 1.7 s at the measured 50 Hz
    # 3 complete 5 s partitions per run, windows at 0, 0.5, ..., 3.0 s inside each (7)
    assert W.features.shape == (4 * 3 * 7, 42)
    assert len(set(W.partitions.tolist())) == 12
    part0 = W.start_time_s[W.partitions == "A/imu_00#1"]
    np.testing.assert_allclose(part0, 5.0 + 0.5 * np.arange(7))


def test_borealtc_windows_drop_gaps_at_the_measured_rate(tmp_path):
    _tree(tmp_path, 50.0, 128 * 4, runs=1, pro=False)
    f = tmp_path / "A" / "imu_00.csv"
    rows = np.loadtxt(f, delimiter=",", skiprows=1)
    rows[200:, 0] += 0.5  # a 0.5 s gap inside the second window
    np.savetxt(f, rows, delimiter=",", header="time,wx,wy,wz,ax,ay,az", comments="")
    with pytest.warns(GapWarning, match="1 window"):
        W = borealtc_windows(tmp_path)
    assert np.sum(W.runs == "A/imu_00") == 3 and np.sum(W.runs == "B/imu_00") == 4


def test_borealtc_windows_with_runs_at_different_rates(tmp_path):
    _tree(tmp_path / "a", 50.0, 128 * 3, classes=("A",), runs=1, pro=False)
    _tree(tmp_path / "b", 200.0, 128 * 3, classes=("B",), runs=1, pro=False)
    (tmp_path / "a" / "A").rename(tmp_path / "A")
    (tmp_path / "b" / "B").rename(tmp_path / "B")
    with pytest.warns(UserWarning, match="no pro file"):
        W = borealtc_windows(tmp_path)
    assert W.rate_hz == {"A/imu_00": pytest.approx(50.0), "B/imu_00": pytest.approx(200.0)}
    # 128 samples each: 2.56 s in the 50 Hz run, 0.64 s in the 200 Hz run
    np.testing.assert_allclose(W.start_time_s[W.runs == "A/imu_00"], [0.0, 2.56, 5.12])
    np.testing.assert_allclose(W.start_time_s[W.runs == "B/imu_00"], [0.0, 0.64, 1.28])
