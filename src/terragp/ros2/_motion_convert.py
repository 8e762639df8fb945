"""ROS 2 messages of ``terragp node motion`` to and from arrays.

In: ``geometry_msgs/Twist`` and ``TwistStamped`` (``linear.x`` m/s, ``angular.z`` rad/s),
``sensor_msgs/Imu`` (the vertical acceleration ``linear_acceleration.z``, gravity included, as
:class:`terragp.io.rosbag.decode.ImuCollector` reads it from a bag) and ``nav_msgs/Odometry``
(``x, y`` and the yaw of the pose). Stamps follow :func:`terragp.io.rosbag.reader.message_stamp`:
the header's, or the receive time when it is zero or ``timing.use_header_stamps`` is false.

Out: ``nav_msgs/Path`` of the predicted poses, ``geometry_msgs/PoseWithCovarianceStamped`` with
the (x, y, yaw) covariance in the ROS 6 x 6 layout (x, y, z, roll, pitch, yaw), and the terrain
belief as ``std_msgs/String`` JSON. The readers only read attributes (any message with those
fields works, e.g. rosbags' own classes); the builders import the ROS message classes when
called.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from terragp._geometry import quaternion_from_yaw, yaw_from_quaternion
from terragp.io.rosbag.reader import header_stamp_ns
from terragp.ros2._convert import header_msg

__all__ = [
    "COMMAND_TYPES",
    "command_of",
    "imu_az_of",
    "odometry_xyt_of",
    "path_message",
    "pose_with_covariance_message",
    "terrain_message",
]

#: ROS 2 type names a command topic may carry, by ``motion.command_type``.
COMMAND_TYPES = {"Twist": "geometry_msgs/msg/Twist",
                 "TwistStamped": "geometry_msgs/msg/TwistStamped"}


def command_of(msg: Any, receive_ns: int, use_header_stamps: bool = True
               ) -> tuple[int, float, float]:
    """``(stamp_ns, v, omega)`` of a ``Twist`` (stamped by ``receive_ns``: it has no header) or
    a ``TwistStamped``."""
    twist = getattr(msg, "twist", None)
    if twist is not None:
        return (header_stamp_ns(msg.header, receive_ns, use_header_stamps),
                float(twist.linear.x), float(twist.angular.z))
    return int(receive_ns), float(msg.linear.x), float(msg.angular.z)


def imu_az_of(msg: Any, receive_ns: int, use_header_stamps: bool = True) -> tuple[int, float]:
    """``(stamp_ns, a_z)`` of a ``sensor_msgs/Imu``: the vertical acceleration in m/s^2."""
    return (header_stamp_ns(msg.header, receive_ns, use_header_stamps),
            float(msg.linear_acceleration.z))


def odometry_xyt_of(msg: Any, receive_ns: int, use_header_stamps: bool = True
                    ) -> tuple[int, float, float, float, str]:
    """``(stamp_ns, x, y, yaw, frame_id)`` of a ``nav_msgs/Odometry``."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = float(yaw_from_quaternion(np.array([[q.x, q.y, q.z, q.w]], dtype=float))[0])
    frame = str(msg.header.frame_id).lstrip("/") or "odom"
    return (header_stamp_ns(msg.header, receive_ns, use_header_stamps), float(p.x), float(p.y),
            yaw, frame)


def _pose(xyt: Sequence[float]) -> Any:
    from geometry_msgs.msg import Point, Pose, Quaternion

    q = quaternion_from_yaw(np.array([float(xyt[2])]))[0]
    return Pose(position=Point(x=float(xyt[0]), y=float(xyt[1]), z=0.0),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def path_message(stamps_ns: np.ndarray, xyt: np.ndarray, frame_id: str) -> Any:
    """``nav_msgs/Path`` of ``T`` poses ``xyt`` (T, 3) at ``stamps_ns`` (T,), stamped at the
    first."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    stamps = np.asarray(stamps_ns, dtype=np.int64)
    return Path(header=header_msg(int(stamps[0]), frame_id),
                poses=[PoseStamped(header=header_msg(int(s), frame_id), pose=_pose(p))
                       for s, p in zip(stamps, np.asarray(xyt, dtype=float), strict=True)])


def pose_with_covariance_message(stamp_ns: int, xyt: Sequence[float], cov_xyt: np.ndarray,
                                 frame_id: str) -> Any:
    """``geometry_msgs/PoseWithCovarianceStamped``: the pose and its (x, y, yaw) covariance
    (3, 3) in the ROS 6 x 6 order; z, roll and pitch rows stay zero."""
    from geometry_msgs.msg import PoseWithCovariance, PoseWithCovarianceStamped

    from terragp.io.rosbag.paths import covariance_6x6

    return PoseWithCovarianceStamped(
        header=header_msg(stamp_ns, frame_id),
        pose=PoseWithCovariance(pose=_pose(xyt),
                                covariance=covariance_6x6(np.asarray(cov_xyt)).reshape(-1)))


def terrain_message(stamp_ns: int, belief: Mapping[str, float], **fields: Any) -> Any:
    """``std_msgs/String`` holding strict JSON: ``stamp_ns``, ``stamp`` (``"sec.nanosec"``),
    ``belief`` (terrain -> probability) and ``fields``."""
    from std_msgs.msg import String

    sec, ns = divmod(int(stamp_ns), 1_000_000_000)
    body = {"stamp_ns": int(stamp_ns), "stamp": f"{sec}.{ns:09d}",
            "belief": {str(k): float(v) for k, v in belief.items()}, **fields}
    return String(data=json.dumps(body, allow_nan=False, sort_keys=False))
