"""Motion drives as bags: read them into a :class:`~terragp.logs.DriveLog`, and write one as a
bag that reads back the same.

A drive is what the motion pipeline learns from and predicts (seed 001): the twist commands, the
IMU (its vertical acceleration is the vibration signal) and the odometry pose; a bag written by
terragp also carries the per-step terrain labels. Topics come from ``config.topics``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terragp.config import Config
from terragp.errors import LogReadError
from terragp.io.rosbag.decode import CommandCollector, ImuCollector, PoseCollector
from terragp.io.rosbag.messages import header_msg
from terragp.io.rosbag.reader import (
    Handler,
    flavour_of,
    iterate_messages,
    merge_meta,
    open_bag,
    recorded_meta,
    resolve_bag_path,
    topic_connections,
)
from terragp.io.rosbag.tf import TfBuffer, tf_poses
from terragp.io.rosbag.topics import COMMAND_TYPES, IMU_TYPES, ODOMETRY_TYPES, TF_TYPES
from terragp.io.rosbag.typestore import grid_map_typestore, with_tf_types
from terragp.io.rosbag.writer import (
    BagWriter,
    add_imu,
    add_meta,
    add_pose_series,
    add_tf_series,
)
from terragp.logs import DriveLog, PoseSeries

__all__ = ["read_drive_log", "write_drive_log"]


# ----------------------------------------------------------------------------------- read

def read_drive_log(bag: str | Path, config: Config | None = None,
                   terrain: str | None = None, require_odometry: bool = True) -> DriveLog:
    """Read a motion drive from a bag.

    Topics (``config.topics``): ``cmd`` (``geometry_msgs/Twist`` or ``TwistStamped``, per
    ``config.motion.command_type``; ``linear.x`` m/s and ``angular.z`` rad/s), ``imu``
    (``sensor_msgs/Imu``, required: its vertical acceleration, gravity included, is the vibration
    signal) and ``odometry`` (``nav_msgs/Odometry``: the measured pose in ``odom``; with
    ``topics.odometry: null`` the tf chain ``frames.odom`` -> ``frames.base`` at its own
    samples, :func:`~terragp.io.rosbag.tf.tf_poses`; ``meta["pose_source"]`` says which).

    Parameters
    ----------
    bag : str or Path
        A ROS 1 ``.bag`` file or a ROS 2 bag folder.
    config : Config, optional
    terrain : str, optional
        Terrain label of the whole drive (``motion train --bag BAG:TERRAIN``); fills
        ``DriveLog.terrain`` for every command step. Without it, a bag written by
        :func:`~terragp.io.write_drive_log` gives back its per-step labels, if it had any.
    require_odometry : bool
        With ``False``, a bag without the ``odometry`` topic is read too (a drive to predict
        needs only commands and IMU): its pose is then a single placeholder, the origin at the
        first command. An odometry topic of the wrong type is an error either way.
        ``meta["odometry"]`` says whether the pose was read.

    Raises
    ------
    LogReadError
        As :func:`~terragp.io.read_demonstration_log`, plus no command messages.
    """
    cfg = config or Config()
    path = resolve_bag_path(bag)
    tp = cfg.topics
    if tp.imu is None:
        raise LogReadError("a drive needs an IMU: set topics.imu to your sensor_msgs/Imu topic")
    if tp.cmd is None:
        raise LogReadError("topics.cmd is null, but a drive needs its commands: set topics.cmd "
                           "to a geometry_msgs/Twist or TwistStamped topic")
    tf = TfBuffer(cfg)
    accepted = COMMAND_TYPES if cfg.motion.command_type == "auto" else (
        f"geometry_msgs/msg/{cfg.motion.command_type}",)
    with open_bag(path) as reader:
        conns = topic_connections(reader, path, tp.cmd, accepted, "drive commands", "topics.cmd")
        conns += topic_connections(reader, path, tp.imu, IMU_TYPES, "IMU", "topics.imu")
        has_odom = tp.odometry is not None and (
            require_odometry or any(c.topic == tp.odometry for c in reader.connections))
        tf_topics = {t for t in (tp.tf, tp.tf_static) if tp.odometry is None and t is not None
                     and any(c.topic == t and c.msgtype in TF_TYPES for c in reader.connections)}
        if tp.odometry is None and require_odometry and tp.tf not in tf_topics:
            no_tf = ("topics.tf is null too" if tp.tf is None
                     else f"the bag has no {tp.tf} (tf2_msgs/TFMessage)")
            raise LogReadError(
                f"{path}: topics.odometry is null and {no_tf}, but training a motion model "
                f"needs the measured poses: set topics.odometry to a nav_msgs/Odometry topic, "
                f"or topics.tf to the tf topic")
        cmd, imu, odom = CommandCollector(cfg), ImuCollector(cfg), PoseCollector(cfg)
        handlers: dict[str, Handler] = {tp.cmd: cmd, tp.imu: imu}
        if has_odom and tp.odometry is not None:
            conns += topic_connections(reader, path, tp.odometry, ODOMETRY_TYPES, "odometry",
                                       "topics.odometry")
            handlers[tp.odometry] = odom
        for topic in sorted(tf_topics):  # poses from the tf tree (frames.odom -> frames.base)
            conns += [c for c in reader.connections if c.topic == topic
                      and c.msgtype in TF_TYPES]
            handlers[topic] = tf.static if topic == tp.tf_static else tf.dynamic
        iterate_messages(reader, path, handlers, conns)
        recorded = recorded_meta(reader, path)

    commands = cmd.series(path, tp.cmd)
    stamps = commands.stamp_ns
    imu_series, imu_info = imu.series(path, tp.imu)
    pose_source = None
    if has_odom and tp.odometry is not None:
        pose, pose_source = odom.series(path, tp.odometry), f"odometry {tp.odometry}"
    elif tp.tf in tf_topics:
        pose, pose_source = tf_poses(tf, path, cfg)
        has_odom = True
    else:  # placeholder: standing at the origin of odom at the first command
        pose = PoseSeries(stamp_ns=stamps[:1], position=np.zeros((1, 3)),
                          orientation=np.array([[0.0, 0.0, 0.0, 1.0]]))
    labels = None if terrain is None else np.full(stamps.size, str(terrain))
    recorded_terrain = recorded.get("terrain")
    if (labels is None and isinstance(recorded_terrain, list)
            and len(recorded_terrain) == stamps.size):
        labels = np.asarray([str(x) for x in recorded_terrain])  # per-step labels of a terragp bag
    meta = merge_meta(recorded, {
        "source": str(path), "flavour": flavour_of(path),
        "topics": {"cmd": tp.cmd, "imu": tp.imu, "odometry": tp.odometry if has_odom else None},
        "terrain": terrain, "recorded_track_width_m": recorded.get("track_width_m"),
        "odometry": bool(has_odom), "pose_source": pose_source, **imu_info})
    return DriveLog(commands=commands, imu=imu_series, pose=pose,
                    track_width_m=cfg.motion.track_width_m, terrain=labels, meta=meta)


# ---------------------------------------------------------------------------------- write

def write_drive_log(log: DriveLog, path: str | Path, flavour: str = "mcap",
                    config: Config | None = None, force: bool = False) -> Path:
    """Write a :class:`~terragp.logs.DriveLog` as a bag that
    :func:`~terragp.io.read_drive_log` reads back.

    Commands go to ``topics.cmd`` as ``geometry_msgs/TwistStamped`` (or plain ``Twist`` when
    ``config.motion.command_type`` is ``"Twist"``), the IMU to ``topics.imu`` as
    ``sensor_msgs/Imu`` and the pose to ``topics.odometry`` as ``nav_msgs/Odometry`` (with
    ``topics.odometry: null``: to ``topics.tf`` as ``odom -> base_link`` transforms). The
    per-step terrain labels (if any), the track width and ``log.meta`` travel as JSON on
    :data:`META_TOPIC`; :func:`~terragp.io.read_drive_log` restores the labels.

    Raises
    ------
    OutputExistsError, ValueError
        As :func:`~terragp.io.write_demonstration_log`.
    """
    cfg = config or Config()
    tp = cfg.topics
    if tp.imu is None or tp.cmd is None:
        raise ValueError("a drive log needs topics.imu and topics.cmd; set them to topic names")
    w = BagWriter(path, flavour, force, with_tf_types(grid_map_typestore(flavour)))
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
    add_imu(w, tp.imu, log.imu)
    if tp.odometry is not None:
        add_pose_series(w, tp.odometry, log.pose)
    elif tp.tf is not None:  # no odometry topic: the pose as odom -> base_link on /tf
        add_tf_series(w, tp.tf, log.pose)
    add_meta(w, "drive", {
        "meta": log.meta, "track_width_m": float(log.track_width_m),
        "terrain": None if log.terrain is None else [str(x) for x in log.terrain]})
    return w.close()
