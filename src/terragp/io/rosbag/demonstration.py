"""Traversability demonstrations as bags: read them into a
:class:`~terragp.logs.DemonstrationLog`, and write one as a bag that reads back the same.

A demonstration is what the traversability pipeline learns from (seed 000): point clouds from
the robot's camera, odometry, the IMU (optional), the operator's "untraversable" joystick button
and the camera extrinsic (from ``/tf_static`` or the config); ground-truth poses are used when
present. Topics and the button come from ``config.topics`` and ``config.joy``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import CameraConfig, Config
from terragp.errors import LogReadError
from terragp.io.rosbag.decode import (
    CloudCollector,
    ImuCollector,
    JoyCollector,
    PoseCollector,
)
from terragp.io.rosbag.messages import header_msg, xyz_to_pointcloud2
from terragp.io.rosbag.reader import (
    Handler,
    check_monotonic,
    flavour_of,
    iterate_messages,
    merge_meta,
    open_bag,
    recorded_meta,
    resolve_bag_path,
    topic_connections,
)
from terragp.io.rosbag.tf import TfBuffer, tf_poses
from terragp.io.rosbag.topics import CLOUD_TYPES, IMU_TYPES, JOY_TYPES, ODOMETRY_TYPES, TF_TYPES
from terragp.io.rosbag.typestore import grid_map_typestore, with_tf_types
from terragp.io.rosbag.writer import (
    BagWriter,
    add_imu,
    add_meta,
    add_pose_series,
    add_tf_series,
    add_tf_static,
)
from terragp.logs import DemonstrationLog, PointCloudFrame, PoseSeries

__all__ = ["read_demonstration_log", "clouds_in_base_frame", "demonstration_from_collectors",
           "write_demonstration_log"]

_JOY_BUTTONS_MIN = 11  # an Xbox-style pad
_JOY_RELEASE_NS = 100_000_000  # the button is released 0.1 s after each press


# ----------------------------------------------------------------------------------- read

def read_demonstration_log(bag: str | Path, config: Config | None = None) -> DemonstrationLog:
    """Read a traversability demonstration from a bag.

    Topics (``config.topics``; any may be ``null``): ``clouds`` (``sensor_msgs/PointCloud2``,
    required), ``odometry`` (``nav_msgs/Odometry``, poses of ``base_link`` in ``odom``; with
    ``null`` the poses come from the tf tree, below), ``joy`` (``sensor_msgs/Joy``; the rising
    edges of button ``config.joy.button`` are the "untraversable" events; the button counts as
    released before the first message; with ``null`` there are no presses and
    ``meta["joystick"]`` is false), ``imu`` (``sensor_msgs/Imu``, optional), ``ground_truth``
    (``nav_msgs/Odometry``, used when present), ``tf`` and ``tf_static``
    (``tf2_msgs/TFMessage`` or ROS 1 ``tf/tfMessage``).

    Poses from the tf tree: ``T_odom_base`` from ``frames.odom`` to ``frames.base`` through any
    intermediate frames, each dynamic edge interpolated (linear position, slerp) at the cloud
    stamps and at its own samples (:class:`~terragp.io.rosbag.tf.TfBuffer`); a cloud further
    than ``timing.odometry_tolerance_s`` outside the recorded transforms has no pose.

    Clouds stay in their own frame (``PointCloudFrame.frame_id``); ``camera_extrinsic`` maps
    them to the base frame (``camera.base_frame``, default ``frames.base``). With
    ``camera.source: auto`` it comes from the tf tree (static, or dynamic: a lidar frame reached
    through ``/tf``) when it chains the base to the clouds' header frame, else from
    ``config.camera``; a dynamic transform that changes during the bag moves each cloud into the
    base frame at its own stamp (the extrinsic is then the identity).
    ``meta["camera_extrinsic_source"]`` and ``meta["pose_source"]`` say which was used.
    Non-finite points are dropped.

    Parameters
    ----------
    bag : str or Path
        A ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP).
    config : Config, optional
        Defaults to :class:`~terragp.config.Config()`.

    Returns
    -------
    DemonstrationLog

    Raises
    ------
    LogReadError
        Corrupt or truncated bag; missing topic (the message names those of the right type, or
        says that the bag has none); wrong message type on a topic; an empty cloud; time going
        backwards on a topic; a cloud without a pose within ``timing.odometry_tolerance_s``; a
        joystick without the configured button; no tf chain for the poses or the extrinsic.
    """
    cfg = config or Config()
    path = resolve_bag_path(bag)
    tp = cfg.topics
    if tp.clouds is None:
        raise LogReadError(
            f"{path}: topics.clouds is null, but a traversability demonstration needs point "
            f"clouds: set topics.clouds to a sensor_msgs/PointCloud2 topic "
            f"(`terragp bag inspect {path}` lists them)")
    with open_bag(path) as reader:
        conns = topic_connections(reader, path, tp.clouds, CLOUD_TYPES, "point clouds",
                                  "topics.clouds")
        if tp.odometry is not None:
            conns += topic_connections(
                reader, path, tp.odometry, ODOMETRY_TYPES, "odometry", "topics.odometry",
                absent=f"or set topics.odometry: null to take the poses from the tf tree "
                f"({cfg.frames.odom} -> {cfg.frames.base}, frames.odom and frames.base)")
        if tp.joy is not None:
            conns += topic_connections(
                reader, path, tp.joy, JOY_TYPES, "joystick", "topics.joy",
                absent="or set topics.joy: null to train without button presses (driven "
                "patches traversable, untraversable ones from weak GESTALT labels)")
        if tp.imu is not None:
            conns += topic_connections(reader, path, tp.imu, IMU_TYPES, "IMU", "topics.imu",
                                       absent="or set topics.imu: null if the robot has no IMU")
        # the robot's own odometry is no ground truth (and one topic has one handler)
        gt_topic = tp.ground_truth if tp.ground_truth not in (None, tp.odometry) and any(
            c.topic == tp.ground_truth for c in reader.connections) else None
        if gt_topic is not None:
            conns += topic_connections(reader, path, gt_topic, ODOMETRY_TYPES, "ground truth",
                                       "topics.ground_truth")
        tf = TfBuffer(cfg)
        handlers: dict[str, Handler] = {}
        conns += _tf_connections(reader, path, cfg, handlers, tf)
        clouds, odom = CloudCollector(cfg), PoseCollector(cfg)
        joy, imu, gt = JoyCollector(cfg), ImuCollector(cfg), PoseCollector(cfg)
        handlers[tp.clouds] = clouds
        for topic, collector in ((tp.odometry, odom), (tp.joy, joy), (tp.imu, imu),
                                 (gt_topic, gt)):
            if topic is not None:
                handlers[topic] = collector
        counts = iterate_messages(reader, path, handlers, conns)
        recorded = recorded_meta(reader, path)

    return demonstration_from_collectors(path, cfg, clouds, odom, tf, joy, imu, counts,
                                         gt if gt_topic is not None else None, gt_topic,
                                         recorded)


def demonstration_from_collectors(path: Path, cfg: Config, clouds: CloudCollector,
                                  odom: PoseCollector, tf: TfBuffer, joy: JoyCollector,
                                  imu: ImuCollector, counts: dict[str, int],
                                  gt: PoseCollector | None = None, gt_topic: str | None = None,
                                  recorded: dict[str, Any] | None = None) -> DemonstrationLog:
    """The :class:`~terragp.logs.DemonstrationLog` of messages already collected: what
    :func:`read_demonstration_log` does once a bag is read, and what the live node
    (:mod:`terragp.ros2`) does with the messages it received (``path`` then names the source in
    the errors). The checks, the pose source and the extrinsic are those of
    :func:`read_demonstration_log`; ``counts`` holds the messages per topic."""
    tp = cfg.topics
    frames = _checked_clouds(clouds, path, cfg)
    cloud_frame = frames[0].frame_id
    if tp.odometry is not None:
        poses, pose_source = odom.series(path, tp.odometry), f"odometry {tp.odometry}"
    else:
        poses, pose_source = tf_poses(tf, path, cfg,
                                      np.array([c.stamp_ns for c in frames], dtype=np.int64))
    frames, dropped = _check_clouds_have_odometry(frames, poses, path, cfg,
                                                  tp.odometry is not None)
    extrinsic, source, frames, dropped_tf = _extrinsic(tf, frames, cloud_frame, path, cfg)
    buttons = (joy.rising_edges(path, tp.joy, counts.get(tp.joy, 0)) if tp.joy is not None
               else np.zeros(0, dtype=np.int64))
    imu_series, imu_info = (imu.series(path, tp.imu) if tp.imu is not None else (None, {}))
    ground_truth = gt.series(path, gt_topic) if gt is not None and gt_topic else None

    meta = merge_meta(recorded or {}, {
        "source": str(path),
        "flavour": flavour_of(path),
        "topics": {"clouds": tp.clouds, "odometry": tp.odometry, "joy": tp.joy, "imu": tp.imu,
                   "ground_truth": gt_topic, "tf": tp.tf, "tf_static": tp.tf_static},
        "joy_button": cfg.joy.button,
        "joystick": tp.joy is not None,
        "pose_source": pose_source,
        "camera_extrinsic_source": source,
        "camera_extrinsic_default": source == "config" and cfg.camera == CameraConfig(
            base_frame=cfg.camera.base_frame, source=cfg.camera.source),
        "clouds_dropped_empty": len(clouds.empty),
        "clouds_dropped_without_odometry": dropped + dropped_tf,
        **imu_info,
    })
    return DemonstrationLog(clouds=frames, odometry=poses, imu=imu_series,
                            button_stamps_ns=buttons, camera_extrinsic=extrinsic,
                            ground_truth=ground_truth, meta=meta)


def _tf_connections(reader: Any, path: Path, cfg: Config, handlers: dict[str, Handler],
                    tf: TfBuffer) -> list[Any]:
    """The tf topics to read (and their handlers): those in the bag, plus a clear error when
    the poses or ``camera.source`` need one that is absent."""
    tp = cfg.topics
    out: list[Any] = []
    present = {t for t in (tp.tf, tp.tf_static) if t is not None and any(
        c.topic == t and c.msgtype in TF_TYPES for c in reader.connections)}
    if tp.odometry is None and not present:
        if tp.tf is None and tp.tf_static is None:
            raise LogReadError(
                f"{path}: topics.odometry, topics.tf and topics.tf_static are all null, so there "
                f"is no pose source: set topics.odometry to a nav_msgs/Odometry topic or "
                f"topics.tf to the tf topic")
        topic_connections(reader, path, tp.tf or tp.tf_static or "", TF_TYPES,
                          "poses (topics.odometry is null: the tf tree)",
                          "topics.tf" if tp.tf else "topics.tf_static",
                          absent="or set topics.odometry to a nav_msgs/Odometry topic")
    if cfg.camera.source == "tf_static":
        if tp.tf_static is None:
            raise LogReadError("camera.source is tf_static but topics.tf_static is null; set "
                               "topics.tf_static or camera.source: auto")
        topic_connections(reader, path, tp.tf_static, TF_TYPES, "static transforms",
                          "topics.tf_static")
    if cfg.camera.source == "tf_tree" and not present:
        raise LogReadError(
            f"{path}: camera.source is tf_tree but the bag has neither {tp.tf} nor "
            f"{tp.tf_static} as tf2_msgs/TFMessage; set camera.source: auto or config")
    if cfg.camera.source == "config" and tp.odometry is not None:
        return out  # nothing needs the tree
    for topic in sorted(present):
        out += [c for c in reader.connections if c.topic == topic and c.msgtype in TF_TYPES]
        handlers[topic] = tf.static if topic == tp.tf_static else tf.dynamic
    return out


def _checked_clouds(clouds: CloudCollector, path: Path, cfg: Config) -> list[PointCloudFrame]:
    """The non-empty clouds, in time order and one frame (errors otherwise)."""
    tp = cfg.topics
    if clouds.count == 0:
        raise LogReadError(f"{path}: topic {tp.clouds} holds no point clouds")
    if clouds.empty and not cfg.timing.skip_empty_clouds:
        i, s = clouds.empty[0]
        raise LogReadError(
            f"{path}: cloud {i} on {tp.clouds} (stamp {s / 1e9:.9f} s) has no finite point "
            f"({len(clouds.empty)} of {clouds.count} clouds are empty); check the stereo "
            f"pipeline, or set timing.skip_empty_clouds: true to drop them"
        )
    if not clouds.frames:
        raise LogReadError(f"{path}: all {clouds.count} clouds on {tp.clouds} are empty")
    frames = clouds.frames
    check_monotonic(np.array([c.stamp_ns for c in frames], dtype=np.int64), path,
                    str(tp.clouds))
    cloud_frames = sorted({c.frame_id for c in frames})
    if len(cloud_frames) > 1:
        raise LogReadError(
            f"{path}: clouds on {tp.clouds} come in several frames ({', '.join(cloud_frames)}); "
            f"terragp needs one camera frame per topic"
        )
    return frames


#: A dynamic extrinsic that moves less than this (m, rad) over the bag is one transform.
_EXTRINSIC_STILL = 1e-6


def _extrinsic(tf: TfBuffer, frames: list[PointCloudFrame], cloud_frame: str, path: Path,
               cfg: Config) -> tuple[np.ndarray, str, list[PointCloudFrame], int]:
    """``T_base_cloud``, where it came from, the clouds (moved into the base frame when the
    transform changes during the bag) and the clouds dropped for want of a transform."""
    tp, base, src = cfg.topics, cfg.base_frame, cfg.camera.source
    if cloud_frame == base:
        return np.eye(4), "identity (clouds already in base frame)", frames, 0
    chain = None
    if src in ("auto", "tf_tree", "tf_static"):
        chain = tf.chain(base, cloud_frame, static_only=src == "tf_static")
    if chain is None:
        if src in ("tf_static", "tf_tree"):
            raise LogReadError(
                f"{path}: the tf tree has no transform chain from {base!r} to the clouds' frame "
                f"{cloud_frame!r} (transforms: {tf.describe_edges()}); set camera.source: "
                f"config and give the extrinsic, or fix camera.base_frame / frames.base")
        return cfg.camera.extrinsic(), "config", frames, 0
    if chain.is_static:
        T0 = tf.lookup(chain, np.zeros(1, dtype=np.int64), 0)[0][0]
        return T0, f"{tp.tf_static}", frames, 0
    stamps = np.array([c.stamp_ns for c in frames], dtype=np.int64)
    T, valid = tf.lookup(chain, stamps, round(cfg.timing.odometry_tolerance_s * 1e9))
    if not valid.all() and not cfg.timing.skip_clouds_without_odometry:
        i = int(np.flatnonzero(~valid)[0])
        raise LogReadError(
            f"{path}: cloud {i} (stamp {stamps[i] / 1e9:.9f} s) has no transform "
            f"{chain.describe()} within timing.odometry_tolerance_s; set "
            f"timing.skip_clouds_without_odometry: true to drop such clouds")
    if not valid.any():
        raise LogReadError(f"{path}: no cloud has a transform {chain.describe()} within "
                           f"timing.odometry_tolerance_s")
    kept = [c for c, v in zip(frames, valid, strict=True) if v]
    T = T[valid]
    if np.abs(T - T[0]).max() <= _EXTRINSIC_STILL:
        return T[0], f"{tp.tf} ({chain.describe()}, constant)", kept, int((~valid).sum())
    moved = [PointCloudFrame(stamp_ns=c.stamp_ns, frame_id=base,
                             points=np.asarray(c.points, dtype=float) @ Tk[:3, :3].T + Tk[:3, 3])
             for c, Tk in zip(kept, T, strict=True)]
    return np.eye(4), f"{tp.tf} ({chain.describe()}, per cloud)", moved, int((~valid).sum())


def clouds_in_base_frame(log: DemonstrationLog, base_frame: str = "base_link"
                         ) -> list[PointCloudFrame]:
    """The log's clouds moved into ``base_frame`` by ``log.camera_extrinsic``.

    ``p_base = R p_camera + t`` with ``T_base_camera = [[R, t], [0, 1]]``; an optical-frame point
    on the optical axis (0, 0, d) lands ahead of the robot. Clouds already in ``base_frame`` are
    returned unchanged.
    """
    t = np.asarray(log.camera_extrinsic, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"camera_extrinsic must be (4, 4), got {t.shape}")
    rot, trans = t[:3, :3], t[:3, 3]
    out = []
    for c in log.clouds:
        if c.frame_id == base_frame:
            out.append(c)
            continue
        pts = np.asarray(c.points, dtype=float) @ rot.T + trans  # (N, 3)
        out.append(PointCloudFrame(stamp_ns=c.stamp_ns, points=pts, frame_id=base_frame))
    return out


def _check_clouds_have_odometry(clouds: list[PointCloudFrame], odom: PoseSeries, bag: Path,
                                cfg: Config, from_odometry: bool = True
                                ) -> tuple[list[PointCloudFrame], int]:
    what = "odometry" if from_odometry else "tf pose"
    tol_ns = round(cfg.timing.odometry_tolerance_s * 1e9)
    st = odom.stamp_ns
    kept, dropped = [], 0
    for i, c in enumerate(clouds):
        j = int(np.searchsorted(st, c.stamp_ns))
        near = [abs(int(st[k]) - c.stamp_ns) for k in (j - 1, j) if 0 <= k < st.size]
        gap = min(near)
        if gap <= tol_ns:
            kept.append(c)
            continue
        if cfg.timing.skip_clouds_without_odometry:
            dropped += 1
            continue
        raise LogReadError(
            f"{bag}: no {what} within {cfg.timing.odometry_tolerance_s} s of cloud {i} "
            f"(stamp {c.stamp_ns / 1e9:.9f} s; nearest {what} {gap / 1e9:.3f} s away; {what} "
            f"spans {st[0] / 1e9:.3f}-{st[-1] / 1e9:.3f} s). Raise timing.odometry_tolerance_s, "
            f"set timing.skip_clouds_without_odometry: true, or check that both topics use the "
            f"same clock"
        )
    if not kept:
        raise LogReadError(
            f"{bag}: none of the {len(clouds)} clouds has a {what} within "
            f"{cfg.timing.odometry_tolerance_s} s; check that clouds and {what}s share a clock"
        )
    return kept, dropped



# ---------------------------------------------------------------------------------- write

def write_demonstration_log(log: DemonstrationLog, path: str | Path, flavour: str = "mcap",
                            config: Config | None = None, force: bool = False) -> Path:
    """Write a :class:`~terragp.logs.DemonstrationLog` as a bag that
    :func:`~terragp.io.read_demonstration_log` (with the same ``config``) reads back.

    Topics (``config.topics``): clouds as ``sensor_msgs/PointCloud2`` (float32 x, y, z, in each
    cloud's ``frame_id``), odometry and ground truth as ``nav_msgs/Odometry``, IMU as
    ``sensor_msgs/Imu`` (covariances all zero = unknown; ``orientation_covariance[0] = -1`` when
    the log has no orientation), each button press as a ``sensor_msgs/Joy`` message with button
    ``config.joy.button`` pressed, then released 0.1 s later, and the camera extrinsic as a
    static transform ``base frame -> cloud frame`` on ``topics.tf_static``. A ``null`` topic is
    not written; with ``topics.odometry: null`` the poses go to ``topics.tf`` as dynamic
    transforms ``odom -> base_link`` (a bag with tf and no odometry). ``log.meta``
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
    if tp.clouds is None or (tp.odometry is None and tp.tf is None):
        raise ValueError("a demonstration bag needs topics.clouds, and topics.odometry or "
                         "topics.tf for the poses; set them to topic names")
    w = BagWriter(path, flavour, force, with_tf_types(grid_map_typestore(flavour)))
    ts = w.ts
    w.topic(tp.clouds, "sensor_msgs/msg/PointCloud2")
    for i, c in enumerate(log.clouds):
        w.add(tp.clouds, c.stamp_ns, xyz_to_pointcloud2(ts, c.points, c.stamp_ns, c.frame_id, i))
    if tp.odometry is not None:
        add_pose_series(w, tp.odometry, log.odometry)
    elif tp.tf is not None:  # no odometry topic: the poses as odom -> base_link on /tf
        add_tf_series(w, tp.tf, log.odometry)
    if log.imu is not None and tp.imu is not None:
        add_imu(w, tp.imu, log.imu)
    if log.ground_truth is not None and tp.ground_truth is not None:
        add_pose_series(w, tp.ground_truth, log.ground_truth)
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
    joy_topic = tp.joy
    if joy_topic is None:  # a demonstration without a joystick: no presses recorded
        events = []
    else:
        w.topic(joy_topic, "sensor_msgs/msg/Joy")
    for seq, (stamp, state) in enumerate(events):
        buttons = np.zeros(n_buttons, dtype=np.int32)
        buttons[cfg.joy.button] = state
        w.add(str(joy_topic), stamp, joy_cls(header=header_msg(ts, stamp, "joy", seq),
                                     axes=np.zeros(8, dtype=np.float32), buttons=buttons))
    frames = sorted({c.frame_id for c in log.clouds})
    if len(frames) == 1 and frames[0] != cfg.base_frame and tp.tf_static is not None:
        add_tf_static(w, tp.tf_static, cfg.base_frame, frames[0], log.camera_extrinsic, t0)
    add_meta(w, "demonstration", {"meta": log.meta})
    return w.close()

