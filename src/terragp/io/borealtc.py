"""Loader for the BorealTC data set (LaRocque et al. 2024, arXiv:2403.16877, CC0 1.0).

Published layout: ``<root>/<CLASS>/imu_XX.csv`` with columns ``time,wx,wy,wz,ax,ay,az`` (100 Hz,
seconds from the run start, z up, gravity included) and ``<root>/<CLASS>/pro_XX.csv`` with
``time,curL,curR,velL,velR`` (about 6.5 Hz: motor currents and wheel speeds in m/s). A run is one
``imu_XX`` file with its ``pro_XX`` partner.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terragp.errors import LogReadError
from terragp.io._csv import read_numeric_columns
from terragp.logs import ImuSeries
from terragp.motion.features import WINDOW, vibration_windows

__all__ = [
    "IMU_COLUMNS",
    "PRO_COLUMNS",
    "BorealRun",
    "BorealWindows",
    "borealtc_windows",
    "list_borealtc_runs",
    "load_borealtc_imu",
    "load_borealtc_pro",
]

IMU_COLUMNS = ["time", "wx", "wy", "wz", "ax", "ay", "az"]
PRO_COLUMNS = ["time", "curL", "curR", "velL", "velR"]
_RUN = re.compile(r"^imu_(\d+)\.csv(\.gz)?$")


@dataclass(frozen=True)
class BorealRun:
    """One run: its class, id, IMU file and (optional) proprioception file."""

    terrain: str
    run_id: str
    imu_path: Path
    pro_path: Path | None


def list_borealtc_runs(root: str | Path, classes: list[str] | None = None) -> list[BorealRun]:
    """Runs with an IMU file under ``root`` (class folders in upper case, e.g. ``ASPHALT``)."""
    r = Path(root)
    if not r.is_dir():
        raise LogReadError(f"BorealTC folder {r} does not exist; pass the folder holding ASPHALT/, SNOW/, ...")
    dirs = sorted(d for d in r.iterdir() if d.is_dir())
    if classes is not None:
        known = {d.name for d in dirs}
        unknown = [c for c in classes if c not in known]
        if unknown:
            raise LogReadError(f"unknown BorealTC class(es) {unknown}; {r} has {sorted(known)}")
        dirs = [d for d in dirs if d.name in classes]
    runs = []
    for d in dirs:
        for f in sorted(d.iterdir()):
            m = _RUN.match(f.name)
            if not m:
                continue
            pro = d / f"pro_{m.group(1)}.csv"
            runs.append(BorealRun(d.name, f"{d.name}/imu_{m.group(1)}", f, pro if pro.is_file() else None))
    if not runs:
        raise LogReadError(f"no BorealTC IMU runs (<CLASS>/imu_XX.csv) found under {r}")
    return runs


def load_borealtc_imu(path: str | Path) -> ImuSeries:
    """Read ``imu_XX.csv`` into an :class:`ImuSeries` (stamps from ``time`` in seconds)."""
    c = read_numeric_columns(path, IMU_COLUMNS, "a BorealTC IMU run")
    t = c["time"]
    if t.size == 0:
        raise LogReadError(f"{path} holds no samples")
    stamps = np.round(t * 1e9).astype(np.int64)
    return ImuSeries(
        stamp_ns=stamps,
        linear_acceleration=np.column_stack([c["ax"], c["ay"], c["az"]]),
        angular_velocity=np.column_stack([c["wx"], c["wy"], c["wz"]]),
        frame_id="imu_link",
    )


def load_borealtc_pro(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``pro_XX.csv``: ``time`` (s), ``curL``, ``curR`` (A), ``velL``, ``velR`` (m/s)."""
    return read_numeric_columns(path, PRO_COLUMNS, "a BorealTC proprioception run")


@dataclass(frozen=True)
class BorealWindows:
    """Vibration windows of all runs: features (N, 64), labels (N,), run ids (N,), window start
    time in its run (N,)."""

    features: np.ndarray
    labels: np.ndarray
    runs: np.ndarray
    start_time_s: np.ndarray


def borealtc_windows(root: str | Path, window: int = WINDOW, tau_mps: float = 0.1,
                     classes: list[str] | None = None) -> BorealWindows:
    """Cut every run into non-overlapping windows of the vertical acceleration (seed 001, eq. 11).

    Windows whose mean wheel speed ``|velL + velR| / 2`` is below ``tau_mps`` are dropped; a run
    without its ``pro_XX.csv`` keeps all windows (with a warning).
    """
    from terragp._progress import progress

    F, L, G, S = [], [], [], []
    runs = list_borealtc_runs(root, classes)
    for run in progress(runs, "BorealTC runs", total=len(runs)):
        imu = load_borealtc_imu(run.imu_path)
        sp_t = sp = None
        if run.pro_path is not None:
            pro = load_borealtc_pro(run.pro_path)
            sp_t = np.round(pro["time"] * 1e9).astype(np.int64)
            sp = 0.5 * np.abs(pro["velL"] + pro["velR"])
        else:
            warnings.warn(f"{run.run_id}: no pro file, the speed threshold is not applied",
                          UserWarning, stacklevel=2)
        if imu.stamp_ns.size < window:
            continue
        w = vibration_windows(imu, window=window, speed_stamp_ns=sp_t, speed_mps=sp, tau_mps=tau_mps,
                              rate_hz=100.0)
        n = w.features.shape[0]
        F.append(w.features)
        L += [run.terrain] * n
        G += [run.run_id] * n
        S.append(imu.stamp_ns[w.start_index] * 1e-9)
    if not F:
        raise LogReadError(f"no BorealTC window of {window} samples under {root}")
    return BorealWindows(np.vstack(F), np.array(L), np.array(G), np.concatenate(S))
