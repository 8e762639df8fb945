"""Write ROS bags: the flavour and target checks, the all-or-nothing bag writer, and the
messages every terragp bag shares (odometry, IMU, a static transform, provenance).

Flavours: ``"mcap"`` (ROS 2 MCAP, the default: Foxglove and ``ros2 bag`` open it), ``"sqlite3"``
(ROS 2 ``.db3``) and ``"ros1"`` (a ``.bag`` file). ROS 2 bags are written in rosbag2 format
version 8, which replays on Humble and later; a ROS 2 bag is a folder, a ROS 1 bag a file whose
name must end in ``.bag``. Message definitions are embedded, so any reader opens the bags without
a typestore.

Writing is all-or-nothing: the bag is written under a temporary name beside ``path`` and moved
into place when complete. An existing ``path`` is an :class:`~terragp.errors.OutputExistsError`
unless ``force``; even with ``force`` only a file or a ROS 2 bag folder is replaced.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import _test_pause, check_output_file, deferred_signals
from terragp.errors import OutputExistsError
from terragp.io.rosbag.messages import header_msg, odometry_msg
from terragp.io.rosbag.topics import META_TOPIC
from terragp.io.rosbag.typestore import FLAVOURS, with_tf_types
from terragp.logs import ImuSeries, PoseSeries

__all__ = [
    "check_flavour",
    "check_target",
    "BagWriter",
    "add_pose_series",
    "add_imu",
    "add_tf_static",
    "add_tf_series",
    "add_meta",
]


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
    """Check that a bag may be written at ``path``: nothing may be there (not even a dangling
    symbolic link) unless ``force``.

    The existence check is :func:`terragp._outdir.check_output_file`'s; on top of it, even with
    ``force`` a folder that is not a ROS 2 bag (no ``metadata.yaml``) is refused.

    Raises
    ------
    OutputExistsError
    """
    path = check_output_file(path, force)
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise OutputExistsError(
            f"{path} is a folder that is not a ROS 2 bag; refusing to replace it even with force"
        )


class BagWriter:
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
        """Write everything; return the bag's path.

        Not :func:`terragp._outdir.atomic_write`: a ROS 2 bag is a folder whose storage file is
        named after it (``name/name.mcap``), and the rosbags writers create their target
        themselves, so the bag is written under its final name inside a hidden staging folder,
        then moved into place (after replacing an old bag when ``force``).
        """
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{self.path.name}.terragp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            staged = tmp / self.path.name
            self._write_into(staged)
            _test_pause("bag")
            # the old bag is moved aside only now, and put back if the move fails; an interrupt
            # waits until the new bag is in place
            with deferred_signals():
                try:
                    check_target(self.path, self.force)
                    old = tmp / f"{self.path.name}.old"
                    if os.path.lexists(self.path):
                        os.replace(self.path, old)  # a symbolic link itself, not its target
                    try:
                        os.replace(staged, self.path)
                    except BaseException:
                        if os.path.lexists(old):
                            os.replace(old, self.path)
                        raise
                finally:
                    shutil.rmtree(tmp, ignore_errors=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return self.path


# -------------------------------------------------------------------- shared message series

def add_pose_series(w: BagWriter, topic: str, poses: PoseSeries) -> None:
    """``poses`` as ``nav_msgs/Odometry`` on ``topic`` (zero twist, unknown covariances)."""
    w.topic(topic, "nav_msgs/msg/Odometry")
    for i, stamp in enumerate(np.asarray(poses.stamp_ns, dtype=np.int64)):
        w.add(topic, int(stamp), odometry_msg(w.ts, int(stamp), poses.frame_id,
                                              poses.child_frame_id, poses.position[i],
                                              poses.orientation[i], i))


def add_imu(w: BagWriter, topic: str, imu: ImuSeries) -> None:
    """``imu`` as ``sensor_msgs/Imu`` on ``topic``: covariances all zero (unknown), and
    ``orientation_covariance[0] = -1`` (not provided) when the series has no orientation."""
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


def _transform_stamped(ts: Any, stamp: int, parent: str, child: str, t_pc: np.ndarray) -> Any:
    from scipy.spatial.transform import Rotation

    t = ts.types
    q = Rotation.from_matrix(np.asarray(t_pc)[:3, :3]).as_quat()
    p = np.asarray(t_pc)[:3, 3]
    return t["geometry_msgs/msg/TransformStamped"](
        header=header_msg(ts, stamp, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                       z=float(q[2]), w=float(q[3]))))


def add_tf_static(w: BagWriter, topic: str, parent: str, child: str, t_pc: np.ndarray,
                  stamp: int) -> None:
    """The transform ``T_parent_child`` (4x4) as a latched ``tf2_msgs/TFMessage`` on ``topic``."""
    ts = with_tf_types(w.ts)
    tr = _transform_stamped(ts, stamp, parent, child, t_pc)
    w.topic(topic, "tf2_msgs/msg/TFMessage", latched=True)
    w.add(topic, stamp, ts.types["tf2_msgs/msg/TFMessage"](transforms=[tr]))


def add_tf_series(w: BagWriter, topic: str, poses: PoseSeries) -> None:
    """``poses`` as dynamic transforms ``frame_id -> child_frame_id`` (one
    ``tf2_msgs/TFMessage`` per pose) on ``topic``, as a robot without an odometry topic
    records them on ``/tf``."""
    from scipy.spatial.transform import Rotation

    ts = with_tf_types(w.ts)
    w.topic(topic, "tf2_msgs/msg/TFMessage")
    rot = Rotation.from_quat(np.asarray(poses.orientation, dtype=float)).as_matrix()
    for i, stamp in enumerate(np.asarray(poses.stamp_ns, dtype=np.int64)):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rot[i], poses.position[i]
        tr = _transform_stamped(ts, int(stamp), poses.frame_id, poses.child_frame_id, m)
        w.add(topic, int(stamp), ts.types["tf2_msgs/msg/TFMessage"](transforms=[tr]))


def _json_default(obj: Any) -> Any:
    # provenance is for people: numpy values as numbers and lists, anything else as its str
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _meta_json(meta: dict) -> str:
    return json.dumps(meta, default=_json_default, sort_keys=True)


def add_meta(w: BagWriter, kind: str, payload: dict[str, Any]) -> None:
    """Provenance as one latched ``std_msgs/String`` of JSON on :data:`META_TOPIC` (all flavours)
    and, for ROS 2, in ``metadata.yaml``'s ``custom_data``."""
    text = _meta_json({"kind": kind, **payload})
    w.topic(META_TOPIC, "std_msgs/msg/String", latched=True)
    stamp = min((m[0] for m in w.messages), default=0)
    w.add(META_TOPIC, stamp, w.ts.types["std_msgs/msg/String"](data=text))
    w.custom["terragp.kind"] = kind
    if len(text) < 100_000:
        w.custom["terragp.meta"] = text

