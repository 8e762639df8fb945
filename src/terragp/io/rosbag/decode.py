"""Message decoders: one collector per message type, turning a topic's messages into arrays.

A collector is a :data:`~terragp.io.rosbag.reader.Handler` (called with each message and its
receive time) that keeps what it needs, then checks it once the bag is read and builds the neutral
series of :mod:`terragp.logs`:

* :class:`PoseCollector`: ``nav_msgs/Odometry`` -> :class:`~terragp.logs.PoseSeries`;
* :class:`ImuCollector`: ``sensor_msgs/Imu`` -> :class:`~terragp.logs.ImuSeries` (and what the
  covariances say);
* :class:`JoyCollector`: ``sensor_msgs/Joy`` -> rising-edge stamps of one button;
* :class:`CloudCollector`: ``sensor_msgs/PointCloud2`` -> :class:`~terragp.logs.PointCloudFrame`;
* :class:`CommandCollector`: ``geometry_msgs/Twist`` or ``TwistStamped`` ->
  :class:`~terragp.logs.CommandSeries`;

Transforms (``/tf``, ``/tf_static``) are collected by :class:`terragp.io.rosbag.tf.TfBuffer`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config
from terragp.errors import LogReadError
from terragp.io.rosbag.messages import pointcloud2_to_xyz
from terragp.io.rosbag.reader import check_monotonic, message_stamp, strip_frame
from terragp.logs import CommandSeries, ImuSeries, PointCloudFrame, PoseSeries

__all__ = [
    "MAX_COORDINATE_M",
    "PoseCollector",
    "ImuCollector",
    "JoyCollector",
    "CloudCollector",
    "CommandCollector",
]


#: Cloud points with a coordinate beyond this (m) are refused: no sensor sees 100 km.
MAX_COORDINATE_M = 1e5


class PoseCollector:
    """Odometry poses; :meth:`series` drops repeated stamps (keeping the first) and normalises
    the quaternions."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.stamps: list[int] = []
        self.pos: list[tuple[float, float, float]] = []
        self.quat: list[tuple[float, float, float, float]] = []
        self.frame_id = "odom"
        self.child_frame_id = "base_link"

    def __call__(self, msg: Any, t_ns: int) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        if not self.stamps:
            self.frame_id = strip_frame(msg.header.frame_id) or "odom"
            self.child_frame_id = strip_frame(msg.child_frame_id) or "base_link"
        self.stamps.append(message_stamp(msg.header, t_ns, self.cfg))
        self.pos.append((p.x, p.y, p.z))
        self.quat.append((q.x, q.y, q.z, q.w))

    def series(self, bag: Path, topic: str) -> PoseSeries:
        stamps = np.asarray(self.stamps, dtype=np.int64)
        if stamps.size == 0:
            raise LogReadError(f"{bag}: topic {topic} has no odometry messages")
        check_monotonic(stamps, bag, topic)
        keep = np.concatenate([[True], np.diff(stamps) > 0])  # repeated stamps: keep the first
        pos = np.asarray(self.pos, dtype=float)[keep]
        quat = np.asarray(self.quat, dtype=float)[keep]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            raise LogReadError(f"{bag}: odometry on {topic} holds NaN or infinite poses")
        norm = np.linalg.norm(quat, axis=1)
        if np.any(norm < 1e-6):
            raise LogReadError(
                f"{bag}: odometry on {topic} holds all-zero quaternions (not a rotation); "
                f"the odometry source did not fill the orientation"
            )
        return PoseSeries(stamp_ns=stamps[keep], position=pos, orientation=quat / norm[:, None],
                          frame_id=self.frame_id, child_frame_id=self.child_frame_id)


class ImuCollector:
    """IMU samples; the orientation is kept only if every message provides one
    (``orientation_covariance[0] != -1``) and no quaternion is all zero."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.stamps: list[int] = []
        self.acc: list[tuple[float, float, float]] = []
        self.gyro: list[tuple[float, float, float]] = []
        self.quat: list[tuple[float, float, float, float]] = []
        self.orientation_missing = False
        self.acc_cov_state: set[str] = set()
        self.frame_id = "imu_link"

    def __call__(self, msg: Any, t_ns: int) -> None:
        if not self.stamps:
            self.frame_id = strip_frame(msg.header.frame_id) or "imu_link"
        self.stamps.append(message_stamp(msg.header, t_ns, self.cfg))
        a, w, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
        self.acc.append((a.x, a.y, a.z))
        self.gyro.append((w.x, w.y, w.z))
        self.quat.append((q.x, q.y, q.z, q.w))
        # sensor_msgs/Imu: covariance[0] = -1 -> "this field is not provided";
        # an all-zero covariance -> "covariance unknown".
        if float(msg.orientation_covariance[0]) == -1.0:
            self.orientation_missing = True
        cov = np.asarray(msg.linear_acceleration_covariance, dtype=float)
        if cov[0] == -1.0:
            self.acc_cov_state.add("not provided")
        elif not np.any(cov):
            self.acc_cov_state.add("unknown")
        else:
            self.acc_cov_state.add("given")

    def series(self, bag: Path, topic: str) -> tuple[ImuSeries, dict[str, Any]]:
        stamps = np.asarray(self.stamps, dtype=np.int64)
        if stamps.size == 0:
            raise LogReadError(f"{bag}: topic {topic} has no IMU messages")
        check_monotonic(stamps, bag, topic)
        quat = np.asarray(self.quat, dtype=float)
        acc = np.asarray(self.acc, dtype=float)
        gyro = np.asarray(self.gyro, dtype=float)
        _check_imu_finite(bag, topic, stamps, acc, gyro,
                          None if self.orientation_missing else quat)
        orientation = None
        if not self.orientation_missing and np.all(np.linalg.norm(quat, axis=1) > 1e-6):
            orientation = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        info = {
            "imu_orientation_provided": orientation is not None,
            "imu_acceleration_covariance": ",".join(sorted(self.acc_cov_state)),
            "imu_mean_acceleration_m_s2": [float(v) for v in acc.mean(axis=0)],
        }
        return (ImuSeries(stamp_ns=stamps, linear_acceleration=acc,
                          angular_velocity=gyro,
                          orientation=orientation, frame_id=self.frame_id), info)


def _seconds(stamp_ns: int) -> str:
    """Integer nanoseconds as exact seconds (``1700000000.100000000``)."""
    sec, ns = divmod(int(stamp_ns), 10**9)
    return f"{sec}.{ns:09d}"


def _check_imu_finite(bag: Path, topic: str, stamps: np.ndarray, acc: np.ndarray,
                      gyro: np.ndarray, quat: np.ndarray | None) -> None:
    """:class:`LogReadError` naming the topic and the samples with NaN or infinite values."""
    parts = {"linear_acceleration": acc, "angular_velocity": gyro}
    if quat is not None:
        parts["orientation"] = quat
    bad_by = {k: ~np.all(np.isfinite(v), axis=1) for k, v in parts.items()}
    bad = np.logical_or.reduce(list(bad_by.values()))
    if not bad.any():
        return
    first = int(np.flatnonzero(bad)[0])
    fields = ", ".join(f"{k} in {int(b.sum())}" for k, b in bad_by.items() if b.any())
    raise LogReadError(
        f"{bag}: {int(bad.sum())} of {bad.size} IMU samples on {topic} hold NaN or infinite "
        f"values ({fields}; first: sample {first}, stamp {_seconds(int(stamps[first]))} s); "
        f"fix the IMU driver or filter the bag, or set topics.imu: null to take roll and pitch "
        f"from the odometry")


class JoyCollector:
    """Button ``cfg.joy.button``: pressed or not per message (messages with fewer buttons are
    counted, not stored)."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.stamps: list[int] = []
        self.pressed: list[bool] = []
        self.max_buttons = 0
        self.short_messages = 0

    def __call__(self, msg: Any, t_ns: int) -> None:
        buttons = np.asarray(msg.buttons)
        self.max_buttons = max(self.max_buttons, int(buttons.size))
        idx = self.cfg.joy.button
        if buttons.size <= idx:
            self.short_messages += 1
            return
        self.stamps.append(message_stamp(msg.header, t_ns, self.cfg))
        self.pressed.append(bool(buttons[idx]))

    def rising_edges(self, bag: Path, topic: str, n_messages: int) -> np.ndarray:
        idx = self.cfg.joy.button
        if n_messages and self.short_messages == n_messages:
            have = (f"has {self.max_buttons} button(s) (indices 0-{self.max_buttons - 1})"
                    if self.max_buttons else "reports no buttons at all")
            raise LogReadError(
                f"{bag}: the joystick on {topic} {have}, so it has no button {idx}; set "
                f"joy.button in your config to the index of your 'untraversable' button"
            )
        stamps = np.asarray(self.stamps, dtype=np.int64)
        check_monotonic(stamps, bag, topic)
        pressed = np.asarray(self.pressed, dtype=bool)
        before = np.concatenate([[False], pressed[:-1]])  # released before the first message
        return stamps[pressed & ~before]


class CloudCollector:
    """Point clouds with at least one finite point; empty ones are listed in ``empty`` as
    (index, stamp). A point with a coordinate beyond :data:`MAX_COORDINATE_M` is an error."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.frames: list[PointCloudFrame] = []
        self.empty: list[tuple[int, int]] = []
        self.count = 0

    def __call__(self, msg: Any, t_ns: int) -> None:
        stamp = message_stamp(msg.header, t_ns, self.cfg)
        try:
            xyz = pointcloud2_to_xyz(msg)
        except LogReadError as err:
            raise LogReadError(f"cloud {self.count} (stamp {stamp / 1e9:.9f} s): {err}") from err
        far = np.abs(xyz) > MAX_COORDINATE_M
        if far.any():
            raise LogReadError(
                f"cloud {self.count} on {self.cfg.topics.clouds} (stamp {_seconds(stamp)} s) "
                f"holds {int(far.any(axis=1).sum())} point(s) with a coordinate beyond "
                f"{MAX_COORDINATE_M:.0f} m (largest {float(np.abs(xyz).max()):.3g} m), which no "
                f"stereo camera or lidar returns: the driver wrote garbage; fix it or filter "
                f"the bag")
        if xyz.shape[0] == 0:
            self.empty.append((self.count, stamp))
        else:
            frame = strip_frame(msg.header.frame_id) or "camera"
            self.frames.append(PointCloudFrame(stamp_ns=stamp, points=xyz, frame_id=frame))
        self.count += 1


class CommandCollector:
    """Drive commands: ``linear.x`` (m/s) and ``angular.z`` (rad/s) of ``Twist`` or
    ``TwistStamped``; a plain ``Twist`` has no header, so it is stamped by receive time."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.stamps: list[int] = []
        self.v: list[float] = []
        self.w: list[float] = []

    def __call__(self, msg: Any, t_ns: int) -> None:
        twist = getattr(msg, "twist", None)
        if twist is not None:  # TwistStamped
            self.stamps.append(message_stamp(msg.header, t_ns, self.cfg))
        else:
            twist = msg
            self.stamps.append(t_ns)
        self.v.append(float(twist.linear.x))
        self.w.append(float(twist.angular.z))

    def series(self, bag: Path, topic: str) -> CommandSeries:
        stamps = np.asarray(self.stamps, dtype=np.int64)
        if stamps.size == 0:
            raise LogReadError(f"{bag}: topic {topic} holds no drive commands")
        check_monotonic(stamps, bag, topic)
        v, w = np.asarray(self.v), np.asarray(self.w)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise LogReadError(f"{bag}: commands on {topic} hold NaN or infinite values")
        return CommandSeries(stamp_ns=stamps, linear_x=v, angular_z=w)
