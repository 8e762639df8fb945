"""numpy to and from rclpy messages, and bag (rosbags) messages to rclpy messages.

Outputs: :func:`traversability_cloud` (``sensor_msgs/PointCloud2`` with float32 fields ``x``,
``y``, ``z``, ``p_untraversable``, ``entropy``: one point per known map cell, for RViz and
Foxglove), :func:`occupancy_grid` (``nav_msgs/OccupancyGrid``: ``round(100 p_untraversable)``,
-1 unknown, row-major with x fastest, origin at the corner of cell (0, 0), as the map bags of
:mod:`terragp.io` write it), :func:`pose_stamped`, :func:`string_msg`.

Inputs: rclpy messages have the fields of the bag messages, so the collectors of
:mod:`terragp.io.rosbag.decode` read them unchanged (odometry, IMU, joystick, PointCloud2, tf);
:func:`from_bag_message` converts a message read by rosbags into its rclpy class (for
:func:`terragp.ros2.bag_play.play_bag`), and :func:`cloud_fields` reads a PointCloud2's named
float fields back (the tests, the figure of ``docs/ros2.md``).
"""

from __future__ import annotations

import array
from typing import Any

import numpy as np

from terragp.io.rosbag.maps import occupancy_from_traversability
from terragp.io.rosbag.messages import pointcloud2_to_array
from terragp.ros2._runtime import _require_message

__all__ = [
    "CLOUD_FIELDS",
    "cloud_fields",
    "from_bag_message",
    "occupancy_grid",
    "occupancy_values",
    "pose_stamped",
    "stamp_msg",
    "string_msg",
    "traversability_cloud",
]

#: The fields of ``/terragp/traversability_cloud``, float32 each.
CLOUD_FIELDS = ("x", "y", "z", "p_untraversable", "entropy")

_TYPECODES = {"uint8": "B", "octet": "B", "int8": "b", "uint16": "H", "int16": "h",
              "uint32": "I", "int32": "i", "uint64": "Q", "int64": "q", "float": "f",
              "double": "d"}


def stamp_msg(stamp_ns: int) -> Any:
    """``builtin_interfaces/Time`` of integer nanoseconds."""
    Time = _require_message("builtin_interfaces/msg/Time")
    s = max(int(stamp_ns), 0)
    return Time(sec=s // 10**9, nanosec=s % 10**9)


def header_msg(stamp_ns: int, frame_id: str) -> Any:
    """``std_msgs/Header`` of integer nanoseconds and a frame."""
    Header = _require_message("std_msgs/msg/Header")
    return Header(stamp=stamp_msg(stamp_ns), frame_id=frame_id)


def string_msg(text: str) -> Any:
    """``std_msgs/String``."""
    return _require_message("std_msgs/msg/String")(data=text)


def pose_stamped(x: float, y: float, z: float, yaw: float, stamp_ns: int,
                 frame_id: str) -> Any:
    """``geometry_msgs/PoseStamped`` at ``(x, y, z)`` heading ``yaw`` (rad about z)."""
    msg = _require_message("geometry_msgs/msg/PoseStamped")()
    msg.header = header_msg(stamp_ns, frame_id)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
    msg.pose.orientation.z = float(np.sin(0.5 * yaw))
    msg.pose.orientation.w = float(np.cos(0.5 * yaw))
    return msg


def occupancy_values(p_untraversable: np.ndarray) -> np.ndarray:
    """``round(100 p)`` (0-100) and -1 where unknown, int8, grid ``[ix, iy]``."""
    p = np.asarray(p_untraversable, dtype=float)
    return occupancy_from_traversability(np.where(np.isfinite(p), 1.0 - p, np.nan))


def occupancy_grid(p_untraversable: np.ndarray, origin_xy_m: tuple[float, float],
                   resolution_m: float, stamp_ns: int, frame_id: str) -> Any:
    """``nav_msgs/OccupancyGrid`` of a ``[ix, iy]`` grid of p(untraversable)."""
    msg = _require_message("nav_msgs/msg/OccupancyGrid")()
    occ = occupancy_values(p_untraversable)
    nx, ny = occ.shape
    msg.header = header_msg(stamp_ns, frame_id)
    msg.info.map_load_time = stamp_msg(stamp_ns)
    msg.info.resolution = float(resolution_m)
    msg.info.width, msg.info.height = int(nx), int(ny)
    msg.info.origin.position.x = float(origin_xy_m[0])
    msg.info.origin.position.y = float(origin_xy_m[1])
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", occ.T.ravel().tobytes())  # row-major, x fastest
    return msg


def traversability_cloud(x: np.ndarray, y: np.ndarray, z: np.ndarray, p: np.ndarray,
                         entropy: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    """``sensor_msgs/PointCloud2`` with :data:`CLOUD_FIELDS` (float32, little-endian)."""
    PointCloud2 = _require_message("sensor_msgs/msg/PointCloud2")
    PointField = _require_message("sensor_msgs/msg/PointField")
    cols = [np.asarray(v, dtype=np.float32).ravel() for v in (x, y, z, p, entropy)]
    rec = np.empty(cols[0].size, dtype=np.dtype({"names": list(CLOUD_FIELDS),
                                                 "formats": ["<f4"] * 5,
                                                 "offsets": [0, 4, 8, 12, 16],
                                                 "itemsize": 20}))
    for name, col in zip(CLOUD_FIELDS, cols, strict=True):
        rec[name] = col
    msg = PointCloud2()
    msg.header = header_msg(stamp_ns, frame_id)
    msg.height, msg.width = 1, int(rec.size)
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate(CLOUD_FIELDS)]
    msg.is_bigendian = False
    msg.point_step, msg.row_step = 20, 20 * int(rec.size)
    msg.data = array.array("B", rec.tobytes())
    msg.is_dense = True
    return msg


def cloud_fields(msg: Any) -> dict[str, np.ndarray]:
    """The named fields of a PointCloud2 as float64 arrays (:func:`pointcloud2_to_array`)."""
    arr = pointcloud2_to_array(msg)
    return {n: np.asarray(arr[n], dtype=float) for n in (arr.dtype.names or ())}


def from_bag_message(msg: Any, cls: Any) -> Any:
    """A message read by rosbags as an instance of the rclpy class ``cls``, field by field
    (ROS 1 extras such as ``header.seq`` are dropped; numeric sequences become
    ``array.array``, fixed arrays numpy arrays, as rclpy wants them)."""
    out = cls()
    for name, ftype in cls.get_fields_and_field_types().items():
        if not hasattr(msg, name):
            continue
        setattr(out, name, _field_value(getattr(msg, name), ftype, getattr(out, name)))
    return out


def _field_value(value: Any, ftype: str, default: Any) -> Any:
    base = ftype
    seq = ftype.startswith("sequence<")
    if seq:
        base = ftype[len("sequence<"):].rstrip(">").split(",")[0]
    fixed = not seq and ftype.endswith("]") and "[" in ftype
    if fixed:
        base = ftype[:ftype.index("[")]
    if "/" in base:  # nested message(s)
        sub = _require_message(base)
        if seq or fixed:
            return [from_bag_message(v, sub) for v in value]
        return from_bag_message(value, sub)
    if base in _TYPECODES and (seq or fixed):
        arr = np.asarray(value)
        if fixed:
            return arr.astype(np.asarray(default).dtype)
        return array.array(_TYPECODES[base], arr.astype(np.dtype(_TYPECODES[base])).tobytes())
    if base == "boolean" and (seq or fixed):
        return [bool(v) for v in value]
    if base == "string" and (seq or fixed):
        return [str(v) for v in value]
    if base == "boolean":
        return bool(value)
    if base in ("float", "double"):
        return float(value)
    if base == "string":
        return str(value)
    if base in _TYPECODES or base in ("char", "byte"):
        return int(value)
    return value
