"""ROS message encoding and decoding on top of ``rosbags`` (imported lazily).

Pure functions between rosbags message objects and numpy arrays:

* :func:`pointcloud2_to_xyz` / :func:`xyz_to_pointcloud2` for ``sensor_msgs/PointCloud2``: the
  numpy dtype is built from the message's ``fields`` (offset, datatype, count), ``point_step``,
  ``row_step`` and ``is_bigendian``, never assuming x, y, z at offsets 0, 4, 8;
* :func:`grid_map_typestore` registers ``grid_map_msgs/GridMap`` (ROS 1 and ROS 2 layouts) from
  its ``.msg`` text;
* small builders for headers, times and poses that know ROS 1 headers carry ``seq``.

References
----------
REP 103 (units and frames), REP 105 (``map``/``odom``/``base_link``); ``sensor_msgs/PointField``
datatypes; ANYbotics ``grid_map`` (``GridMapRosConverter``: Eigen column-major layers).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from terragp.errors import LogReadError, TerragpError

__all__ = [
    "RosbagsNotInstalledError",
    "Flavour",
    "FLAVOURS",
    "require_rosbags",
    "typestore_for",
    "grid_map_typestore",
    "POINTFIELD_DTYPES",
    "pointcloud2_to_array",
    "pointcloud2_to_xyz",
    "xyz_to_pointcloud2",
    "time_msg",
    "stamp_of",
    "header_msg",
    "pose_msg",
    "GRIDMAP_MSG_ROS2",
    "GRIDMAPINFO_MSG_ROS2",
    "GRIDMAP_MSG_ROS1",
    "GRIDMAPINFO_MSG_ROS1",
    "TFMESSAGE_MSG",
]

Flavour = Literal["mcap", "sqlite3", "ros1"]
FLAVOURS: tuple[str, ...] = ("mcap", "sqlite3", "ros1")

_INSTALL_HINT = 'pip install "terragp[ros]"'


class RosbagsNotInstalledError(TerragpError, ImportError):
    """The optional ``rosbags`` dependency is missing."""


def require_rosbags() -> None:
    """Import ``rosbags`` or raise :class:`RosbagsNotInstalledError` naming the install command."""
    try:
        import rosbags
        import rosbags.highlevel  # noqa: F401
    except ImportError as err:
        raise RosbagsNotInstalledError(
            f"reading and writing ROS bags needs the optional 'rosbags' package: {_INSTALL_HINT}"
        ) from err


def typestore_for(flavour: str) -> Any:
    """Typestore for writing: ROS 1 Noetic for ``"ros1"``, ROS 2 Humble otherwise."""
    require_rosbags()
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if flavour == "ros1" else Stores.ROS2_HUMBLE)


# grid_map_msgs, ROS 2 (grid_map 2.x): the header sits in GridMap, info.pose is the map centre.
GRIDMAPINFO_MSG_ROS2 = """\
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""
GRIDMAP_MSG_ROS2 = """\
std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""
# grid_map_msgs, ROS 1 (grid_map 1.x): the header sits in info.
GRIDMAPINFO_MSG_ROS1 = """\
std_msgs/Header header
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
"""
GRIDMAP_MSG_ROS1 = """\
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
"""
# tf2_msgs/TFMessage (absent from rosbags' ROS 1 store).
TFMESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def grid_map_typestore(flavour: str) -> Any:
    """Writing typestore with ``grid_map_msgs/msg/GridMap`` (and ``tf2_msgs/msg/TFMessage``)."""
    from rosbags.typesys import get_types_from_msg

    ts = typestore_for(flavour)
    types: dict[str, Any] = {}
    if flavour == "ros1":
        types.update(get_types_from_msg(GRIDMAPINFO_MSG_ROS1, "grid_map_msgs/msg/GridMapInfo"))
        types.update(get_types_from_msg(GRIDMAP_MSG_ROS1, "grid_map_msgs/msg/GridMap"))
    else:
        types.update(get_types_from_msg(GRIDMAPINFO_MSG_ROS2, "grid_map_msgs/msg/GridMapInfo"))
        types.update(get_types_from_msg(GRIDMAP_MSG_ROS2, "grid_map_msgs/msg/GridMap"))
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        types.update(get_types_from_msg(TFMESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    ts.register(types)
    return ts


def with_tf_types(ts: Any) -> Any:
    """Register ``tf2_msgs/msg/TFMessage`` in ``ts`` if it lacks it; return ``ts``."""
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg(TFMESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    return ts


# ------------------------------------------------------------------------ headers and poses

def time_msg(ts: Any, stamp_ns: int) -> Any:
    """``builtin_interfaces/Time`` of ``stamp_ns`` (ROS 1 ``time`` maps to the same class)."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f"ROS times are non-negative; got stamp_ns={stamp_ns}")
    return ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)


def stamp_of(time: Any) -> int:
    """Integer nanoseconds of a ``Time`` message."""
    return int(time.sec) * 10**9 + int(time.nanosec)


def header_msg(ts: Any, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
    """``std_msgs/Header``; ROS 1 headers also carry ``seq``."""
    cls = ts.types["std_msgs/msg/Header"]
    if "seq" in cls.__dataclass_fields__:
        return cls(seq=int(seq), stamp=time_msg(ts, stamp_ns), frame_id=frame_id)
    return cls(stamp=time_msg(ts, stamp_ns), frame_id=frame_id)


def pose_msg(ts: Any, position: np.ndarray, orientation_xyzw: np.ndarray) -> Any:
    """``geometry_msgs/Pose`` from a position (3,) and a quaternion ``(x, y, z, w)``."""
    t = ts.types
    p = [float(v) for v in position]
    q = [float(v) for v in orientation_xyzw]
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )


# ------------------------------------------------------------------------------ PointCloud2

#: ``sensor_msgs/PointField`` datatype -> numpy type (without byte order).
POINTFIELD_DTYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4",
                                     7: "f4", 8: "f8"}


def _cloud_dtype(msg: Any) -> np.dtype:
    order = ">" if msg.is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    for f in msg.fields:
        if f.datatype not in POINTFIELD_DTYPES:
            raise LogReadError(
                f"PointCloud2 field {f.name!r} has datatype {f.datatype}, not one of the "
                f"sensor_msgs/PointField types 1-8 (INT8 .. FLOAT64)"
            )
        if not f.name or f.name in names:  # unnamed or repeated (e.g. padding "_"): skip
            continue
        base = np.dtype(order + POINTFIELD_DTYPES[f.datatype])
        count = max(int(f.count), 1)
        size = base.itemsize * count
        if f.offset < 0 or f.offset + size > msg.point_step:
            raise LogReadError(
                f"PointCloud2 field {f.name!r} at offset {f.offset} ({size} bytes) does not fit "
                f"in point_step {msg.point_step}: the cloud's layout is inconsistent"
            )
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": int(msg.point_step)})


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/PointCloud2`` into a structured array of shape (height * width,).

    Organised clouds (``height > 1``) are flattened row by row; padding at the end of each row
    (``row_step > width * point_step``) is skipped. Byte order follows ``is_bigendian``.

    Raises
    ------
    LogReadError
        Inconsistent layout (fields outside ``point_step``, data shorter than the rows).
    """
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    dtype = _cloud_dtype(msg) if point_step > 0 else None
    if height * width == 0:
        return np.zeros(0, dtype=dtype if dtype is not None else [("x", "f4")])
    if point_step <= 0:
        raise LogReadError(f"PointCloud2 with {height * width} points has point_step {point_step}")
    row_bytes = width * point_step
    if row_step < row_bytes:
        row_step = row_bytes if height == 1 else row_step
    if row_step < row_bytes:
        raise LogReadError(
            f"PointCloud2 row_step {msg.row_step} is smaller than width * point_step = {row_bytes}"
        )
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    needed = row_step * (height - 1) + row_bytes
    if data.size < needed:
        raise LogReadError(
            f"PointCloud2 data holds {data.size} bytes, but {height} x {width} points of "
            f"{point_step} bytes (row_step {row_step}) need {needed}: the message is truncated"
        )
    if row_step == row_bytes:
        buf = data[: height * row_bytes]
    else:
        rows = [data[r * row_step : r * row_step + row_bytes] for r in range(height)]
        buf = np.concatenate(rows)
    return np.frombuffer(np.ascontiguousarray(buf).tobytes(), dtype=dtype, count=height * width)


def pointcloud2_to_xyz(msg: Any, drop_nonfinite: bool = True) -> np.ndarray:
    """Finite ``x, y, z`` of a ``sensor_msgs/PointCloud2`` as an (N, 3) float64 array.

    Points with a NaN or infinite coordinate (the "no return" of non-dense clouds, e.g. stereo
    pixels without a disparity) are dropped when ``drop_nonfinite``; this is done whatever
    ``is_dense`` claims, since some drivers set it wrongly.

    Raises
    ------
    LogReadError
        No ``x``, ``y`` or ``z`` field (the fields present are named), or a bad layout.
    """
    arr = pointcloud2_to_array(msg)
    names = arr.dtype.names or ()
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise LogReadError(
            f"PointCloud2 has no {', '.join(missing)} field "
            f"(fields: {', '.join(names) or 'none'}); "
            f"terragp needs x, y, z coordinates"
        )
    for c in ("x", "y", "z"):
        if arr.dtype[c].shape != ():
            raise LogReadError(f"PointCloud2 field {c!r} has count {arr.dtype[c].shape[0]}; "
                               f"x, y, z must be single values (count 1)")
    xyz = np.stack([arr[c].astype(np.float64) for c in ("x", "y", "z")], axis=1)
    if drop_nonfinite:
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    return xyz


def xyz_to_pointcloud2(ts: Any, points: np.ndarray, stamp_ns: int, frame_id: str,
                       seq: int = 0) -> Any:
    """Encode (N, 3) points as an unorganised, dense ``PointCloud2`` of float32 x, y, z.

    The layout is PCL's ``PointXYZ``: x, y, z at offsets 0, 4, 8 and a ``point_step`` of 16
    (4 bytes padding), little-endian.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    t = ts.types
    rec = np.zeros(len(pts), dtype=np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3,
                                              "offsets": [0, 4, 8], "itemsize": 16}))
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    field = t["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=o, datatype=7, count=1)
              for n, o in (("x", 0), ("y", 4), ("z", 8))]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header_msg(ts, stamp_ns, frame_id, seq),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(pts),
        data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
        is_dense=bool(np.all(np.isfinite(pts))),
    )
