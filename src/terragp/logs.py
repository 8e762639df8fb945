"""Neutral, in-memory robot logs: what every source (simulator, ROS bag, CSV) is turned into.

The pipelines downstream never see where a log came from: a simulated demonstration, a ROS 1 bag,
a ROS 2 sqlite3 or MCAP bag all become the same frozen dataclasses. Times are integer nanoseconds
(``stamp_ns``), lengths metres, angles radians, frames follow REP 103/105 (x forward, y left,
z up; poses in ``odom``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PointCloudFrame",
    "PoseSeries",
    "ImuSeries",
    "CommandSeries",
    "DemonstrationLog",
    "DriveLog",
]


@dataclass(frozen=True)
class PointCloudFrame:
    """One point cloud.

    Attributes
    ----------
    stamp_ns : int
        Acquisition time.
    points : ndarray of shape (N, 3), float64
        Finite x, y, z in ``frame_id`` (NaNs of non-dense clouds already dropped).
    frame_id : str
        Frame of the points, e.g. ``"camera_optical_frame"`` (z forward, x right, y down) or
        ``"base_link"``.
    """

    stamp_ns: int
    points: np.ndarray
    frame_id: str = "camera_optical_frame"


@dataclass(frozen=True)
class PoseSeries:
    """A time series of 6-DoF poses of ``child_frame_id`` in ``frame_id``.

    Attributes
    ----------
    stamp_ns : ndarray of shape (T,), int64, strictly increasing
    position : ndarray of shape (T, 3)
    orientation : ndarray of shape (T, 4)
        Unit quaternions in ROS order ``(x, y, z, w)``.
    """

    stamp_ns: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    frame_id: str = "odom"
    child_frame_id: str = "base_link"


@dataclass(frozen=True)
class ImuSeries:
    """IMU samples in the IMU (robot) frame.

    ``linear_acceleration`` includes gravity (about +9.81 m/s^2 on z when level, as
    ``sensor_msgs/Imu``); ``orientation`` is ``None`` when the IMU gives none.
    """

    stamp_ns: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    orientation: np.ndarray | None = None
    frame_id: str = "imu_link"


@dataclass(frozen=True)
class CommandSeries:
    """Drive commands as body twists (``geometry_msgs/Twist``): ``linear_x`` m/s, ``angular_z``
    rad/s. For a differential drive of track width ``b`` the side commands are
    ``l = v - omega b / 2`` and ``r = v + omega b / 2`` (:meth:`left_right`)."""

    stamp_ns: np.ndarray
    linear_x: np.ndarray
    angular_z: np.ndarray

    def left_right(self, track_width_m: float) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * track_width_m * np.asarray(self.angular_z, dtype=float)
        v = np.asarray(self.linear_x, dtype=float)
        return v - half, v + half


@dataclass(frozen=True)
class DemonstrationLog:
    """What a traversability demonstration records (seed 000).

    Attributes
    ----------
    clouds : list of PointCloudFrame
        Stereo clouds in the camera frame, in time order.
    odometry : PoseSeries
        Estimated (visual-odometry) poses of ``base_link`` in ``odom``: the poses used to label.
    imu : ImuSeries or None
        Used to gravity-align the clouds (roll and pitch).
    button_stamps_ns : ndarray of shape (K,), int64
        Rising edges of the operator's "untraversable" button.
    camera_extrinsic : ndarray of shape (4, 4)
        ``T_base_camera``: maps points in the cloud's frame to ``base_link``.
    ground_truth : PoseSeries or None
        True poses, only in simulated logs.
    meta : dict
        Free-form provenance (simulator settings, source path, ...).
    """

    clouds: list[PointCloudFrame]
    odometry: PoseSeries
    imu: ImuSeries | None
    button_stamps_ns: np.ndarray
    camera_extrinsic: np.ndarray
    ground_truth: PoseSeries | None = None
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DriveLog:
    """What a motion drive records (seed 001).

    Attributes
    ----------
    commands : CommandSeries
        Drive commands (about 3 Hz in the paper, 20 Hz in DRIVE).
    imu : ImuSeries
        100 Hz IMU; the vertical acceleration is the vibration signal.
    pose : PoseSeries
        Ground-truth (or best available) pose of ``base_link`` in ``odom``.
    track_width_m : float
        For converting twists to left/right side commands.
    terrain : ndarray of shape (T_cmd,) of str, or None
        Terrain label per command step, where known (training drives, simulated test drives).
    meta : dict
        Free-form provenance.
    """

    commands: CommandSeries
    imu: ImuSeries
    pose: PoseSeries
    track_width_m: float = 0.8
    terrain: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
