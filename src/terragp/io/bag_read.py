"""Read ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 and MCAP) into terragp's neutral logs.

All three flavours go through ``rosbags.highlevel.AnyReader``; nothing of ROS needs to be
installed. A ROS 1 bag is a ``.bag`` file; a ROS 2 bag is a folder holding ``metadata.yaml``
(the ``.db3`` or ``.mcap`` file inside it is accepted too and resolved to its folder).

* :func:`read_demonstration_log` -> :class:`~terragp.logs.DemonstrationLog` (clouds, odometry,
  IMU, joystick button presses, camera extrinsic): the input of the traversability pipeline.
* :func:`read_drive_log` -> :class:`~terragp.logs.DriveLog` (twist commands, IMU, odometry pose):
  the input of the motion pipeline.
* :func:`inspect_bag` -> :class:`BagReport`: topics, types, counts, rates, time span, and which
  topics terragp would use for what.

Every problem a user's bag can have is a :class:`~terragp.errors.LogReadError` whose message says
what is wrong and what to change (usually a key of :class:`~terragp.config.Config`).

Times are integer nanoseconds. Messages are stamped by ``header.stamp`` (falling back to the
bag's receive time when it is zero, and always for ``geometry_msgs/Twist``, which has no header).
"""

from __future__ import annotations

from collections import defaultdict, deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config
from terragp.errors import LogReadError
from terragp.io.ros_msgs import pointcloud2_to_xyz, require_rosbags, stamp_of
from terragp.logs import (
    CommandSeries,
    DemonstrationLog,
    DriveLog,
    ImuSeries,
    PointCloudFrame,
    PoseSeries,
)

__all__ = [
    "open_bag",
    "read_map_bag",
    "MapGrids",
    "read_demonstration_log",
    "clouds_in_base_frame",
    "read_drive_log",
    "inspect_bag",
    "BagReport",
    "TopicSummary",
    "RoleReport",
    "CLOUD_TYPES",
    "ODOMETRY_TYPES",
    "IMU_TYPES",
    "JOY_TYPES",
    "COMMAND_TYPES",
]

CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)
IMU_TYPES = ("sensor_msgs/msg/Imu",)
JOY_TYPES = ("sensor_msgs/msg/Joy",)
COMMAND_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")

_REINDEX_HINT = (
    "the bag may be truncated or corrupt (a recording that was killed?): try `rosbag reindex` "
    "(ROS 1) or `ros2 bag reindex` (ROS 2) on a copy, or record it again"
)


# ----------------------------------------------------------------------------- opening

def _resolve_bag_path(bag: str | Path) -> Path:
    p = Path(bag)
    if not p.exists():
        raise LogReadError(f"bag {p} not found (a ROS 1 .bag file or a ROS 2 bag folder)")
    if p.is_file() and p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").exists():
        return p.parent
    if p.is_file() and p.suffix != ".bag":
        raise LogReadError(
            f"{p} is neither a ROS 1 bag (a file ending in .bag) nor a ROS 2 bag (a folder "
            f"holding metadata.yaml and its .db3 or .mcap file); a bare .mcap or .db3 needs "
            f"its metadata.yaml: run `ros2 bag reindex` on its folder"
        )
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise LogReadError(
            f"{p} is a folder without metadata.yaml, so not a ROS 2 bag; point at the bag folder "
            f"itself, or run `ros2 bag reindex {p}` if metadata.yaml was lost"
        )
    return p


def _flavour_of(path: Path) -> str:
    if path.suffix == ".bag" and path.is_file():
        return "ros1"
    try:
        import yaml

        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
        return str(meta["rosbag2_bagfile_information"]["storage_identifier"])
    except Exception:  # noqa: BLE001 - only a label for reports: never fail on it
        return "ros2"


@contextmanager
def open_bag(bag: str | Path) -> Iterator[Any]:
    """Open a bag of any flavour as an opened ``rosbags.highlevel.AnyReader``.

    Raises
    ------
    LogReadError
        Missing path, not a bag, corrupt or truncated bag.
    RosbagsNotInstalledError
        ``rosbags`` is not installed (``pip install "terragp[ros]"``).
    """
    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = _resolve_bag_path(bag)
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" and path.is_file() else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except LogReadError:
        raise
    except Exception as err:  # rosbags raises many error types on a damaged file
        raise LogReadError(f"cannot open bag {path}: {err}; {_REINDEX_HINT}") from err
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a damaged bag must not mask the first error
            pass


def _topic_list(reader: Any) -> str:
    seen = {}
    for c in reader.connections:
        seen.setdefault(c.topic, c.msgtype)
    if not seen:
        return "none (the bag is empty)"
    return ", ".join(f"{t} ({_short(m)})" for t, m in sorted(seen.items()))


def _short(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _connections(reader: Any, bag: Path, topic: str, accepted: tuple[str, ...], role: str,
                 key: str) -> list[Any]:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise LogReadError(
            f"{bag}: no topic {topic!r} for the {role}; set {key} in your config "
            f"(`terragp config dump`) to one of the topics in this bag: {_topic_list(reader)}"
        )
    wrong = sorted({c.msgtype for c in conns if c.msgtype not in accepted})
    if wrong:
        raise LogReadError(
            f"{bag}: topic {topic!r} carries {', '.join(map(_short, wrong))}, but the {role} must "
            f"be {' or '.join(map(_short, accepted))}; set {key} to a topic of that type "
            f"(topics in this bag: {_topic_list(reader)})"
        )
    return conns


def _iterate(reader: Any, bag: Path, handlers: dict[str, Callable[[Any, int], None]],
             conns: list[Any]) -> dict[str, int]:
    """Deserialize every message of ``conns`` in bag order and pass it to its topic's handler."""
    counts: dict[str, int] = defaultdict(int)
    try:
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            handlers[conn.topic](msg, int(t_ns))
            counts[conn.topic] += 1
    except LogReadError:
        raise
    except Exception as err:  # rosbags, sqlite3 and mcap errors on damaged data
        raise LogReadError(f"{bag}: cannot read messages: {err}; {_REINDEX_HINT}") from err
    return counts


def _stamp(header: Any, t_ns: int, cfg: Config) -> int:
    if cfg.timing.use_header_stamps and header is not None:
        s = stamp_of(header.stamp)
        if s > 0:
            return s
    return t_ns


def _check_monotonic(stamps: np.ndarray, bag: Path, topic: str) -> None:
    if stamps.size < 2:
        return
    back = np.flatnonzero(np.diff(stamps) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise LogReadError(
            f"{bag}: time goes backwards on {topic}: message {i} is stamped "
            f"{stamps[i] / 1e9:.9f} s, after {stamps[i - 1] / 1e9:.9f} s ({back.size} such "
            f"step(s)); the bag may join two recordings or mix sim and wall time. Split or "
            f"re-record it, or set timing.use_header_stamps: false to use receive times"
        )


def _strip(frame: str) -> str:
    return frame.lstrip("/")


# ------------------------------------------------------------------------------ decoders

class _PoseCollector:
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
            self.frame_id = _strip(msg.header.frame_id) or "odom"
            self.child_frame_id = _strip(msg.child_frame_id) or "base_link"
        self.stamps.append(_stamp(msg.header, t_ns, self.cfg))
        self.pos.append((p.x, p.y, p.z))
        self.quat.append((q.x, q.y, q.z, q.w))

    def series(self, bag: Path, topic: str) -> PoseSeries:
        stamps = np.asarray(self.stamps, dtype=np.int64)
        if stamps.size == 0:
            raise LogReadError(f"{bag}: topic {topic} has no odometry messages")
        _check_monotonic(stamps, bag, topic)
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


class _ImuCollector:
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
            self.frame_id = _strip(msg.header.frame_id) or "imu_link"
        self.stamps.append(_stamp(msg.header, t_ns, self.cfg))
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
        _check_monotonic(stamps, bag, topic)
        quat = np.asarray(self.quat, dtype=float)
        orientation = None
        if not self.orientation_missing and np.all(np.linalg.norm(quat, axis=1) > 1e-6):
            orientation = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        acc = np.asarray(self.acc, dtype=float)
        info = {
            "imu_orientation_provided": orientation is not None,
            "imu_acceleration_covariance": ",".join(sorted(self.acc_cov_state)),
            "imu_mean_acceleration_m_s2": [float(v) for v in acc.mean(axis=0)],
        }
        return (ImuSeries(stamp_ns=stamps, linear_acceleration=acc,
                          angular_velocity=np.asarray(self.gyro, dtype=float),
                          orientation=orientation, frame_id=self.frame_id), info)


class _JoyCollector:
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
        self.stamps.append(_stamp(msg.header, t_ns, self.cfg))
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
        _check_monotonic(stamps, bag, topic)
        pressed = np.asarray(self.pressed, dtype=bool)
        before = np.concatenate([[False], pressed[:-1]])  # released before the first message
        return stamps[pressed & ~before]


class _CloudCollector:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.frames: list[PointCloudFrame] = []
        self.empty: list[tuple[int, int]] = []
        self.count = 0

    def __call__(self, msg: Any, t_ns: int) -> None:
        stamp = _stamp(msg.header, t_ns, self.cfg)
        try:
            xyz = pointcloud2_to_xyz(msg)
        except LogReadError as err:
            raise LogReadError(f"cloud {self.count} (stamp {stamp / 1e9:.9f} s): {err}") from err
        if xyz.shape[0] == 0:
            self.empty.append((self.count, stamp))
        else:
            self.frames.append(PointCloudFrame(stamp_ns=stamp, points=xyz,
                                               frame_id=_strip(msg.header.frame_id) or "camera"))
        self.count += 1


class _TfCollector:
    def __init__(self) -> None:
        self.edges: dict[tuple[str, str], np.ndarray] = {}

    def __call__(self, msg: Any, t_ns: int) -> None:
        from scipy.spatial.transform import Rotation

        for tr in msg.transforms:
            t, q = tr.transform.translation, tr.transform.rotation
            m = np.eye(4)
            m[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            m[:3, 3] = (t.x, t.y, t.z)
            self.edges[(_strip(tr.header.frame_id), _strip(tr.child_frame_id))] = m

    def lookup(self, parent: str, child: str) -> np.ndarray | None:
        """``T_parent_child`` through the static tree (either edge direction), or ``None``."""
        graph: dict[str, list[tuple[str, np.ndarray]]] = defaultdict(list)
        for (a, b), m in self.edges.items():
            graph[a].append((b, m))
            graph[b].append((a, np.linalg.inv(m)))
        todo = deque([(parent, np.eye(4))])
        seen = {parent}
        while todo:
            frame, t = todo.popleft()
            if frame == child:
                return t
            for nxt, m in graph[frame]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append((nxt, t @ m))
        return None


META_TOPIC = "/terragp/meta"  # written by terragp.io.bag_write: one std_msgs/String of JSON


def _recorded_meta(reader: Any, bag: Path) -> dict[str, Any]:
    """The JSON provenance terragp's writers leave on :data:`META_TOPIC`, or ``{}``."""
    import json

    conns = [c for c in reader.connections
             if c.topic == META_TOPIC and c.msgtype == "std_msgs/msg/String"]
    if not conns:
        return {}
    found: dict[str, Any] = {}
    _iterate(reader, bag, {META_TOPIC: lambda msg, t: found.setdefault("text", msg.data)}, conns)
    try:
        data = json.loads(found.get("text", "{}"))
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def _merge_meta(recorded: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
    """The recorder's ``meta`` (e.g. a simulator's settings), then what this reader found."""
    meta = dict(recorded.get("meta") or {})
    if "source" in meta:
        meta["recorded_source"] = meta.pop("source")
    meta.update(info)
    return meta


def _check_clouds_have_odometry(clouds: list[PointCloudFrame], odom: PoseSeries, bag: Path,
                                cfg: Config) -> tuple[list[PointCloudFrame], int]:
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
            f"{bag}: no odometry within {cfg.timing.odometry_tolerance_s} s of cloud {i} "
            f"(stamp {c.stamp_ns / 1e9:.9f} s; nearest odometry {gap / 1e9:.3f} s away; odometry "
            f"spans {st[0] / 1e9:.3f}-{st[-1] / 1e9:.3f} s). Raise timing.odometry_tolerance_s, "
            f"set timing.skip_clouds_without_odometry: true, or check that both topics use the "
            f"same clock"
        )
    if not kept:
        raise LogReadError(
            f"{bag}: none of the {len(clouds)} clouds has odometry within "
            f"{cfg.timing.odometry_tolerance_s} s; check that clouds and odometry share a clock"
        )
    return kept, dropped


# ------------------------------------------------------------------------ public readers

def read_demonstration_log(bag: str | Path, config: Config | None = None) -> DemonstrationLog:
    """Read a traversability demonstration from a bag.

    Topics (``config.topics``): ``clouds`` (``sensor_msgs/PointCloud2``), ``odometry``
    (``nav_msgs/Odometry``, poses of ``base_link`` in ``odom``), ``joy`` (``sensor_msgs/Joy``;
    the rising edges of button ``config.joy.button`` are the "untraversable" events; the button
    counts as released before the first message), ``imu``
    (``sensor_msgs/Imu``, optional: ``null`` in the config), ``ground_truth``
    (``nav_msgs/Odometry``, used when present).

    Clouds stay in their own frame (``PointCloudFrame.frame_id``, typically a camera optical
    frame); ``camera_extrinsic`` maps them to ``base_link``: by default (``camera.source:
    auto``) from the bag's ``/tf_static`` when it holds a chain from ``camera.base_frame`` to the
    clouds' frame, else from ``config.camera`` (``meta["camera_extrinsic_source"]`` says which).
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
        Corrupt or truncated bag; missing topic (the message names those that exist); wrong
        message type on a topic; an empty cloud; time going backwards on a topic; a cloud
        without odometry within ``timing.odometry_tolerance_s``; a joystick without the
        configured button; no usable transform for the clouds' frame.
    """
    cfg = config or Config()
    path = _resolve_bag_path(bag)
    tp = cfg.topics
    with open_bag(path) as reader:
        conns = _connections(reader, path, tp.clouds, CLOUD_TYPES, "point clouds", "topics.clouds")
        conns += _connections(reader, path, tp.odometry, ODOMETRY_TYPES, "odometry",
                              "topics.odometry")
        conns += _connections(reader, path, tp.joy, JOY_TYPES, "joystick", "topics.joy")
        if tp.imu is not None:
            try:
                conns += _connections(reader, path, tp.imu, IMU_TYPES, "IMU", "topics.imu")
            except LogReadError as err:
                raise LogReadError(
                    f"{err} (or set topics.imu: null if the robot has no IMU)") from None
        have_gt = tp.ground_truth is not None and any(
            c.topic == tp.ground_truth for c in reader.connections)
        if have_gt:
            conns += _connections(reader, path, tp.ground_truth, ODOMETRY_TYPES, "ground truth",
                                  "topics.ground_truth")
        use_tf = cfg.camera.source == "tf_static" or (
            cfg.camera.source == "auto" and any(
                c.topic == tp.tf_static and c.msgtype in TF_TYPES for c in reader.connections))
        if use_tf:
            conns += _connections(reader, path, tp.tf_static, TF_TYPES, "static transforms",
                                  "topics.tf_static")
        clouds, odom, joy = _CloudCollector(cfg), _PoseCollector(cfg), _JoyCollector(cfg)
        imu, gt, tf = _ImuCollector(cfg), _PoseCollector(cfg), _TfCollector()
        handlers: dict[str, Callable[[Any, int], None]] = {tp.clouds: clouds, tp.odometry: odom,
                                                            tp.joy: joy}
        if tp.imu is not None:
            handlers[tp.imu] = imu
        if have_gt:
            handlers[tp.ground_truth] = gt  # type: ignore[index]
        if use_tf:
            handlers[tp.tf_static] = tf
        counts = _iterate(reader, path, handlers, conns)
        recorded = _recorded_meta(reader, path)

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
    _check_monotonic(np.array([c.stamp_ns for c in frames], dtype=np.int64), path, tp.clouds)
    cloud_frames = sorted({c.frame_id for c in frames})
    if len(cloud_frames) > 1:
        raise LogReadError(
            f"{path}: clouds on {tp.clouds} come in several frames ({', '.join(cloud_frames)}); "
            f"terragp needs one camera frame per topic"
        )
    odometry = odom.series(path, tp.odometry)
    frames, dropped = _check_clouds_have_odometry(frames, odometry, path, cfg)
    buttons = joy.rising_edges(path, tp.joy, counts.get(tp.joy, 0))
    imu_series, imu_info = (imu.series(path, tp.imu) if tp.imu is not None else (None, {}))
    ground_truth = gt.series(path, tp.ground_truth) if have_gt else None  # type: ignore[arg-type]

    cloud_frame = cloud_frames[0]
    base = cfg.camera.base_frame
    if cloud_frame == base:
        extrinsic, source = np.eye(4), "identity (clouds already in base frame)"
    elif use_tf and (found := tf.lookup(base, cloud_frame)) is not None:
        extrinsic, source = found, f"{tp.tf_static}"
    elif cfg.camera.source == "tf_static":
        known = ", ".join(f"{a}->{b}" for a, b in sorted(tf.edges)) or "none"
        raise LogReadError(
            f"{path}: {tp.tf_static} has no transform chain from {base!r} to the clouds' "
            f"frame {cloud_frame!r} (static transforms: {known}); set camera.source: config "
            f"and give the extrinsic, or fix camera.base_frame"
        )
    else:  # "config", or "auto" without a usable static transform
        extrinsic, source = cfg.camera.extrinsic(), "config"

    meta = _merge_meta(recorded, {
        "source": str(path),
        "flavour": _flavour_of(path),
        "topics": {"clouds": tp.clouds, "odometry": tp.odometry, "joy": tp.joy, "imu": tp.imu,
                   "ground_truth": tp.ground_truth if have_gt else None},
        "joy_button": cfg.joy.button,
        "camera_extrinsic_source": source,
        "clouds_dropped_empty": len(clouds.empty),
        "clouds_dropped_without_odometry": dropped,
        **imu_info,
    })
    return DemonstrationLog(clouds=frames, odometry=odometry, imu=imu_series,
                            button_stamps_ns=buttons, camera_extrinsic=extrinsic,
                            ground_truth=ground_truth, meta=meta)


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


def read_drive_log(bag: str | Path, config: Config | None = None,
                   terrain: str | None = None, require_odometry: bool = True) -> DriveLog:
    """Read a motion drive from a bag.

    Topics (``config.topics``): ``cmd`` (``geometry_msgs/Twist`` or ``TwistStamped``, per
    ``config.motion.command_type``; ``linear.x`` m/s and ``angular.z`` rad/s), ``imu``
    (``sensor_msgs/Imu``, required: its vertical acceleration, gravity included, is the vibration
    signal) and ``odometry`` (``nav_msgs/Odometry``: the measured pose in ``odom``).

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
        As :func:`read_demonstration_log`, plus no command messages.
    """
    cfg = config or Config()
    path = _resolve_bag_path(bag)
    tp = cfg.topics
    if tp.imu is None:
        raise LogReadError("a drive needs an IMU: set topics.imu to your sensor_msgs/Imu topic")
    accepted = COMMAND_TYPES if cfg.motion.command_type == "auto" else (
        f"geometry_msgs/msg/{cfg.motion.command_type}",)
    cmd_stamps: list[int] = []
    cmd_v: list[float] = []
    cmd_w: list[float] = []

    def on_cmd(msg: Any, t_ns: int) -> None:
        twist = getattr(msg, "twist", None)
        if twist is not None:  # TwistStamped
            cmd_stamps.append(_stamp(msg.header, t_ns, cfg))
        else:
            twist = msg
            cmd_stamps.append(t_ns)
        cmd_v.append(float(twist.linear.x))
        cmd_w.append(float(twist.angular.z))

    with open_bag(path) as reader:
        conns = _connections(reader, path, tp.cmd, accepted, "drive commands", "topics.cmd")
        conns += _connections(reader, path, tp.imu, IMU_TYPES, "IMU", "topics.imu")
        has_odom = require_odometry or any(c.topic == tp.odometry for c in reader.connections)
        imu, odom = _ImuCollector(cfg), _PoseCollector(cfg)
        handlers = {tp.cmd: on_cmd, tp.imu: imu}
        if has_odom:
            conns += _connections(reader, path, tp.odometry, ODOMETRY_TYPES, "odometry",
                                  "topics.odometry")
            handlers[tp.odometry] = odom
        _iterate(reader, path, handlers, conns)
        recorded = _recorded_meta(reader, path)

    stamps = np.asarray(cmd_stamps, dtype=np.int64)
    if stamps.size == 0:
        raise LogReadError(f"{path}: topic {tp.cmd} holds no drive commands")
    _check_monotonic(stamps, path, tp.cmd)
    v, w = np.asarray(cmd_v), np.asarray(cmd_w)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        raise LogReadError(f"{path}: commands on {tp.cmd} hold NaN or infinite values")
    imu_series, imu_info = imu.series(path, tp.imu)
    if has_odom:
        pose = odom.series(path, tp.odometry)
    else:  # placeholder: standing at the origin of odom at the first command
        pose = PoseSeries(stamp_ns=stamps[:1], position=np.zeros((1, 3)),
                          orientation=np.array([[0.0, 0.0, 0.0, 1.0]]))
    labels = None if terrain is None else np.full(stamps.size, str(terrain))
    recorded_terrain = recorded.get("terrain")
    if (labels is None and isinstance(recorded_terrain, list)
            and len(recorded_terrain) == stamps.size):
        labels = np.asarray([str(x) for x in recorded_terrain])  # per-step labels of a terragp bag
    meta = _merge_meta(recorded, {
        "source": str(path), "flavour": _flavour_of(path),
        "topics": {"cmd": tp.cmd, "imu": tp.imu, "odometry": tp.odometry if has_odom else None},
        "terrain": terrain, "recorded_track_width_m": recorded.get("track_width_m"),
        "odometry": bool(has_odom), **imu_info})
    return DriveLog(commands=CommandSeries(stamp_ns=stamps, linear_x=v, angular_z=w),
                    imu=imu_series, pose=pose, track_width_m=cfg.motion.track_width_m,
                    terrain=labels, meta=meta)


# ------------------------------------------------------------------------------ map bags

@dataclass(frozen=True)
class MapGrids:
    """Grids read back from a map bag, indexed ``[ix, iy]`` as :func:`~terragp.io.write_map_bag`
    takes them: cell ``(ix, iy)`` has its centre at ``origin_xy_m + (ix + 0.5, iy + 0.5) *
    cell_size_m``. ``layers`` maps layer names (``traversability``, ``entropy``,
    ``elevation``, ...) to (nx, ny) float arrays with NaN = no data; ``occupancy`` is the
    OccupancyGrid's int8 values (-1 unknown) if the bag has one."""

    layers: dict[str, np.ndarray]
    origin_xy_m: tuple[float, float]
    cell_size_m: float
    frame_id: str
    stamp_ns: int
    occupancy: np.ndarray | None = None


def _gridmap_layer(arr: Any, outer: int, inner: int, where: str) -> np.ndarray:
    dims = list(arr.layout.dim)
    data = np.asarray(arr.data, dtype=np.float64)
    if len(dims) != 2:
        raise LogReadError(f"{where}: a GridMap layer needs 2 layout dimensions, got {len(dims)}")
    if dims[0].label == "column_index":  # Eigen column-major (grid_map's default)
        cols, rows = int(dims[0].size), int(dims[1].size)
        if data.size != rows * cols:
            raise LogReadError(f"{where}: layer holds {data.size} values for {rows} x {cols}")
        m = data.reshape(cols, rows).T
    elif dims[0].label == "row_index":
        rows, cols = int(dims[0].size), int(dims[1].size)
        if data.size != rows * cols:
            raise LogReadError(f"{where}: layer holds {data.size} values for {rows} x {cols}")
        m = data.reshape(rows, cols)
    else:
        raise LogReadError(f"{where}: unknown GridMap layout label {dims[0].label!r}; expected "
                           f"'column_index' or 'row_index'")
    m = np.roll(m, (-outer, -inner), axis=(0, 1))  # undo grid_map's circular buffer
    return m[::-1, ::-1].copy()  # M(0, 0) is the +x,+y corner -> grid[ix, iy]


def read_map_bag(bag: str | Path, topic: str | None = None) -> MapGrids:
    """Read the last ``grid_map_msgs/GridMap`` (on ``topic``, or the first GridMap topic) of a
    bag into :class:`MapGrids`, plus the OccupancyGrid of the same bag if there is one.

    Reads the maps written by :func:`~terragp.io.write_map_bag` and GridMaps of other tools
    (ROS 1 and ROS 2 layouts, column- or row-major layers, circular-buffer start indices). Map
    orientation is assumed axis-aligned, as grid_map does.

    Raises
    ------
    LogReadError
        No GridMap in the bag, or a layer whose layout does not match its size.
    """
    path = _resolve_bag_path(bag)
    with open_bag(path) as reader:
        gm_conns = [c for c in reader.connections if c.msgtype == "grid_map_msgs/msg/GridMap"
                    and (topic is None or c.topic == topic)]
        if not gm_conns:
            raise LogReadError(
                f"{path}: no grid_map_msgs/GridMap{f' on {topic}' if topic else ''}; "
                f"topics in this bag: {_topic_list(reader)}")
        gm_topic = gm_conns[0].topic
        occ_conns = [c for c in reader.connections if c.msgtype == "nav_msgs/msg/OccupancyGrid"]
        found: dict[str, Any] = {}

        def keep(name: str) -> Callable[[Any, int], None]:
            return lambda msg, t: found.__setitem__(name, (msg, t))

        handlers = {gm_topic: keep("gridmap")}
        if occ_conns:
            handlers[occ_conns[0].topic] = keep("occupancy")
        conns = [c for c in gm_conns if c.topic == gm_topic] + [
            c for c in occ_conns if c.topic == occ_conns[0].topic]
        _iterate(reader, path, handlers, conns)
    if "gridmap" not in found:
        raise LogReadError(f"{path}: topic {gm_topic} holds no GridMap messages")
    gm, t_ns = found["gridmap"]
    info = gm.info
    header = getattr(gm, "header", None) or getattr(info, "header", None)
    outer, inner = int(gm.outer_start_index), int(gm.inner_start_index)
    layers = {str(name): _gridmap_layer(arr, outer, inner, f"{path} layer {name!r}")
              for name, arr in zip(gm.layers, gm.data)}
    res = float(info.resolution)
    centre = info.pose.position
    origin = (float(centre.x) - 0.5 * float(info.length_x),
              float(centre.y) - 0.5 * float(info.length_y))
    occupancy = None
    if "occupancy" in found:
        og = found["occupancy"][0]
        w, h = int(og.info.width), int(og.info.height)
        occupancy = np.asarray(og.data, dtype=np.int8).reshape(h, w).T.copy()  # [ix, iy]
    return MapGrids(layers=layers, origin_xy_m=origin, cell_size_m=res,
                    frame_id=_strip(header.frame_id) if header is not None else "",
                    stamp_ns=stamp_of(header.stamp) if header is not None else t_ns,
                    occupancy=occupancy)


# ------------------------------------------------------------------------------- inspect

@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: ``rate_hz`` from receive times (``None`` with fewer than 2 messages)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float | None


@dataclass(frozen=True)
class RoleReport:
    """What terragp would use for one role (``clouds``, ``odometry``, ...).

    ``topic`` is the topic it would read (``None`` if none fits); ``status`` one of ``"ok"``,
    ``"empty"`` (no messages), ``"missing"``, ``"wrong type"``, ``"disabled"`` (``null`` in the
    config), ``"not used"`` (an optional role, absent); ``note`` says what to change.
    """

    role: str
    config_key: str
    configured: str | None
    topic: str | None
    status: str
    accepted_types: tuple[str, ...]
    candidates: tuple[str, ...]
    note: str


@dataclass(frozen=True)
class BagReport:
    """Result of :func:`inspect_bag`; ``str(report)`` (:meth:`format`) is the CLI's text."""

    path: str
    flavour: str
    start_ns: int | None
    end_ns: int | None
    message_count: int
    topics: list[TopicSummary]
    roles: list[RoleReport] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def role(self, name: str) -> RoleReport:
        for r in self.roles:
            if r.role == name:
                return r
        raise KeyError(name)

    def format(self) -> str:
        """Human-readable report: a topic table and the role assignment."""
        lines = [f"bag: {self.path} ({self.flavour})"]
        if self.start_ns is not None and self.end_ns is not None:
            lines.append(f"time span: {self.start_ns / 1e9:.3f} - {self.end_ns / 1e9:.3f} s "
                         f"({self.duration_s:.2f} s), {self.message_count} messages")
        else:
            lines.append("time span: empty bag")
        w_topic = max([len("topic")] + [len(t.topic) for t in self.topics])
        w_type = max([len("type")] + [len(_short(t.msgtype)) for t in self.topics])
        lines.append("")
        lines.append(f"{'topic':<{w_topic}}  {'type':<{w_type}}  {'count':>7}  {'rate_hz':>8}")
        for t in self.topics:
            rate = f"{t.rate_hz:8.2f}" if t.rate_hz is not None else f"{'-':>8}"
            lines.append(
                f"{t.topic:<{w_topic}}  {_short(t.msgtype):<{w_type}}  {t.count:>7}  {rate}")
        lines.append("")
        lines.append("terragp would use:")
        for r in self.roles:
            used = r.topic or "-"
            lines.append(f"  {r.role:<13} {used:<{w_topic}}  [{r.status}] {r.note}".rstrip())
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()


_ROLES: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    ("clouds", "topics.clouds", CLOUD_TYPES, "terrain patches (traversability)"),
    ("odometry", "topics.odometry", ODOMETRY_TYPES, "poses in odom (both pipelines)"),
    ("joy", "topics.joy", JOY_TYPES, "untraversable button presses (traversability)"),
    ("imu", "topics.imu", IMU_TYPES, "gravity alignment, vibration (both pipelines)"),
    ("cmd", "topics.cmd", COMMAND_TYPES, "drive commands (motion)"),
    ("ground_truth", "topics.ground_truth", ODOMETRY_TYPES, "true poses (evaluation only)"),
)


def inspect_bag(bag: str | Path, config: Config | None = None, quick: bool = False) -> BagReport:
    """Summarise a bag: topics, types, counts, rates, time span, and terragp's use of each.

    Rates come from receive times over each topic's span, which needs one pass over the bag.
    ``quick`` reads the bag's index only (instant on large bags): counts from the index, rates
    as count over the whole bag's duration (approximate for topics that start late or pause),
    per-topic first and last stamps unknown. For each role (clouds, odometry,
    joy, imu, cmd, ground_truth) the report gives the topic terragp would read with ``config``
    (default :class:`~terragp.config.Config`) and, when that topic is absent or of the wrong
    type, the topics of a fitting type to put in the config instead.

    Raises
    ------
    LogReadError
        Missing, corrupt or truncated bag.
    """
    cfg = config or Config()
    path = _resolve_bag_path(bag)
    first: dict[tuple[str, str], int] = {}
    last: dict[tuple[str, str], int] = {}
    counts: dict[tuple[str, str], int] = defaultdict(int)
    bag_span: tuple[int, int] | None = None
    with open_bag(path) as reader:
        keys = {(c.topic, c.msgtype) for c in reader.connections}
        if quick:
            for c in reader.connections:
                counts[(c.topic, c.msgtype)] += int(c.msgcount)
            if sum(counts.values()):
                # rosbags: end_time is one past the last message
                bag_span = (int(reader.start_time), int(reader.end_time) - 1)
        else:
            try:
                for conn, t_ns, _raw in reader.messages():
                    k = (conn.topic, conn.msgtype)
                    counts[k] += 1
                    first.setdefault(k, int(t_ns))
                    last[k] = int(t_ns)
            except Exception as err:  # damaged data
                raise LogReadError(
                    f"{path}: cannot read messages: {err}; {_REINDEX_HINT}") from err
    topics = []
    for k in sorted(keys):
        n = counts.get(k, 0)
        f, l_ = first.get(k), last.get(k)
        rate = None
        if n >= 2 and f is not None and l_ is not None and l_ > f:
            rate = (n - 1) / ((l_ - f) / 1e9)
        elif quick and n >= 2 and bag_span is not None and bag_span[1] > bag_span[0]:
            rate = (n - 1) / ((bag_span[1] - bag_span[0]) / 1e9)
        topics.append(TopicSummary(topic=k[0], msgtype=k[1], count=n, first_ns=f, last_ns=l_,
                                   rate_hz=rate))
    if bag_span is not None:
        start, end = bag_span
    else:
        start = min(first.values()) if first else None
        end = max(last.values()) if last else None
    roles = []
    for role, key, accepted, purpose in _ROLES:
        configured = getattr(cfg.topics, role)
        candidates = tuple(t.topic for t in topics if t.msgtype in accepted)
        if configured is None:
            roles.append(RoleReport(role, key, None, None, "disabled", accepted, candidates,
                                    f"{purpose}; {key} is null"))
            continue
        on_topic = [t for t in topics if t.topic == configured]
        if on_topic and all(t.msgtype in accepted for t in on_topic):
            if sum(t.count for t in on_topic) == 0:
                roles.append(RoleReport(role, key, configured, configured, "empty", accepted,
                                        candidates, f"{purpose}; the topic has no messages"))
            else:
                roles.append(RoleReport(role, key, configured, configured, "ok", accepted,
                                        candidates, purpose))
            continue
        if role == "ground_truth" and not on_topic and not candidates:
            roles.append(RoleReport(role, key, configured, None, "not used", accepted, candidates,
                                    f"{purpose}; optional, absent"))
            continue
        status = "wrong type" if on_topic else "missing"
        if candidates:
            note = f"set {key}: {candidates[0]}" + (
                f" (candidates: {', '.join(candidates)})" if len(candidates) > 1 else "")
        else:
            note = f"no {' or '.join(map(_short, accepted))} topic in this bag"
        if on_topic:
            note = f"{configured} is {_short(on_topic[0].msgtype)}; " + note
        else:
            note = f"{configured} not in bag; " + note
        suggested = candidates[0] if len(candidates) == 1 else None
        roles.append(RoleReport(role, key, configured, suggested, status, accepted, candidates,
                                note))
    return BagReport(path=str(path), flavour=_flavour_of(path), start_ns=start, end_ns=end,
                     message_count=sum(counts.values()), topics=topics, roles=roles)
