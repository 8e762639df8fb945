"""Loader for the BorealTC data set (LaRocque et al. 2024, arXiv:2403.16877, CC0 1.0), and of
any data set laid out like it.

Published layout: ``<root>/<CLASS>/imu_XX.csv`` with columns ``time,wx,wy,wz,ax,ay,az`` (100 Hz in
BorealTC, seconds from the run start, z up, gravity included) and ``<root>/<CLASS>/pro_XX.csv``
with ``time,curL,curR,velL,velR`` (about 6.5 Hz: motor currents and wheel speeds in m/s). A run is
one ``imu_XX`` file with its ``pro_XX`` partner (optional). Class folders may have any name; the
IMU rate is whatever the files hold (:func:`terragp.motion.features.measured_rate_hz`).

This module reads the files and nothing else: the vibration windows of every run (features,
labels, run ids) are cut by :func:`terragp.motion.features.borealtc_windows`.
:func:`write_synthetic_borealtc` writes a small data set of that layout (any rate, any class
names, runs without pro files) for tests and checks.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terragp._rng import RNGLike, as_generator
from terragp.errors import InputError, LogReadError
from terragp.io._csv import read_numeric_columns
from terragp.logs import ImuSeries

__all__ = [
    "IMU_COLUMNS",
    "PRO_COLUMNS",
    "BorealRun",
    "list_borealtc_runs",
    "load_borealtc_imu",
    "load_borealtc_pro",
    "load_borealtc_speed",
    "write_synthetic_borealtc",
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
    """Runs with an IMU file under ``root``: one folder per class (any name, e.g. ``ASPHALT``;
    hidden folders are skipped), holding ``imu_XX.csv`` and optionally ``pro_XX.csv``."""
    r = Path(root)
    if not r.is_dir():
        raise LogReadError(f"BorealTC folder {r} does not exist; pass the folder holding one "
                           "folder per terrain class (ASPHALT/, SNOW/, ...)")
    dirs = sorted(d for d in r.iterdir() if d.is_dir() and not d.name.startswith("."))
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
            runs.append(BorealRun(d.name, f"{d.name}/imu_{m.group(1)}", f,
                                  pro if pro.is_file() else None))
    if not runs:
        raise LogReadError(f"no BorealTC IMU runs (<CLASS>/imu_XX.csv) found under {r}")
    return runs


def _time_axis(t: np.ndarray, path: str | Path) -> np.ndarray:
    """``time`` (s) as int64 ns, refused unless finite and strictly increasing."""
    if t.size == 0:
        raise LogReadError(f"{path} holds no samples")
    if not np.all(np.isfinite(t)):
        raise LogReadError(f"{path}: the time column holds NaN or inf")
    stamps = np.round(t * 1e9).astype(np.int64)
    d = np.diff(stamps)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0)) + 1
        raise LogReadError(f"{path}: time must increase strictly; row {k + 1} is at {t[k]} s "
                           f"after {t[k - 1]} s")
    return stamps


def load_borealtc_imu(path: str | Path) -> ImuSeries:
    """Read ``imu_XX.csv`` into an :class:`ImuSeries` (stamps from ``time`` in seconds)."""
    c = read_numeric_columns(path, IMU_COLUMNS, "a BorealTC IMU run")
    stamps = _time_axis(c["time"], path)
    return ImuSeries(
        stamp_ns=stamps,
        linear_acceleration=np.column_stack([c["ax"], c["ay"], c["az"]]),
        angular_velocity=np.column_stack([c["wx"], c["wy"], c["wz"]]),
        frame_id="imu_link",
    )


def load_borealtc_pro(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``pro_XX.csv``: ``time`` (s), ``curL``, ``curR`` (A), ``velL``, ``velR`` (m/s).

    Raises :class:`LogReadError` for a missing column or a time column that is empty, not finite
    or not strictly increasing."""
    c = read_numeric_columns(path, PRO_COLUMNS, "a BorealTC proprioception run")
    _time_axis(c["time"], path)
    return c


def load_borealtc_speed(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The mean wheel speed of a ``pro_XX.csv``: ``|velL + velR| / 2`` (m/s) with its stamps.

    Returns
    -------
    stamp_ns : ndarray of shape (T,) of int64
        From ``time`` in seconds, as the IMU stamps of :func:`load_borealtc_imu`.
    speed_mps : ndarray of shape (T,)
    """
    pro = load_borealtc_pro(path)
    return np.round(pro["time"] * 1e9).astype(np.int64), 0.5 * np.abs(pro["velL"] + pro["velR"])


def write_synthetic_borealtc(root: str | Path, runs: Mapping[str, int], *, rate_hz: float = 50.0,
                             duration_s: float = 20.0, pro_rate_hz: float = 6.5,
                             without_pro: Sequence[str] = (), random_state: RNGLike = 0,
                             force: bool = False) -> Path:
    """Write a small synthetic data set in the BorealTC layout (for tests and checks).

    Class ``k`` (in sorted order of the names) vibrates at ``(0.06 + 0.07 k) * rate_hz`` in the
    vertical acceleration and has class-dependent noise on all six IMU axes and a class-dependent
    motor current, each run with its own amplitude (so that runs of one class differ, as real
    runs do). The robot stands still for the first second of every run (wheel speed 0: windows
    there fall under the speed threshold).

    Parameters
    ----------
    root : str or Path
        Output folder; gets ``<CLASS>/imu_XX.csv`` and ``<CLASS>/pro_XX.csv`` (written whole or
        not at all, :func:`terragp._outdir.staged_output_dir`).
    runs : mapping of str to int
        Runs per class name (a class with one run is allowed).
    rate_hz : float
        IMU rate.
    duration_s : float
        Length of every run.
    pro_rate_hz : float
        Rate of the ``pro_XX.csv`` files.
    without_pro : sequence of str
        Run ids (``"CLASS/imu_XX"``) written without their ``pro_XX.csv``.
    random_state : int, numpy Generator or None
    force : bool
        Replace class folders of a previous call.

    Returns
    -------
    Path
        ``root``.
    """
    from terragp._outdir import staged_output_dir

    if not runs or any(int(n) < 1 for n in runs.values()):
        raise InputError(f"runs must give at least one run per class, got {dict(runs)}")
    if rate_hz <= 0 or duration_s <= 0 or pro_rate_hz <= 0:
        raise InputError("rate_hz, duration_s and pro_rate_hz must be positive")
    gen = as_generator(random_state)
    skip = set(without_pro)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    tp = np.arange(int(round(duration_s * pro_rate_hz))) / pro_rate_hz
    with staged_output_dir(root, list(runs), force=force, what="a synthetic BorealTC set") as st:
        for k, name in enumerate(sorted(runs)):
            (st / name).mkdir()
            f = (0.06 + 0.07 * k) * rate_hz
            for r in range(int(runs[name])):
                amp = (0.4 + 0.15 * k) * gen.uniform(0.6, 1.4)
                noise = (0.15 + 0.05 * k) * gen.uniform(0.7, 1.3, 6)
                sig = gen.normal(0.0, 1.0, (n, 6)) * noise
                sig[:, 5] += 9.81 + amp * np.sin(2 * np.pi * f * t + gen.uniform(0, 2 * np.pi))
                cols = np.column_stack([t, sig])
                np.savetxt(st / name / f"imu_{r:02d}.csv", cols, delimiter=",", fmt="%.6f",
                           header=",".join(IMU_COLUMNS), comments="")
                if f"{name}/imu_{r:02d}" in skip:
                    continue
                v = np.where(tp < 1.0, 0.0, 0.5 + 0.05 * gen.normal(size=tp.size))
                cur = (1.0 + 0.8 * k) * (v > 0) + 0.2 * gen.normal(size=(2, tp.size))
                pro = np.column_stack([tp, cur[0], cur[1], v, v])
                np.savetxt(st / name / f"pro_{r:02d}.csv", pro, delimiter=",", fmt="%.6f",
                           header=",".join(PRO_COLUMNS), comments="")
    return Path(root)
