"""Vibration features of seed 001, eq. (11): FFT magnitudes of 128 vertical-acceleration samples.

A window of 128 consecutive samples of the vertical acceleration (100 Hz: 1.28 s) is Fourier
transformed and the first 64 magnitudes ``[|fft az_0|, ..., |fft az_63|]`` are the feature
vector (the FFT of a real signal is symmetric, so the first half carries everything). Windows
where the robot is slower than a threshold ``tau`` are not classified: the terrain no longer shows
in the vibration (seed 001, Sec. 4.2).

:func:`borealtc_windows` cuts the runs of the BorealTC data set (read by
:mod:`terragp.io.borealtc`), or of any data set laid out like it, into such windows at the IMU
rate measured from the data (:func:`measured_rate_hz`; 128 samples are 1.28 s at 100 Hz, 2.56 s at
50 Hz), with the paper's features or richer ones (all six IMU axes and the proprioception).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terragp.errors import InputError, LogReadError
from terragp.logs import ImuSeries, PoseSeries

__all__ = [
    "BorealWindows",
    "DEFAULT_TAU_MPS",
    "FEATURE_SETS",
    "N_FEATURES",
    "WINDOW",
    "GapWarning",
    "VibrationWindows",
    "borealtc_windows",
    "check_stamps",
    "fft_features",
    "measured_rate_hz",
    "spectra",
    "speed_from_pose",
    "vibration_windows",
]

WINDOW = 128
N_FEATURES = 64
DEFAULT_TAU_MPS = 0.3


class GapWarning(UserWarning):
    """A time series has a gap: windows across it were dropped."""


def fft_features(windows: np.ndarray, n_features: int = N_FEATURES) -> np.ndarray:
    """FFT magnitudes of vertical-acceleration windows (seed 001, eq. (11)).

    Parameters
    ----------
    windows : ndarray of shape (N, 128) or (128,)
        Vertical acceleration (m/s^2), gravity included or not: the gravity offset only enters
        the zero-frequency term.
    n_features : int
        How many of the first magnitudes to keep (64).

    Returns
    -------
    ndarray of shape (N, n_features) or (n_features,)
    """
    w = np.asarray(windows, dtype=float)
    single = w.ndim == 1
    if single and w.size >= 2 * n_features and math.isfinite(float(w.sum())):
        # one finite window (the streaming pipeline): the same transform without a 2-D view
        return np.abs(np.fft.rfft(w))[:n_features]  # seed 001, eq. (11)
    w2 = np.atleast_2d(w)
    if w2.ndim != 2 or w2.shape[1] < 2 * n_features:
        raise InputError(
            f"a vibration window needs {2 * n_features} samples (seed 001 uses 128 at 100 Hz); got "
            f"windows of {w2.shape[-1]} samples. Collect more samples before classifying."
        )
    if not np.all(np.isfinite(w2)):
        raise InputError(
            "vibration window contains NaN or inf samples; drop or interpolate them first")
    mag = np.abs(np.fft.rfft(w2, axis=1))[:, :n_features]  # seed 001, eq. (11)
    return mag[0] if single else mag


def speed_from_pose(pose: PoseSeries) -> tuple[np.ndarray, np.ndarray]:
    """Planar speed between consecutive poses, for the ``tau`` threshold of the windows.

    Parameters
    ----------
    pose : PoseSeries
        Measured poses (e.g. odometry), stamps strictly increasing.

    Returns
    -------
    stamp_ns : ndarray of shape (T - 1,) of int64
        Midpoints of the intervals between poses.
    speed_mps : ndarray of shape (T - 1,)
        ``|p_{k+1} - p_k| / dt`` in the x-y plane (m/s).

    Raises
    ------
    InputError
        Fewer than two poses, or stamps that do not increase strictly.
    """
    t = np.asarray(pose.stamp_ns, dtype=np.int64)
    if t.size < 2:
        raise InputError(f"a speed needs at least two poses, got {t.size}")
    d = np.diff(t)
    if np.any(d <= 0):
        raise InputError("pose stamps must increase strictly to give a speed")
    p = np.asarray(pose.position, dtype=float)[:, :2]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / (d * 1e-9)
    return t[:-1] + d // 2, v


def check_stamps(stamp_ns: np.ndarray, name: str, rate_hz: float | None = None,
                 gap_factor: float = 1.5) -> np.ndarray:
    """Validate a time axis; return the indices where a gap starts (``dt > gap_factor / rate``).

    Raises :class:`InputError` if stamps go backwards or repeat.
    """
    t = np.asarray(stamp_ns)
    if t.ndim != 1:
        raise InputError(f"{name} stamps must be 1-D, got shape {t.shape}")
    # numpy's stubs type the diff of an int64 array as timedelta64: keep it a plain ndarray
    d: np.ndarray = np.diff(t.astype(np.int64))
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0))
        raise InputError(
            f"{name} timestamps must increase strictly; sample {k + 1} is at {int(t[k + 1])} ns "
            f"after {int(t[k])} ns. Sort the log or drop the duplicated samples."
        )
    if rate_hz is None:
        if d.size == 0:
            return np.zeros(0, dtype=int)
        period = float(np.median(d))
    else:
        period = 1e9 / rate_hz
    return np.flatnonzero(d > gap_factor * period)


@dataclass(frozen=True)
class VibrationWindows:
    """Features of consecutive vibration windows.

    Attributes
    ----------
    features : ndarray of shape (N, 64)
    end_stamp_ns : ndarray of shape (N,)
        Stamp of the last sample of each window (when it becomes available).
    start_index : ndarray of shape (N,)
        Index of the first IMU sample of each window.
    speed_mps : ndarray of shape (N,) or None
        Mean speed over each window, when a speed was given.
    """

    features: np.ndarray
    end_stamp_ns: np.ndarray
    start_index: np.ndarray
    speed_mps: np.ndarray | None = None


def vibration_windows(
    imu: ImuSeries,
    window: int = WINDOW,
    hop: int | None = None,
    speed_stamp_ns: np.ndarray | None = None,
    speed_mps: np.ndarray | None = None,
    tau_mps: float = DEFAULT_TAU_MPS,
    rate_hz: float | None = None,
) -> VibrationWindows:
    """Cut the vertical acceleration of ``imu`` into windows and compute their features.

    Windows never span a gap in the stamps (a :class:`GapWarning` says how many were lost) and,
    when a speed is given, windows whose mean speed is below ``tau_mps`` are omitted (seed 001,
    Sec. 4.2).

    Parameters
    ----------
    imu : ImuSeries
    window : int
        Samples per window (128).
    hop : int, optional
        Step between window starts (default: ``window``, no overlap).
    speed_stamp_ns, speed_mps : ndarray, optional
        A speed signal; interpolated to the IMU stamps.
    tau_mps : float
        Speed threshold.
    rate_hz : float, optional
        Nominal IMU rate for the gap check (default: the median sampling period).
    """
    window = int(window)
    hop = window if hop is None else int(hop)
    if window < 2 * N_FEATURES:
        raise InputError(f"window must be at least {2 * N_FEATURES} samples, got {window}")
    if hop < 1:
        raise InputError(f"hop must be positive, got {hop}")
    t = np.asarray(imu.stamp_ns)
    az = np.asarray(imu.linear_acceleration, dtype=float)
    if az.ndim != 2 or az.shape[1] != 3 or az.shape[0] != t.size:
        raise InputError(f"IMU linear_acceleration must be (T, 3) matching {t.size} stamps, "
                         f"got {az.shape}")
    az = az[:, 2]
    if t.size < window:
        raise InputError(
            f"the IMU series has {t.size} samples, fewer than one window of {window}; record at "
            f"least {window} samples"
        )
    gaps = check_stamps(t, "IMU", rate_hz)
    bad = ~np.isfinite(az)
    # a window is valid if it holds no NaN sample and spans no gap
    breaks = np.zeros(t.size, dtype=int)
    breaks[gaps + 1] = 1
    seg_id = np.cumsum(breaks)
    starts = np.arange(0, t.size - window + 1, hop)
    ends = starts + window - 1
    ok = seg_id[starts] == seg_id[ends]
    n_gap = int(np.sum(~ok))
    if n_gap:
        warnings.warn(
            f"IMU stamps have {gaps.size} gap(s) longer than 1.5 sampling periods; {n_gap} "
            "window(s) spanning them were dropped",
            GapWarning,
            stacklevel=2,
        )
    cs = np.concatenate([[0], np.cumsum(bad)])
    has_nan = (cs[ends + 1] - cs[starts]) > 0
    if np.any(has_nan & ok):
        warnings.warn(
            f"{int(np.sum(has_nan & ok))} window(s) contain NaN samples and were dropped",
            GapWarning,
            stacklevel=2,
        )
    ok &= ~has_nan
    speed = None
    if speed_mps is not None:
        if speed_stamp_ns is None:
            raise InputError("speed_mps needs speed_stamp_ns")
        sp = np.interp(t.astype(float), np.asarray(speed_stamp_ns, dtype=float),
                       np.abs(np.asarray(speed_mps, dtype=float)))
        csp = np.concatenate([[0.0], np.cumsum(sp)])
        speed = (csp[ends + 1] - csp[starts]) / window
        ok &= speed >= tau_mps
        speed = speed[ok]
    starts = starts[ok]
    idx = starts[:, None] + np.arange(window)[None, :]
    feats = fft_features(az[idx]) if starts.size else np.zeros((0, N_FEATURES))
    return VibrationWindows(features=feats, end_stamp_ns=t[starts + window - 1] if starts.size
                            else np.zeros(0, dtype=np.int64), start_index=starts, speed_mps=speed)


def measured_rate_hz(stamp_ns: np.ndarray, name: str = "IMU") -> float:
    """The sampling rate of a series, from its median sampling period (Hz).

    The median ignores gaps and jitter; gaps are then judged against it
    (:func:`check_stamps` with ``rate_hz=None``).

    Raises
    ------
    InputError
        Fewer than two stamps, or stamps that do not increase.
    """
    t = np.asarray(stamp_ns, dtype=np.int64)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"{name}: a sampling rate needs at least two samples, got {t.size}")
    period = float(np.median(np.diff(t)))
    if period <= 0:
        raise InputError(f"{name}: stamps must increase to give a sampling rate")
    return 1e9 / period


def spectra(windows: np.ndarray) -> np.ndarray:
    """Eq. (11) of seed 001 on every channel: the first ``W // 2`` FFT magnitudes of each.

    Parameters
    ----------
    windows : ndarray of shape (N, W, K)
        ``N`` windows of ``W`` samples of ``K`` channels.

    Returns
    -------
    ndarray of shape (N, K * (W // 2))
        Channel by channel: the magnitudes of channel 0, then channel 1, ...
    """
    w = np.asarray(windows, dtype=float)
    if w.ndim != 3 or w.shape[1] < 4:
        raise InputError(f"windows must be (N, W >= 4, K), got {w.shape}")
    half = w.shape[1] // 2
    mag = np.abs(np.fft.rfft(w, axis=1))[:, :half, :]  # seed 001, eq. (11), per channel
    return np.transpose(mag, (0, 2, 1)).reshape(w.shape[0], -1)


#: Feature sets of :func:`borealtc_windows`
FEATURE_SETS = ("seed", "imu6")
_IMU6 = ("wx", "wy", "wz", "ax", "ay", "az")
_PRO = ("curL", "curR", "velL", "velR")


@dataclass(frozen=True)
class BorealWindows:
    """Windows of all runs of a BorealTC-like data set.

    Attributes
    ----------
    features : ndarray of shape (N, D)
    labels, runs : ndarray of shape (N,) of str
        Class and run id (``CLASS/imu_XX``) of each window.
    start_time_s : ndarray of shape (N,)
        Start of each window in its run.
    partitions : ndarray of shape (N,) of str
        The partition of each window (``run#k`` with ``partition_s``, else the run id).
    rate_hz : dict of str to float
        Measured IMU rate of every run that gave windows.
    window : int
        Samples per window.
    feature_set : str
        ``"seed"`` or ``"imu6"``.
    feature_names : tuple of str
        One name per column of ``features``.
    """

    features: np.ndarray
    labels: np.ndarray
    runs: np.ndarray
    start_time_s: np.ndarray
    partitions: np.ndarray
    rate_hz: dict[str, float]
    window: int
    feature_set: str
    feature_names: tuple[str, ...]


def _pro_summary(t: np.ndarray, pro: dict[str, np.ndarray], starts: np.ndarray,
                 window: int) -> np.ndarray:
    """Per window and proprioceptive channel (curL, curR, velL, velR, linearly interpolated to the
    IMU stamps): mean of ``|x|`` and standard deviation; (N, 8)."""
    tp = np.round(pro["time"] * 1e9).astype(float)
    out = []
    for ch in _PRO:
        x = np.interp(t.astype(float), tp, pro[ch])
        c1 = np.concatenate([[0.0], np.cumsum(np.abs(x))])
        c2 = np.concatenate([[0.0], np.cumsum(x)])
        c3 = np.concatenate([[0.0], np.cumsum(x * x)])
        e = starts + window
        m_abs = (c1[e] - c1[starts]) / window
        m = (c2[e] - c2[starts]) / window
        sd = np.sqrt(np.maximum((c3[e] - c3[starts]) / window - m * m, 0.0))
        out += [m_abs, sd]
    return np.column_stack(out)


def borealtc_windows(root: str | Path, window: int = WINDOW, tau_mps: float = 0.1,
                     classes: list[str] | None = None, *, features: str = "seed",
                     window_s: float | None = None, hop_s: float | None = None,
                     partition_s: float | None = None) -> BorealWindows:
    """Cut every run of a BorealTC-like data set into windows and compute their features.

    The IMU rate of every run is measured (median sampling period, :func:`measured_rate_hz`) and
    windows across a gap (a period over 1.5 times the median) or holding a NaN are dropped, as
    are windows whose mean wheel speed ``|velL + velR| / 2`` is below ``tau_mps`` (a run without
    its ``pro_XX.csv`` keeps all windows). One warning per kind of loss, for all runs together.

    Features (``features``):

    * ``"seed"``: seed 001, eq. (11): the first ``window // 2`` FFT magnitudes of the vertical
      acceleration (64 for the paper's 128 samples).
    * ``"imu6"``: the same spectrum of each of the six IMU axes (wx, wy, wz, ax, ay, az:
      ``6 * window // 2`` values) and, when every run has its ``pro_XX.csv``, 8 summaries of the
      motor currents and wheel speeds over the window (mean of ``|x|`` and standard deviation of
      curL, curR, velL, velR, interpolated to the IMU stamps). The pro files run at about 6.5 Hz,
      so a window holds only 8 to 11 of their samples: too few for a spectrum. If some run lacks
      its pro file, the proprioceptive summaries are left out for all (with a warning).

    Parameters
    ----------
    root : str or Path
        One folder per class (any names) with ``imu_XX.csv`` (and ``pro_XX.csv``).
    window : int
        Samples per window (seed 001: 128), unless ``window_s`` is given.
    tau_mps : float
        Speed threshold.
    classes : list of str, optional
        Only these class folders.
    features : {"seed", "imu6"}
    window_s : float, optional
        Window length in seconds instead: ``round(window_s * rate)`` samples at the median of the
        runs' measured rates (the same for all runs, so all feature vectors have one length).
    hop_s : float, optional
        Step between window starts in seconds (per run at its rate; default: ``window``, no
        overlap).
    partition_s : float, optional
        Cut each run into consecutive partitions of this length first (complete ones only) and
        windows inside each (the BorealTC paper's protocol: 5 s partitions, split by partition).

    Raises
    ------
    LogReadError
        A missing folder, an unknown class, unreadable or broken files, or no window at all.
    InputError
        An unknown feature set or a bad window, hop or partition length.
    """
    from terragp._progress import progress
    from terragp.io.borealtc import list_borealtc_runs, load_borealtc_imu, load_borealtc_pro

    if features not in FEATURE_SETS:
        raise InputError(f"unknown feature set {features!r}; use one of {', '.join(FEATURE_SETS)}")
    runs = list_borealtc_runs(root, classes)
    loaded: list[tuple[Any, ImuSeries, float, dict[str, np.ndarray] | None]] = []
    for run in progress(runs, "read runs", total=len(runs)):
        imu = load_borealtc_imu(run.imu_path)
        if imu.stamp_ns.size < 2:
            loaded.append((run, imu, 0.0, None))
            continue
        rate = measured_rate_hz(imu.stamp_ns, str(run.imu_path))
        pro = load_borealtc_pro(run.pro_path) if run.pro_path is not None else None
        loaded.append((run, imu, rate, pro))
    rates = [r for (_, _, r, _) in loaded if r > 0]
    if window_s is not None:
        if not rates:
            raise LogReadError(f"no run under {root} has two IMU samples")
        window = int(round(float(window_s) * float(np.median(rates))))
    window = int(window)
    if window < 4:
        raise InputError(f"a window needs at least 4 samples, got {window}")
    short = [run.run_id for (run, imu, _, _) in loaded if imu.stamp_ns.size < window]
    usable = [x for x in loaded if x[1].stamp_ns.size >= window]
    use_pro = features == "imu6" and bool(usable) and all(p is not None for *_, p in usable)
    no_pro = [run.run_id for (run, *_, p) in usable if p is None]
    if features == "imu6" and no_pro:
        warnings.warn(f"{len(no_pro)} run(s) have no pro file ({', '.join(no_pro[:3])}"
                      f"{', ...' if len(no_pro) > 3 else ''}): the imu6 features leave out the "
                      "motor currents and wheel speeds for all runs", UserWarning, stacklevel=2)
    chans = ("az",) if features == "seed" else _IMU6
    names = tuple(f"{c}_fft{k}" for c in chans for k in range(window // 2))
    if use_pro:
        names += tuple(f"{c}_{s}" for c in _PRO for s in ("mean_abs", "sd"))
    F, L, G, S, Pt = [], [], [], [], []
    rate_of: dict[str, float] = {}
    lost_gap = lost_nan = 0
    for run, imu, rate, pro in usable:
        t = np.asarray(imu.stamp_ns, dtype=np.int64)
        X = np.column_stack([imu.angular_velocity, imu.linear_acceleration])  # wx..az
        X = X[:, 5:6] if features == "seed" else X
        hop = window if hop_s is None else max(1, int(round(float(hop_s) * rate)))
        if partition_s is None:
            starts = np.arange(0, t.size - window + 1, hop)
            part = np.zeros(starts.size, dtype=int)
        else:
            plen = int(round(float(partition_s) * rate))
            if plen < window:
                raise InputError(f"partitions of {partition_s} s ({plen} samples at "
                                 f"{rate:.4g} Hz) are shorter than a window of {window}")
            p0 = np.arange(0, t.size - plen + 1, plen)
            inner = np.arange(0, plen - window + 1, hop)
            starts = (p0[:, None] + inner[None, :]).ravel()
            part = np.repeat(np.arange(p0.size), inner.size)
        if starts.size == 0:
            continue
        gaps = check_stamps(t, str(run.imu_path))  # judged against the median period
        seg = np.cumsum(np.isin(np.arange(t.size), gaps + 1))
        ends = starts + window - 1
        ok = seg[starts] == seg[ends]
        lost_gap += int(np.sum(~ok))
        cs = np.concatenate([[0], np.cumsum(~np.all(np.isfinite(X), axis=1))])
        has_nan = (cs[ends + 1] - cs[starts]) > 0
        lost_nan += int(np.sum(has_nan & ok))
        ok &= ~has_nan
        if pro is not None:
            sp = np.interp(t.astype(float), np.round(pro["time"] * 1e9).astype(float),
                           0.5 * np.abs(pro["velL"] + pro["velR"]))
            csp = np.concatenate([[0.0], np.cumsum(sp)])
            ok &= (csp[ends + 1] - csp[starts]) / window >= tau_mps
        starts, part = starts[ok], part[ok]
        if starts.size == 0:
            continue
        idx = starts[:, None] + np.arange(window)[None, :]
        f = spectra(X[idx])
        if use_pro:
            assert pro is not None
            f = np.hstack([f, _pro_summary(t, pro, starts, window)])
        F.append(f)
        L += [run.terrain] * starts.size
        G += [run.run_id] * starts.size
        S.append((t[starts] - t[0]) * 1e-9)
        Pt += ([run.run_id] * starts.size if partition_s is None
               else [f"{run.run_id}#{k}" for k in part])
        rate_of[run.run_id] = rate
    if short:
        warnings.warn(f"{len(short)} run(s) shorter than one window of {window} samples were "
                      f"skipped: {', '.join(short[:5])}{', ...' if len(short) > 5 else ''}",
                      UserWarning, stacklevel=2)
    if lost_gap or lost_nan:
        warnings.warn(f"{lost_gap} window(s) spanning gaps in the IMU stamps (over 1.5 measured "
                      f"sampling periods) and {lost_nan} holding NaN samples were dropped",
                      GapWarning, stacklevel=2)
    no_speed = [run.run_id for (run, *_, p) in usable if p is None]
    if no_speed:
        warnings.warn(f"{len(no_speed)} run(s) have no pro file, the speed threshold is not "
                      f"applied to them: {', '.join(no_speed[:5])}"
                      f"{', ...' if len(no_speed) > 5 else ''}", UserWarning, stacklevel=2)
    if not F:
        raise LogReadError(f"no window of {window} samples under {root} (runs too short, too "
                           f"slow for the speed threshold {tau_mps} m/s, or broken by gaps)")
    return BorealWindows(np.vstack(F), np.array(L), np.array(G), np.concatenate(S), np.array(Pt),
                         rate_of, window, features, names)
