"""Write terragp logs, maps and predicted paths as ROS bags with standard message types.

Flavours: ``"mcap"`` (ROS 2 MCAP, the default: Foxglove and ``ros2 bag`` open it), ``"sqlite3"``
(ROS 2 ``.db3``) and ``"ros1"`` (a ``.bag`` file). ROS 2 bags are written in rosbag2 format
version 8, which replays on Humble and later; a ROS 2 bag is a folder, a ROS 1 bag a file whose
name must end in ``.bag``. Message definitions are embedded, so any reader opens the bags without
a typestore.

Writing is all-or-nothing: the bag is written under a temporary name beside ``path`` and moved
into place when complete. An existing ``path`` is an :class:`~terragp.errors.OutputExistsError`
unless ``force``; even with ``force`` only a file or a ROS 2 bag folder is replaced.

Map layouts
-----------
Input grids are indexed ``grid[ix, iy]`` with shape ``(nx, ny)``: cell ``(ix, iy)`` has its
centre at ``origin_xy_m + ((ix + 0.5) * cell_size_m, (iy + 0.5) * cell_size_m)`` in
``frame_id``; NaN is "no data".

* ``nav_msgs/OccupancyGrid``: ``info.width = nx``, ``info.height = ny``, ``info.origin`` the
  lower-left corner of cell (0, 0); row-major from the origin, ``data[iy * nx + ix]``, so cell
  (1, 0) is +x of (0, 0). Values 0-100 are ``round(100 * (1 - p_traversable))`` (the
  probability of being untraversable, as Nav2 reads occupancy), -1 where unknown. One message,
  offered transient-local (latched) as Nav2's static layer expects.
* ``grid_map_msgs/GridMap``: layers from Eigen column-major matrices ``M`` of shape
  ``(rows = nx, cols = ny)`` where ``M(0, 0)`` is the +x,+y corner, rows run along -x and columns
  along -y (``M = grid[::-1, ::-1]``); ``layout.dim[0]`` is ``column_index`` (size ny, stride
  nx * ny), ``dim[1]`` ``row_index`` (size nx, stride nx); ``info.pose`` is the map centre;
  NaN = no data. Layers ``traversability``, ``entropy``, ``elevation`` (those given).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config
from terragp.errors import OutputExistsError
from terragp.io.ros_msgs import (
    FLAVOURS,
    grid_map_typestore,
    header_msg,
    pose_msg,
    time_msg,
    with_tf_types,
    xyz_to_pointcloud2,
)
from terragp.logs import DemonstrationLog, DriveLog, ImuSeries, PoseSeries

__all__ = [
    "check_flavour",
    "check_target",
    "write_demonstration_log",
    "write_drive_log",
    "write_map_bag",
    "write_path_bag",
    "occupancy_from_traversability",
    "grid_to_gridmap_layer",
    "MAP_TOPIC",
    "GRIDMAP_TOPIC",
    "PATH_TOPIC",
    "PREDICTED_PATH_TOPIC",
    "PREDICTED_POSE_TOPIC",
    "META_TOPIC",
]

MAP_TOPIC = "/terragp/traversability_map"
GRIDMAP_TOPIC = "/terragp/grid_map"
PATH_TOPIC = "/terragp/path"
PREDICTED_PATH_TOPIC = "/terragp/predicted_path"
PREDICTED_POSE_TOPIC = "/terragp/predicted_pose"
META_TOPIC = "/terragp/meta"

_JOY_BUTTONS_MIN = 11  # an Xbox-style pad
_JOY_RELEASE_NS = 100_000_000  # the button is released 0.1 s after each press


# ------------------------------------------------------------------------------ the writer

def check_flavour(path: str | Path, flavour: str) -> None:
    """Check that ``flavour`` is one of :data:`FLAVOURS` and that ``path``'s name fits it.

    A ROS 1 bag's name must end in ``.bag``; a ROS 2 bag folder's name must not.

    Raises
    ------
    ValueError
        An unknown flavour or a name that does not fit it (the message says what to change).
    """
    path = Path(path)
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {', '.join(FLAVOURS)}, got {flavour!r}")
    if flavour == "ros1" and path.suffix != ".bag":
        raise ValueError(f"a ROS 1 bag's name must end in .bag, got {path}; or use flavour 'mcap'")
    if flavour != "ros1" and path.suffix == ".bag":
        raise ValueError(
            f"{path} ends in .bag, which readers take for a ROS 1 bag; name the {flavour} bag "
            f"folder without that suffix, or use flavour 'ros1'"
        )


def check_target(path: str | Path, force: bool) -> None:
    """Check that a bag may be written at ``path``: it must not exist unless ``force``.

    Even with ``force`` a folder that is not a ROS 2 bag (no ``metadata.yaml``) is refused.

    Raises
    ------
    OutputExistsError
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if not force:
        raise OutputExistsError(f"{path} already exists; pass --force (force=True) to replace it, "
                                f"or choose another path")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise OutputExistsError(
            f"{path} is a folder that is not a ROS 2 bag; refusing to replace it even with force"
        )


class _BagWriter:
    """Collect messages, then write them sorted by time into a bag, atomically."""

    def __init__(self, path: str | Path, flavour: str, force: bool, ts: Any) -> None:
        self.path = Path(path)
        check_flavour(self.path, flavour)
        check_target(self.path, force)
        self.flavour = flavour
        self.force = force
        self.ts = ts
        self.topics: dict[str, tuple[str, bool]] = {}
        self.messages: list[tuple[int, int, str, Any]] = []
        self.custom: dict[str, str] = {}

    def topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        self.topics[topic] = (msgtype, latched)

    def add(self, topic: str, stamp_ns: int, msg: Any) -> None:
        self.messages.append((int(stamp_ns), len(self.messages), topic, msg))

    def _write_into(self, target: Path) -> None:
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )

        order = sorted(self.messages, key=lambda m: (m[0], m[1]))
        if self.flavour == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            with Writer1(target) as w:
                conns = {t: w.add_connection(t, mt, typestore=self.ts, latching=1 if lat else None)
                         for t, (mt, lat) in self.topics.items()}
                for stamp, _, topic, msg in order:
                    w.write(conns[topic], stamp, self.ts.serialize_ros1(msg, self.topics[topic][0]))
            return
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        never = QosTime(sec=2147483647, nsec=4294967295)
        latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                      QosDurability.TRANSIENT_LOCAL, never, never, QosLiveliness.AUTOMATIC, never,
                      False)
        plugin = StoragePlugin.MCAP if self.flavour == "mcap" else StoragePlugin.SQLITE3
        with Writer2(target, version=8, storage_plugin=plugin) as w:
            for key, value in self.custom.items():
                w.set_custom_data(key, value)
            conns = {t: w.add_connection(t, mt, typestore=self.ts,
                                         offered_qos_profiles=[latched] if lat else [])
                     for t, (mt, lat) in self.topics.items()}
            for stamp, _, topic, msg in order:
                w.write(conns[topic], stamp, self.ts.serialize_cdr(msg, self.topics[topic][0]))

    def close(self) -> Path:
        """Write everything; return the bag's path."""
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{self.path.name}.terragp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            staged = tmp / self.path.name
            self._write_into(staged)
            check_target(self.path, self.force)
            if self.path.is_dir():
                shutil.rmtree(self.path)
            elif self.path.exists() or self.path.is_symlink():
                self.path.unlink()
            os.replace(staged, self.path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return self.path


# ----------------------------------------------------------------------- message builders

def _odometry_msg(ts: Any, stamp: int, frame: str, child: str, pos: np.ndarray, quat: np.ndarray,
                  seq: int) -> Any:
    t = ts.types
    zero6 = np.zeros(36, dtype=np.float64)
    vec = t["geometry_msgs/msg/Vector3"]
    return t["nav_msgs/msg/Odometry"](
        header=header_msg(ts, stamp, frame, seq),
        child_frame_id=child,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(ts, pos, quat),
                                                       covariance=zero6.copy()),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0),
                                               angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=zero6.copy()),
    )


def _add_pose_series(w: _BagWriter, topic: str, poses: PoseSeries) -> None:
    w.topic(topic, "nav_msgs/msg/Odometry")
    for i, stamp in enumerate(np.asarray(poses.stamp_ns, dtype=np.int64)):
        w.add(topic, int(stamp), _odometry_msg(w.ts, int(stamp), poses.frame_id,
                                               poses.child_frame_id, poses.position[i],
                                               poses.orientation[i], i))


def _add_imu(w: _BagWriter, topic: str, imu: ImuSeries) -> None:
    t = w.ts.types
    w.topic(topic, "sensor_msgs/msg/Imu")
    vec, quat = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]
    unknown = np.zeros(9, dtype=np.float64)  # all zero: covariance unknown
    no_orientation = unknown.copy()
    no_orientation[0] = -1.0  # sensor_msgs/Imu: orientation not provided
    for i, stamp in enumerate(np.asarray(imu.stamp_ns, dtype=np.int64)):
        a, g = imu.linear_acceleration[i], imu.angular_velocity[i]
        if imu.orientation is not None:
            q = imu.orientation[i]
            o, o_cov = quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])), unknown
        else:
            o, o_cov = quat(x=0.0, y=0.0, z=0.0, w=1.0), no_orientation
        w.add(topic, int(stamp), t["sensor_msgs/msg/Imu"](
            header=header_msg(w.ts, int(stamp), imu.frame_id, i),
            orientation=o, orientation_covariance=o_cov.copy(),
            angular_velocity=vec(x=float(g[0]), y=float(g[1]), z=float(g[2])),
            angular_velocity_covariance=unknown.copy(),
            linear_acceleration=vec(x=float(a[0]), y=float(a[1]), z=float(a[2])),
            linear_acceleration_covariance=unknown.copy(),
        ))


def _add_tf_static(w: _BagWriter, topic: str, parent: str, child: str, t_pc: np.ndarray,
                   stamp: int) -> None:
    from scipy.spatial.transform import Rotation

    ts = with_tf_types(w.ts)
    t = ts.types
    q = Rotation.from_matrix(np.asarray(t_pc)[:3, :3]).as_quat()
    p = np.asarray(t_pc)[:3, 3]
    tr = t["geometry_msgs/msg/TransformStamped"](
        header=header_msg(ts, stamp, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                       z=float(q[2]), w=float(q[3]))))
    w.topic(topic, "tf2_msgs/msg/TFMessage", latched=True)
    w.add(topic, stamp, t["tf2_msgs/msg/TFMessage"](transforms=[tr]))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _meta_json(meta: dict) -> str:
    return json.dumps(meta, default=_json_default, sort_keys=True)


def _add_meta(w: _BagWriter, kind: str, payload: dict[str, Any]) -> None:
    """Provenance as one latched ``std_msgs/String`` of JSON on :data:`META_TOPIC` (all flavours)
    and, for ROS 2, in ``metadata.yaml``'s ``custom_data``."""
    text = _meta_json({"kind": kind, **payload})
    w.topic(META_TOPIC, "std_msgs/msg/String", latched=True)
    stamp = min((m[0] for m in w.messages), default=0)
    w.add(META_TOPIC, stamp, w.ts.types["std_msgs/msg/String"](data=text))
    w.custom["terragp.kind"] = kind
    if len(text) < 100_000:
        w.custom["terragp.meta"] = text


# ------------------------------------------------------------------------------- writers

def write_demonstration_log(log: DemonstrationLog, path: str | Path, flavour: str = "mcap",
                            config: Config | None = None, force: bool = False) -> Path:
    """Write a :class:`~terragp.logs.DemonstrationLog` as a bag that
    :func:`~terragp.io.read_demonstration_log` (with the same ``config``) reads back.

    Topics (``config.topics``): clouds as ``sensor_msgs/PointCloud2`` (float32 x, y, z, in each
    cloud's ``frame_id``), odometry and ground truth as ``nav_msgs/Odometry``, IMU as
    ``sensor_msgs/Imu`` (covariances all zero = unknown; ``orientation_covariance[0] = -1`` when
    the log has no orientation), each button press as a ``sensor_msgs/Joy`` message with button
    ``config.joy.button`` pressed, then released 0.1 s later, and the camera extrinsic as a
    static transform ``camera.base_frame -> cloud frame`` on ``topics.tf_static``. ``log.meta``
    travels as JSON on :data:`META_TOPIC` (``std_msgs/String``), which the reader merges back
    into ``meta`` (a simulator's settings survive the trip).

    Returns
    -------
    Path
        The bag written (a folder for ROS 2 flavours, a ``.bag`` file for ``"ros1"``).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is false.
    ValueError
        Unknown flavour, or a name that does not fit it.
    """
    cfg = config or Config()
    tp = cfg.topics
    if len(log.odometry.stamp_ns) == 0:
        raise ValueError("the demonstration log has no odometry; nothing to anchor the bag on")
    w = _BagWriter(path, flavour, force, with_tf_types(grid_map_typestore(flavour)))
    ts = w.ts
    w.topic(tp.clouds, "sensor_msgs/msg/PointCloud2")
    for i, c in enumerate(log.clouds):
        w.add(tp.clouds, c.stamp_ns, xyz_to_pointcloud2(ts, c.points, c.stamp_ns, c.frame_id, i))
    _add_pose_series(w, tp.odometry, log.odometry)
    if log.imu is not None and tp.imu is not None:
        _add_imu(w, tp.imu, log.imu)
    if log.ground_truth is not None and tp.ground_truth is not None:
        _add_pose_series(w, tp.ground_truth, log.ground_truth)
    # Joystick: released at the start, pressed at each event, released 0.1 s later (or halfway
    # to the next press, so that every press stays a rising edge).
    n_buttons = max(_JOY_BUTTONS_MIN, cfg.joy.button + 1)
    joy_cls = ts.types["sensor_msgs/msg/Joy"]
    presses = np.unique(np.asarray(log.button_stamps_ns, dtype=np.int64))
    t0 = min([int(log.odometry.stamp_ns[0])] + [c.stamp_ns for c in log.clouds[:1]]
             + [int(p) for p in presses[:1]])
    events = [(t0, 0)] if (presses.size == 0 or presses[0] > t0) else []
    for i, s in enumerate(presses):
        hold = _JOY_RELEASE_NS if i + 1 == presses.size else min(
            _JOY_RELEASE_NS, int(presses[i + 1] - s) // 2)
        events += [(int(s), 1), (int(s) + max(hold, 1), 0)]
    w.topic(tp.joy, "sensor_msgs/msg/Joy")
    for seq, (stamp, state) in enumerate(events):
        buttons = np.zeros(n_buttons, dtype=np.int32)
        buttons[cfg.joy.button] = state
        w.add(tp.joy, stamp, joy_cls(header=header_msg(ts, stamp, "joy", seq),
                                     axes=np.zeros(8, dtype=np.float32), buttons=buttons))
    frames = sorted({c.frame_id for c in log.clouds})
    if len(frames) == 1 and frames[0] != cfg.camera.base_frame:
        _add_tf_static(w, tp.tf_static, cfg.camera.base_frame, frames[0], log.camera_extrinsic, t0)
    _add_meta(w, "demonstration", {"meta": log.meta})
    return w.close()


def write_drive_log(log: DriveLog, path: str | Path, flavour: str = "mcap",
                    config: Config | None = None, force: bool = False) -> Path:
    """Write a :class:`~terragp.logs.DriveLog` as a bag that
    :func:`~terragp.io.read_drive_log` reads back.

    Commands go to ``topics.cmd`` as ``geometry_msgs/TwistStamped`` (or plain ``Twist`` when
    ``config.motion.command_type`` is ``"Twist"``), the IMU to ``topics.imu`` as
    ``sensor_msgs/Imu`` and the pose to ``topics.odometry`` as ``nav_msgs/Odometry``. The
    per-step terrain labels (if any), the track width and ``log.meta`` travel as JSON on
    :data:`META_TOPIC`; :func:`~terragp.io.read_drive_log` restores the labels.

    Raises
    ------
    OutputExistsError, ValueError
        As :func:`write_demonstration_log`.
    """
    cfg = config or Config()
    tp = cfg.topics
    if tp.imu is None:
        raise ValueError("a drive log needs topics.imu; set it to a topic name")
    w = _BagWriter(path, flavour, force, grid_map_typestore(flavour))
    ts = w.ts
    t = ts.types
    vec = t["geometry_msgs/msg/Vector3"]
    stamped = cfg.motion.command_type != "Twist"
    msgtype = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
    w.topic(tp.cmd, msgtype)
    cmds = log.commands
    for i, stamp in enumerate(np.asarray(cmds.stamp_ns, dtype=np.int64)):
        twist = t["geometry_msgs/msg/Twist"](
            linear=vec(x=float(cmds.linear_x[i]), y=0.0, z=0.0),
            angular=vec(x=0.0, y=0.0, z=float(cmds.angular_z[i])))
        msg = twist
        if stamped:
            msg = t["geometry_msgs/msg/TwistStamped"](
                header=header_msg(ts, int(stamp), "base_link", i), twist=twist)
        w.add(tp.cmd, int(stamp), msg)
    _add_imu(w, tp.imu, log.imu)
    _add_pose_series(w, tp.odometry, log.pose)
    _add_meta(w, "drive", {
        "meta": log.meta, "track_width_m": float(log.track_width_m),
        "terrain": None if log.terrain is None else [str(x) for x in log.terrain]})
    return w.close()


def occupancy_from_traversability(p_traversable: np.ndarray) -> np.ndarray:
    """Occupancy values 0-100 (``round(100 * (1 - p))``) and -1 where ``p`` is NaN, as int8."""
    p = np.asarray(p_traversable, dtype=float)
    occ = np.full(p.shape, -1, dtype=np.int8)
    ok = np.isfinite(p)
    occ[ok] = np.clip(np.rint(100.0 * (1.0 - np.clip(p[ok], 0.0, 1.0))), 0, 100).astype(np.int8)
    return occ


def grid_to_gridmap_layer(grid: np.ndarray) -> np.ndarray:
    """Flatten ``grid[ix, iy]`` (nx, ny) into GridMap's column-major float32 layer data.

    The Eigen matrix is ``M = grid[::-1, ::-1]`` (``M(0, 0)`` the +x,+y corner, rows along -x,
    columns along -y) stored column by column: ``data[c * nx + r] = M[r, c]``.
    """
    g = np.asarray(grid, dtype=np.float32)
    return np.asarray(g[::-1, ::-1].flatten(order="F"), dtype=np.float32)


def _check_grid(name: str, grid: np.ndarray | None,
                shape: tuple[int, ...] | None) -> np.ndarray | None:
    if grid is None:
        return None
    g = np.asarray(grid, dtype=float)
    if g.ndim != 2 or 0 in g.shape:
        raise ValueError(
            f"{name} must be a non-empty 2-D grid indexed [ix, iy], got shape {g.shape}")
    if shape is not None and g.shape != shape:
        raise ValueError(f"{name} has shape {g.shape}, but traversability has {shape}")
    return g


def _path_msg(ts: Any, poses: PoseSeries, stamp_ns: int) -> Any:
    t = ts.types
    stamps = np.asarray(poses.stamp_ns, dtype=np.int64)
    items = [t["geometry_msgs/msg/PoseStamped"](
        header=header_msg(ts, int(s), poses.frame_id, i),
        pose=pose_msg(ts, poses.position[i], poses.orientation[i])) for i, s in enumerate(stamps)]
    return t["nav_msgs/msg/Path"](header=header_msg(ts, stamp_ns, poses.frame_id), poses=items)


def write_map_bag(path: str | Path, traversability: np.ndarray, *,
                  origin_xy_m: tuple[float, float], cell_size_m: float,
                  entropy: np.ndarray | None = None, elevation: np.ndarray | None = None,
                  frame_id: str = "odom", stamp_ns: int = 0, driven_path: PoseSeries | None = None,
                  flavour: str = "mcap", force: bool = False) -> Path:
    """Write a traversability map as one ``nav_msgs/OccupancyGrid`` and one
    ``grid_map_msgs/GridMap`` (and, if given, the driven ``nav_msgs/Path``).

    Parameters
    ----------
    path : str or Path
        Bag to create (a folder for ROS 2 flavours; ends in ``.bag`` for ``"ros1"``).
    traversability : ndarray of shape (nx, ny)
        Probability of being traversable per cell, indexed ``[ix, iy]`` (see the module
        docstring for the layouts written); NaN = unknown.
    origin_xy_m : (float, float)
        Lower-left corner (min x, min y) of cell (0, 0) in ``frame_id``.
    cell_size_m : float
    entropy, elevation : ndarray of shape (nx, ny), optional
        Normalised entropy in [0, 1] and elevation in metres; extra GridMap layers.
    frame_id : str
        Frame of the map (``odom``: labels and maps are accumulated in ``odom``).
    stamp_ns : int
        Stamp of the map messages.
    driven_path : PoseSeries, optional
        Written as a ``nav_msgs/Path`` on :data:`PATH_TOPIC`.

    Topics: :data:`MAP_TOPIC` (OccupancyGrid, latched), :data:`GRIDMAP_TOPIC` (GridMap, latched).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is false.
    ValueError
        Grids of different shapes, non-positive cell size, unknown flavour.
    """
    trav = _check_grid("traversability", traversability, None)
    assert trav is not None
    ent = _check_grid("entropy", entropy, trav.shape)
    elev = _check_grid("elevation", elevation, trav.shape)
    if not cell_size_m > 0:
        raise ValueError(f"cell_size_m must be > 0, got {cell_size_m}")
    nx, ny = trav.shape
    ox, oy = float(origin_xy_m[0]), float(origin_xy_m[1])
    w = _BagWriter(path, flavour, force, grid_map_typestore(flavour))
    ts = w.ts
    t = ts.types
    identity = np.array([0.0, 0.0, 0.0, 1.0])

    occ = occupancy_from_traversability(trav)
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=time_msg(ts, stamp_ns), resolution=float(cell_size_m), width=nx, height=ny,
        origin=pose_msg(ts, np.array([ox, oy, 0.0]), identity))
    w.topic(MAP_TOPIC, "nav_msgs/msg/OccupancyGrid", latched=True)
    w.add(MAP_TOPIC, stamp_ns, t["nav_msgs/msg/OccupancyGrid"](
        header=header_msg(ts, stamp_ns, frame_id), info=info,
        data=np.ascontiguousarray(occ.T).reshape(-1)))  # data[iy * nx + ix]

    extra = (("entropy", ent), ("elevation", elev))
    layers = [("traversability", trav)] + [(n, g) for n, g in extra if g is not None]
    dim = t["std_msgs/msg/MultiArrayDimension"]
    arrays = [t["std_msgs/msg/Float32MultiArray"](
        layout=t["std_msgs/msg/MultiArrayLayout"](
            dim=[dim(label="column_index", size=ny, stride=nx * ny),
                 dim(label="row_index", size=nx, stride=nx)], data_offset=0),
        data=grid_to_gridmap_layer(g)) for _, g in layers]
    centre = np.array([ox + 0.5 * nx * cell_size_m, oy + 0.5 * ny * cell_size_m, 0.0])
    info_kw = {"resolution": float(cell_size_m), "length_x": float(nx * cell_size_m),
               "length_y": float(ny * cell_size_m), "pose": pose_msg(ts, centre, identity)}
    body = {"layers": [n for n, _ in layers], "basic_layers": ["traversability"], "data": arrays,
            "outer_start_index": 0, "inner_start_index": 0}
    if flavour == "ros1":
        gm = t["grid_map_msgs/msg/GridMap"](
            info=t["grid_map_msgs/msg/GridMapInfo"](header=header_msg(ts, stamp_ns, frame_id),
                                                    **info_kw), **body)
    else:
        gm = t["grid_map_msgs/msg/GridMap"](header=header_msg(ts, stamp_ns, frame_id),
                                            info=t["grid_map_msgs/msg/GridMapInfo"](**info_kw),
                                            **body)
    w.topic(GRIDMAP_TOPIC, "grid_map_msgs/msg/GridMap", latched=True)
    w.add(GRIDMAP_TOPIC, stamp_ns, gm)
    if driven_path is not None and len(driven_path.stamp_ns):
        w.topic(PATH_TOPIC, "nav_msgs/msg/Path", latched=True)
        w.add(PATH_TOPIC, stamp_ns, _path_msg(ts, driven_path, stamp_ns))
    w.custom["terragp.kind"] = "traversability_map"
    return w.close()


def _covariance_6x6(cov: np.ndarray) -> np.ndarray:
    """ROS pose covariance (x, y, z, roll, pitch, yaw) from (2, 2) xy, (3, 3) x-y-yaw or (6, 6)."""
    c = np.asarray(cov, dtype=float)
    out = np.zeros((6, 6))
    if c.shape == (6, 6):
        return c.copy()
    idx = {(2, 2): [0, 1], (3, 3): [0, 1, 5]}.get(c.shape)
    if idx is None:  # pragma: no cover - checked by the caller
        raise ValueError(f"covariance must be 2x2, 3x3 or 6x6, got {c.shape}")
    out[np.ix_(idx, idx)] = c
    return out


def write_path_bag(path: str | Path, poses: PoseSeries, covariances: np.ndarray | None = None, *,
                   flavour: str = "mcap", force: bool = False,
                   path_topic: str = PREDICTED_PATH_TOPIC,
                   pose_topic: str = PREDICTED_POSE_TOPIC) -> Path:
    """Write a (predicted) trajectory as one ``nav_msgs/Path`` and, with ``covariances``, a
    ``geometry_msgs/PoseWithCovarianceStamped`` per pose.

    Parameters
    ----------
    poses : PoseSeries
        The trajectory (T poses in ``poses.frame_id``, usually ``odom``).
    covariances : ndarray of shape (T, 3, 3), (T, 2, 2) or (T, 6, 6), optional
        Per-pose covariance of (x, y, yaw), of (x, y), or the full ROS 6x6 in the order
        (x, y, z, roll, pitch, yaw); m^2 and rad^2.

    The Path message is stamped at the first pose and offered latched; the per-pose messages at
    each pose's stamp.

    Raises
    ------
    OutputExistsError, ValueError
    """
    stamps = np.asarray(poses.stamp_ns, dtype=np.int64)
    if stamps.size == 0:
        raise ValueError("poses is empty: nothing to write")
    if covariances is not None:
        cov = np.asarray(covariances, dtype=float)
        if cov.ndim != 3 or cov.shape[0] != stamps.size or cov.shape[1:] not in ((2, 2), (3, 3),
                                                                                 (6, 6)):
            raise ValueError(
                f"covariances must have shape (T, 3, 3), (T, 2, 2) or (T, 6, 6) with T = "
                f"{stamps.size} poses, got {cov.shape}"
            )
    w = _BagWriter(path, flavour, force, grid_map_typestore(flavour))
    ts = w.ts
    t = ts.types
    w.topic(path_topic, "nav_msgs/msg/Path", latched=True)
    w.add(path_topic, int(stamps[0]), _path_msg(ts, poses, int(stamps[0])))
    if covariances is not None:
        w.topic(pose_topic, "geometry_msgs/msg/PoseWithCovarianceStamped")
        for i, s in enumerate(stamps):
            w.add(pose_topic, int(s), t["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=header_msg(ts, int(s), poses.frame_id, i),
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose_msg(ts, poses.position[i], poses.orientation[i]),
                    covariance=_covariance_6x6(cov[i]).reshape(-1))))
    w.custom["terragp.kind"] = "predicted_path"
    return w.close()
