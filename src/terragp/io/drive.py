"""Loader for the DRIVE data of norlab-ulaval (BSD-3-Clause): Clearpath Warthog drives.

Two published tables (converted to csv.gz, content unchanged):

* ``runs/<run>.csv.gz``: 20 Hz time series of one session: ``ros_time`` (ns), body commands
  ``cmd_vel_x`` (m/s) and ``cmd_vel_omega`` (rad/s), measured wheel speeds, lidar-ICP
  ground-truth pose ``icp_pos_*``, ``icp_quat_*`` (repeated between ICP updates, numbered by
  ``icp_index``), the IMU (``imu_x,y,z`` angular rate, ``imu_acceleration_*``).
* ``steady_state_all_terrain.csv.gz`` (optional for the evaluation): steady-state command
  windows per terrain.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from terragp.errors import InputError, LogReadError
from terragp.io._csv import read_columns
from terragp.logs import CommandSeries, DriveLog, ImuSeries, PoseSeries

__all__ = [
    "RUN_COLUMNS",
    "STEADY_STATE_COLUMNS",
    "WARTHOG_TRACK_WIDTH_M",
    "commanded_segments",
    "crop_drive",
    "list_drive_runs",
    "load_drive_run",
    "load_drive_steady_state",
]

RUN_COLUMNS = [
    "ros_time", "cmd_vel_x", "cmd_vel_omega", "icp_index",
    "icp_pos_x", "icp_pos_y", "icp_pos_z", "icp_quat_x", "icp_quat_y", "icp_quat_z", "icp_quat_w",
    "imu_x", "imu_y", "imu_z", "imu_acceleration_x", "imu_acceleration_y", "imu_acceleration_z",
]
_OPTIONAL = ["meas_left_vel", "meas_right_vel", "calib_state", "calib_step"]
STEADY_STATE_COLUMNS = [
    "terrain", "cmd_left_wheels", "cmd_right_wheels", "cmd_body_x", "cmd_body_yaw",
    "icp_vel_x_smoothed", "icp_vel_yaw_smoothed",
]
#: Approximate Warthog track width; only used to express body twists as side commands.
WARTHOG_TRACK_WIDTH_M = 1.1
_TERRAIN = re.compile(r"warthog_[a-z]+_([a-z]+)")


def list_drive_runs(root: str | Path) -> list[Path]:
    """The ``runs/*.csv.gz`` files of a DRIVE folder."""
    r = Path(root)
    if not r.is_dir():
        raise LogReadError(f"DRIVE folder {r} does not exist; pass the folder holding runs/ (and, "
                           "optionally, steady_state_all_terrain.csv.gz)")
    runs = sorted((r / "runs").glob("*.csv*")) if (r / "runs").is_dir() else []
    if not runs:
        raise LogReadError(f"no DRIVE runs found in {r / 'runs'} (expected <run>.csv.gz files)")
    return runs


def load_drive_run(path: str | Path, terrain: str | None = None,
                   track_width_m: float = WARTHOG_TRACK_WIDTH_M) -> DriveLog:
    """Read one DRIVE run into a :class:`DriveLog`.

    The pose keeps one sample per ICP update (the first row of each ``icp_index`` > 0), and the
    commands are cropped to the span of the poses. The terrain comes from the file name
    (``warthog_wheels_<terrain>...``) unless given.
    """
    p = Path(path)
    c = read_columns(p, RUN_COLUMNS, _OPTIONAL, what="a DRIVE run", int_columns=("ros_time",))
    t = c["ros_time"]
    if t.size < 10:
        raise LogReadError(f"{p} holds only {t.size} rows")
    if np.any(np.diff(t) <= 0):
        raise LogReadError(f"{p}: ros_time must increase strictly (rows out of order or repeated)")
    for col in RUN_COLUMNS[1:]:
        if not np.all(np.isfinite(c[col])):
            raise LogReadError(f"{p}: column {col} has empty or non-numeric values")
    idx = c["icp_index"].astype(int)
    first = np.concatenate([[True], np.diff(idx) != 0]) & (idx > 0)
    if first.sum() < 2:
        raise LogReadError(f"{p}: fewer than two ICP poses (icp_index > 0)")
    pose = PoseSeries(
        stamp_ns=t[first],
        position=np.column_stack([c["icp_pos_x"], c["icp_pos_y"], c["icp_pos_z"]])[first],
        orientation=np.column_stack([c["icp_quat_x"], c["icp_quat_y"], c["icp_quat_z"],
                                     c["icp_quat_w"]])[first],
        frame_id="map",
    )
    keep = (t >= pose.stamp_ns[0]) & (t <= pose.stamp_ns[-1])
    if terrain is None:
        m = _TERRAIN.search(p.name)
        terrain = m.group(1) if m else "unknown"
    # the log's rate as recorded (the published runs: 20 Hz), from the median sampling period
    rate_hz = float(1e9 / np.median(np.diff(t)))
    meta = {"source": str(p), "terrain": terrain, "robot": "warthog", "rate_hz": rate_hz}
    for k in ("meas_left_vel", "meas_right_vel", "calib_state"):
        if k in c:
            meta[k] = np.asarray(c[k])[keep]
    return DriveLog(
        commands=CommandSeries(stamp_ns=t[keep], linear_x=c["cmd_vel_x"][keep],
                               angular_z=c["cmd_vel_omega"][keep]),
        imu=ImuSeries(stamp_ns=t,
                      linear_acceleration=np.column_stack([c["imu_acceleration_x"],
                                                           c["imu_acceleration_y"],
                                                           c["imu_acceleration_z"]]),
                      angular_velocity=np.column_stack([c["imu_x"], c["imu_y"], c["imu_z"]])),
        pose=pose,
        track_width_m=track_width_m,
        terrain=np.full(int(keep.sum()), terrain),
        meta=meta,
    )


def crop_drive(log: DriveLog, start_ns: int | None, end_ns: int | None) -> DriveLog:
    """The part of a drive between two stamps (commands, IMU and poses)."""
    def sl(t):
        t = np.asarray(t)
        m = np.ones(t.size, dtype=bool)
        if start_ns is not None:
            m &= t >= start_ns
        if end_ns is not None:
            m &= t <= end_ns
        return m

    mc, mi, mp = sl(log.commands.stamp_ns), sl(log.imu.stamp_ns), sl(log.pose.stamp_ns)
    if mp.sum() < 2 or mc.sum() < 3:
        raise InputError("the cropped drive holds fewer than 2 poses or 3 commands")
    # keep commands inside the cropped pose span
    tp = log.pose.stamp_ns[mp]
    mc &= (log.commands.stamp_ns >= tp[0]) & (log.commands.stamp_ns <= tp[-1])
    meta = {k: (v[mc] if isinstance(v, np.ndarray) and v.shape[:1] == mc.shape else v)
            for k, v in log.meta.items()}
    c, i, p = log.commands, log.imu, log.pose
    return DriveLog(
        commands=CommandSeries(c.stamp_ns[mc], c.linear_x[mc], c.angular_z[mc]),
        imu=ImuSeries(i.stamp_ns[mi], i.linear_acceleration[mi], i.angular_velocity[mi]),
        pose=PoseSeries(p.stamp_ns[mp], p.position[mp], p.orientation[mp], p.frame_id),
        track_width_m=log.track_width_m,
        terrain=None if log.terrain is None else np.asarray(log.terrain)[mc],
        meta=meta,
    )


def load_drive_steady_state(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``steady_state_all_terrain.csv.gz``: the commands and ICP velocities per window."""
    c = read_columns(path, STEADY_STATE_COLUMNS, what="the DRIVE steady-state table")
    c["terrain"] = np.asarray(c["terrain"]).astype(str)
    return c


def commanded_segments(log: DriveLog, min_duration_s: float = 3.0, max_still_s: float = 3.0,
                       still_mps: float = 0.1) -> list[DriveLog]:
    """The parts of a DRIVE run whose motion the logged commands explain.

    In the published runs the robot is also moved by an operator whose joystick commands are not
    in ``cmd_vel_*`` (rows with zero command and turning wheels, outside ``calib_state ==
    'calib'``). A row is usable when it belongs to the calibration protocol (``calib``) or when
    the command is zero and the wheels stand still; contiguous usable rows form segments, split
    where the robot stands longer than ``max_still_s`` (keeping one second of standing on each
    side), and segments shorter than ``min_duration_s`` or without motion are dropped.
    """
    state = log.meta.get("calib_state")
    wl, wr = log.meta.get("meas_left_vel"), log.meta.get("meas_right_vel")
    if state is None or wl is None or wr is None:
        raise LogReadError("commanded_segments needs calib_state, meas_left_vel and meas_right_vel "
                           "columns in the DRIVE run")
    t = np.asarray(log.commands.stamp_ns)
    still = (np.abs(0.5 * (np.asarray(wl) + np.asarray(wr))) < still_mps)
    zero = (np.abs(log.commands.linear_x) < 1e-3) & (np.abs(log.commands.angular_z) < 1e-3)
    usable = (np.asarray(state).astype(str) == "calib") | (zero & still)
    rest = zero & still
    dt = float(np.median(np.diff(t))) * 1e-9
    max_still = int(round(max_still_s / dt))
    keep_still = int(round(1.0 / dt))
    # cut long standing stretches down to their first and last second
    i = 0
    n = t.size
    cut = np.zeros(n, dtype=bool)
    while i < n:
        if rest[i]:
            j = i
            while j < n and rest[j]:
                j += 1
            if j - i > max_still:
                cut[i + keep_still : j - keep_still] = True
            i = j
        else:
            i += 1
    usable &= ~cut
    edges = np.flatnonzero(np.diff(np.concatenate([[0], usable.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):  # rising, falling
        if (t[b - 1] - t[a]) * 1e-9 < min_duration_s or np.all(still[a:b]):
            continue
        try:
            out.append(crop_drive(log, int(t[a]), int(t[b - 1])))
        except InputError:
            continue
    return out
