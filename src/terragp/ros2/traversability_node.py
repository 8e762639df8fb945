"""``terragp node traversability``: the traversability map, live, and learning while driving.

Subscribes (sensor-data QoS; ``qos.sensor: reliable`` for lossless replays) to the topics of
the config (``--config``; ROS parameters ``--ros-args -p topics.clouds:=/points`` override it):
``topics.clouds`` (``sensor_msgs/PointCloud2``), ``topics.odometry`` (``nav_msgs/Odometry``; with
``null`` the poses come from ``topics.tf``, which needs the ``tf2_msgs`` wheel), ``topics.imu``
(``sensor_msgs/Imu``; ``null``: roll and pitch from the odometry) and ``topics.joy``
(``sensor_msgs/Joy``, button ``joy.button``). Every message goes into the collectors that read
bags (:mod:`terragp.io.rosbag.decode`), and each cloud is placed by
:func:`terragp.io.rosbag.demonstration.demonstration_from_collectors` and
:func:`terragp.terrain.placed_clouds`, as offline, once the odometry (and the IMU, 0.2 s past
its stamp: the window of :func:`terragp.terrain.gravity.imu_roll_pitch`) has reached its stamp,
or when no pose has come for ``pending_timeout_s`` (the end of a bag). The map is
:class:`terragp.terrain.live_map.LiveTraversabilityMap`: after the last cloud of a bag it is
the offline ``traversability map`` of that bag on the same grid.

Publishes:

``/terragp/traversability`` (``nav_msgs/OccupancyGrid``, reliable, transient local)
    ``round(100 p_untraversable)`` at the worst heading, -1 unknown; after every mapped cloud.
``/terragp/traversability_cloud`` (``sensor_msgs/PointCloud2``)
    one point per known cell: ``x``, ``y``, ``z`` (mean point height), ``p_untraversable``,
    ``entropy`` (normalized).
``/terragp/help_request`` (``geometry_msgs/PoseStamped``)
    the pose the model most wants labelled ahead of the robot
    (:func:`terragp.terrain.ask.questions_from_map` over the cells within ``help.ahead_m`` in
    front of the latest pose, weighted by the distance to the line ahead), when its normalized
    entropy is at least ``help.entropy_threshold``; at most every ``help.period_s``.
``/terragp/status`` (``std_msgs/String``, JSON)
    ``n_train``, ``n_untraversable`` (of them), ``n_labels`` (taken live),
    ``labels_until_ns`` (the learner has taken the labels stamped before it), ``model``,
    ``learning``, ``n_clouds``, ``last_update_ns`` (stamp
    of the last mapped cloud), ``last_update_wall`` (UNIX s), ``map_latency_ms`` (cloud
    received to map published), ``update_ms`` (the map update), ``coverage``,
    ``help_requests``, ``pending_clouds``, ``stale_cells`` (map cells whose patches wait for
    a refresh: each cloud refreshes those nearest to the robot within ``map.refresh_points``
    points, the map thread refreshes more whenever no cloud waits, and all at shutdown; 0
    means the map is the offline map of the clouds so far).

Learning (``learn``): a background thread (:class:`_Learner`) cuts the labelled patches of the
recent clouds as training does (:func:`terragp.terrain.build_patch_set`: driven patches
traversable, the poses ahead of each press untraversable), keeps those it has not seen, and adds
them to the model by the incremental update of the GP posterior
(:meth:`terragp.terrain.classifiers.TraversabilityClassifier.update`; a copy is updated, the map
then swaps to it: :meth:`~terragp.terrain.live_map.LiveTraversabilityMap.set_model`), never in
the map's thread. Without ``--model`` the map is unknown everywhere until both classes have
``learn.min_labels_per_class`` labels; the first model is then fitted on them with
:func:`terragp.terrain.training.fit_traversability` (``gpc_height``, the grid search). The model
can be saved on shutdown (``save_model``).
"""

from __future__ import annotations

import contextlib
import copy
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config, as_config, override_config
from terragp.errors import InputError, TerragpError
from terragp.io.rosbag.decode import CloudCollector, ImuCollector, JoyCollector, PoseCollector
from terragp.io.rosbag.demonstration import demonstration_from_collectors
from terragp.io.rosbag.tf import TfBuffer
from terragp.logs import DemonstrationLog, PointCloudFrame
from terragp.ros2._runtime import (
    Ros2NotInstalledError,
    map_qos,
    message_class,
    node_context,
    reliable_qos,
    require_rclpy,
    sensor_qos,
)

__all__ = [
    "HELP_TOPIC",
    "MAP_CLOUD_TOPIC",
    "MAP_TOPIC",
    "NodeSettings",
    "STATUS_TOPIC",
    "LiveDemonstration",
    "run_traversability_node",
]

MAP_TOPIC = "/terragp/traversability"
MAP_CLOUD_TOPIC = "/terragp/traversability_cloud"
HELP_TOPIC = "/terragp/help_request"
STATUS_TOPIC = "/terragp/status"
#: While catching up on stale cells between clouds, the map is published at most this often (s).
REFRESH_PUBLISH_S = 0.25
#: Half the window of :func:`terragp.terrain.gravity.imu_roll_pitch` (0.4 s), in ns.
_IMU_HALF_WINDOW_NS = 200_000_000
#: Config keys the node declares as ROS parameters (strings; "" or "null" = absent).
_CONFIG_PARAMS = ("topics.clouds", "topics.odometry", "topics.imu", "topics.joy", "topics.tf",
                  "topics.tf_static", "frames.odom", "frames.base")


@dataclass(frozen=True)
class NodeSettings:
    """What the node does beyond the config (each also a ROS parameter of the same name).

    Attributes
    ----------
    resolution_m : float
        ``map.resolution_m``: cell size (the offline map's default, 0.5 m).
    extent : tuple or None
        ``map.extent`` ``[xmin, xmax, ymin, ymax]`` in ``odom``: a fixed grid (the offline
        map's for the same extent); default a grid that grows with the clouds.
    n_headings : int
        ``map.n_headings`` (8).
    refresh_points : int
        ``map.refresh_points``: each cloud refreshes the stale cells nearest to the robot
        within this budget of points
        (:class:`~terragp.terrain.live_map.LiveTraversabilityMap`), which bounds the update;
        0: every stale cell with every cloud.
    help_entropy_threshold : float
        ``help.entropy_threshold``: ask when the best question's normalized entropy reaches it.
    help_ahead_m : float
        ``help.ahead_m``: the terrain ahead (m in front of the robot).
    help_period_s : float
        ``help.period_s``: at most one request this often (wall clock).
    learn : bool
    min_labels_per_class : int
        ``learn.min_labels_per_class``: a first model (no ``--model``) needs this many labels
        of each class.
    learn_period_s : float
        ``learn.period_s``: how often the learner looks for new labels.
    sensor_reliable : bool
        ``qos.sensor: reliable`` instead of sensor data.
    pending_timeout_s : float
        ``timing.pending_timeout_s``: when no pose or IMU message has come for this long, map
        the waiting clouds with what there is (the end of a bag).
    save_model : str or None
    """

    resolution_m: float = 0.5
    extent: tuple[float, float, float, float] | None = None
    n_headings: int = 8
    refresh_points: int = 60_000  # live_map.DEFAULT_REFRESH_POINTS (not imported: heavy)
    help_entropy_threshold: float = 0.8
    help_ahead_m: float = 3.0
    help_period_s: float = 1.0
    learn: bool = False
    min_labels_per_class: int = 10
    learn_period_s: float = 0.5
    sensor_reliable: bool = False
    pending_timeout_s: float = 5.0
    save_model: str | None = None
    force: bool = False
    params: dict | None = field(default=None)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.resolution_m) and 0.05 <= self.resolution_m <= 100):
            raise InputError(f"map.resolution_m={self.resolution_m} must be 0.05 to 100")
        if not 0.0 <= self.help_entropy_threshold <= 1.0:
            raise InputError(f"help.entropy_threshold={self.help_entropy_threshold} must be in "
                             "[0, 1] (a normalized entropy)")
        if self.extent is not None and len(self.extent) != 4:
            raise InputError(f"map.extent must be [xmin, xmax, ymin, ymax], got {self.extent}")
        if self.min_labels_per_class < 1:
            raise InputError("learn.min_labels_per_class must be >= 1")
        if self.refresh_points < 0:
            raise InputError(f"map.refresh_points={self.refresh_points} must be >= 0 (0: no "
                             "budget)")


# ------------------------------------------------------------------------------ the data

class LiveDemonstration:
    """The messages received so far, in the collectors that read bags; thread-safe.

    :meth:`ready` hands out the clouds whose pose (and IMU window) has arrived, placed in
    ``odom`` as offline; :meth:`log` is the demonstration of a span of clouds (the learner's).
    """

    def __init__(self, cfg: Config, pending_timeout_s: float = 5.0) -> None:
        self.cfg = cfg
        self.lock = threading.Lock()
        self.odom, self.imu, self.joy = PoseCollector(cfg), ImuCollector(cfg), JoyCollector(cfg)
        self.tf = TfBuffer(cfg)
        self.clouds = CloudCollector(cfg)
        self.counts: dict[str, int] = {}
        self.pending: deque[tuple[PointCloudFrame, float]] = deque()
        self.placed: list[PointCloudFrame] = []  # the frames handed out, in order
        self.timeout_s = float(pending_timeout_s)
        self.source = Path("live")
        self.dropped: list[str] = []  # clouds not mapped, and why
        self.last_pose_msg = time.monotonic()

    def _count(self, topic: str | None) -> None:
        if topic is not None:
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def on_cloud(self, msg: Any) -> None:
        with self.lock:
            n = len(self.clouds.frames)
            self.clouds(msg, time.time_ns())
            self._count(self.cfg.topics.clouds)
            if len(self.clouds.frames) > n:
                self.pending.append((self.clouds.frames[-1], time.monotonic()))

    def handler(self, collector: Any, topic: str | None):
        """A subscription callback feeding ``collector`` (``odom``, ``imu``, ``joy`` or a tf
        method)."""
        pose = topic is not None and topic in (self.cfg.topics.odometry, self.cfg.topics.imu,
                                               self.cfg.topics.tf)

        def cb(msg: Any) -> None:
            with self.lock:
                collector(msg, time.time_ns())
                self._count(topic)
                if pose:
                    self.last_pose_msg = time.monotonic()
        return cb

    def _pose_reached(self, stamp: int) -> bool:
        tp = self.cfg.topics
        if tp.odometry is not None:
            if not self.odom.stamps or self.odom.stamps[-1] < stamp:
                return False
        elif not len(self.tf):
            return False
        return tp.imu is None or bool(self.imu.stamps
                                      and self.imu.stamps[-1] >= stamp + _IMU_HALF_WINDOW_NS)

    def _collector_of(self, frames: list[PointCloudFrame]) -> CloudCollector:
        cc = CloudCollector(self.cfg)
        cc.frames, cc.count = list(frames), len(frames)
        return cc

    def ready(self, flush: bool = False) -> list[tuple[int, np.ndarray, float]]:
        """``(stamp_ns, placed points (M, 3), received_monotonic)`` of the clouds ready to map
        (all pending ones with ``flush``), in order.

        A cloud is ready once the pose (and the IMU window) has reached its stamp, or when no
        pose or IMU message has come for ``pending_timeout_s`` (the end of a bag). The log is
        built from copies of the collectors, outside the lock, so the subscriptions are never
        held up by it.
        """
        from terragp.terrain.patches import placed_clouds

        with self.lock:
            quiet = time.monotonic() - self.last_pose_msg > self.timeout_s
            take = []
            while self.pending:
                frame, t_recv = self.pending[0]
                if not (flush or quiet or self._pose_reached(frame.stamp_ns)):
                    break
                if self.cfg.topics.imu is not None and not self.imu.stamps and not flush:
                    break  # no IMU yet: a cloud is aligned as offline, so it waits
                take.append(self.pending.popleft())
            if not take:
                return []
            snap = self._snapshot()
        out = []
        for frame, t_recv in take:
            try:
                log = snap([frame])
            except TerragpError as err:  # no pose within the tolerance: as offline
                self.dropped.append(f"cloud at {frame.stamp_ns} ns: {err}")
                continue
            pts, _ = placed_clouds(log)
            with self.lock:
                self.placed.append(frame)
            out.append((frame.stamp_ns, pts[0], t_recv))
        return out

    def _snapshot(self):
        """A function ``frames -> DemonstrationLog`` over copies of the collectors (call with
        the lock held; the function runs without it)."""
        odom, imu, joy = copy.copy(self.odom), copy.copy(self.imu), copy.copy(self.joy)
        for c in (odom, imu, joy):
            for name, value in vars(c).items():
                if isinstance(value, (list, set)):
                    setattr(c, name, type(value)(value))
        tf = self.tf if not len(self.tf) else copy.deepcopy(self.tf)
        counts = dict(self.counts)

        def log_of(frames: list[PointCloudFrame]) -> DemonstrationLog:
            return demonstration_from_collectors(self.source, self.cfg,
                                                 self._collector_of(frames), odom, tf, joy, imu,
                                                 counts)
        return log_of

    def log(self, first_stamp_ns: int) -> DemonstrationLog | None:
        """The demonstration of the placed clouds from ``first_stamp_ns`` on (None if none)."""
        with self.lock:
            frames = [f for f in self.placed if f.stamp_ns >= first_stamp_ns]
            if not frames:
                return None
            snap = self._snapshot()
        return snap(frames)

    def placed_stamps(self) -> np.ndarray:
        with self.lock:
            return np.array([f.stamp_ns for f in self.placed], dtype=np.int64)

    def latest_pose(self) -> tuple[np.ndarray, float] | None:
        """Latest odometry position (3,) and yaw."""
        with self.lock:
            if not self.odom.stamps:
                return None
            p = np.asarray(self.odom.pos[-1], dtype=float)
            x, y, z, w = self.odom.quat[-1]
        return p, float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


# ------------------------------------------------------------------------------ the learner

class _Learner:
    """Labels from the recent clouds, the model updated in this (background) thread."""

    def __init__(self, data: LiveDemonstration, lmap: Any, model: Any, settings: NodeSettings,
                 on_model: Any) -> None:
        self.data, self.lmap, self.s = data, lmap, settings
        self.cfg = data.cfg
        self.model = model  # TraversabilityModel or None
        self.classifier = model.classifier if model is not None else None
        self.method = model.method if model is not None else "gpc_height"
        self.representation = (model.representation if model is not None
                               else "height")
        self.X: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        self.n_train = _training_size(self.classifier)
        self.n_untraversable = _training_positives(self.classifier)
        self.done_ns: int | None = None  # labels up to this stamp are taken
        self.updates: list[dict] = []
        self.on_model = on_model
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="terragp-learner", daemon=True)

    def _run(self) -> None:
        while not self.stop.wait(self.s.learn_period_s):
            try:
                self.step()
            except TerragpError as err:  # a window without usable patches: try again later
                self.updates.append({"error": str(err)})

    def step(self, final: bool = False) -> int:
        """Take the new labels; returns how many."""
        from terragp.terrain.patches import build_patch_set

        stamps = self.data.placed_stamps()
        if stamps.size < 2:
            return 0
        lag = 0 if final else 500_000_000  # a press may come a little after its cloud
        upper = int(stamps[-1]) + (1 if final else 0) - lag
        lo = int(stamps[0]) if self.done_ns is None else self.done_ns
        j = int(np.searchsorted(stamps, lo, side="left"))
        first = int(stamps[max(0, j - self.cfg.grid.history_frames)])
        if upper <= lo:
            return 0
        log = self.data.log(first)
        if log is None:
            return 0
        ps = build_patch_set(log, self.cfg.grid, self.cfg.labelling, show_progress=False)
        self.done_ns = upper
        sel = (ps.stamp_ns >= lo) & (ps.stamp_ns < upper)
        if not sel.any():
            return 0
        Xn = ps.features(self.representation)[sel]
        yn = ps.y[sel].astype(np.int64)
        with self.lock:
            self.X.append(Xn)
            self.y.append(yn)
        self._learn(Xn, yn)
        return int(yn.size)

    def _learn(self, Xn: np.ndarray, yn: np.ndarray) -> None:
        from terragp._threads import limit_blas_threads
        from terragp.terrain.ask import can_update
        from terragp.terrain.training import fit_traversability

        t0 = time.perf_counter()
        with limit_blas_threads(1):
            if self.classifier is None:
                X, y = np.concatenate(self.X), np.concatenate(self.y)
                n_pos = int(y.sum())
                if min(n_pos, y.size - n_pos) < self.s.min_labels_per_class:
                    return
                fit = fit_traversability(X, y, self.method, params=self.s.params,
                                         n_select=min(400, max(20, y.size)),
                                         max_train=None, random_state=0)
                new = fit.classifier
                n_train, how = int(fit.train_index.size), "fit"
                n_unt = int(y[fit.train_index].sum())
            elif can_update(self.classifier):
                new = copy.deepcopy(self.classifier).update(Xn, yn)
                n_train, how = self.n_train + int(yn.size), "update"
                n_unt = self.n_untraversable + int(yn.sum())
            else:
                return  # an SVM or the heuristic: no incremental form
            t1 = time.perf_counter()
            snap = self.lmap.snapshot()
            per = self.lmap.predict_snapshot(snap, new.predict_proba)
        self.lmap.set_model(new.predict_proba, snap, per, new.representation)
        with self.lock:
            self.classifier, self.n_train, self.n_untraversable = new, n_train, n_unt
        self.updates.append({"how": how, "labels": int(yn.size), "update_ms":
                             1e3 * (t1 - t0), "repredict_ms": 1e3 * (time.perf_counter() - t1),
                             "n_train": n_train})
        self.on_model()

    def n_labels(self) -> int:
        with self.lock:
            return int(sum(v.size for v in self.y))

    def training_set(self) -> tuple[np.ndarray, np.ndarray]:
        """The classifier's training inputs (original units) and labels."""
        clf = self.classifier
        if clf is None or clf.estimator_ is None or clf.scaler_ is None:
            raise InputError("no model has been learned yet: nothing to save")
        est = clf.estimator_
        X = np.asarray(est.X_train_, dtype=float) * np.asarray(clf.scaler_.scale_)
        y = (np.asarray(est.y_train_) > 0).astype(np.int64)
        return X, y


def _training_positives(classifier: Any) -> int:
    """Untraversable examples of a GPC's training set (0 when unknown)."""
    y = getattr(getattr(classifier, "estimator_", None), "y_train_", None)
    return 0 if y is None else int(np.sum(np.asarray(y) > 0))


def _training_size(classifier: Any) -> int:
    if classifier is None or classifier.estimator_ is None:
        return 0
    X = getattr(classifier.estimator_, "X_train_", None)
    if X is None:
        X = getattr(classifier.estimator_, "support_vectors_", None)
    return int(np.shape(X)[0]) if X is not None else 0


# ------------------------------------------------------------------------------ parameters

def _declare(node: Any, cfg: Config, s: NodeSettings) -> tuple[Config, NodeSettings]:
    """Declare the config keys and settings as ROS parameters; their values (``--ros-args -p``
    overrides) give the config and the settings the node runs with."""
    from rcl_interfaces.msg import ParameterDescriptor

    def desc(text: str) -> Any:
        return ParameterDescriptor(description=text, dynamic_typing=True)

    over: dict[str, Any] = {}
    for key in _CONFIG_PARAMS:
        section, name = key.split(".")
        value = getattr(getattr(cfg, section), name)
        got = node.declare_parameter(key, "" if value is None else str(value),
                                     desc(f"config {key} ('' or null = absent)")).value
        got = None if got in ("", "null", "none", "None") else str(got)
        if got != value:
            over[key] = got
    button = node.declare_parameter("joy.button", cfg.joy.button, desc("config joy.button")).value
    if int(button) != cfg.joy.button:
        over["joy.button"] = int(button)
    nulls = {k for k, v in over.items() if v is None}
    cfg = override_config(cfg, {k: v for k, v in over.items() if v is not None})
    if nulls:  # override_config skips None: set the absent topics here
        tp = cfg.topics
        cfg = replace(cfg, topics=replace(tp, **{k.split(".")[1]: None for k in nulls
                                                 if k.startswith("topics.")}))
    ext = node.declare_parameter("map.extent", list(s.extent) if s.extent else [0.0],
                                 desc("[xmin, xmax, ymin, ymax] in odom; [0.0] = grow")).value
    s = replace(
        s,
        resolution_m=float(node.declare_parameter("map.resolution_m", s.resolution_m,
                                                  desc("map cell (m)")).value),
        extent=((float(ext[0]), float(ext[1]), float(ext[2]), float(ext[3]))
                if len(ext) == 4 else None),
        refresh_points=int(node.declare_parameter(
            "map.refresh_points", s.refresh_points,
            desc("points a cloud's refresh may cut; 0 = all stale cells")).value),
        help_entropy_threshold=float(node.declare_parameter(
            "help.entropy_threshold", s.help_entropy_threshold, desc("normalized")).value),
        help_ahead_m=float(node.declare_parameter("help.ahead_m", s.help_ahead_m,
                                                  desc("m ahead")).value),
        help_period_s=float(node.declare_parameter("help.period_s", s.help_period_s,
                                                   desc("s")).value),
        min_labels_per_class=int(node.declare_parameter(
            "learn.min_labels_per_class", s.min_labels_per_class, desc("labels")).value),
        sensor_reliable=str(node.declare_parameter(
            "qos.sensor", "reliable" if s.sensor_reliable else "sensor_data",
            desc("sensor_data | reliable")).value) == "reliable",
        pending_timeout_s=float(node.declare_parameter(
            "timing.pending_timeout_s", s.pending_timeout_s, desc("s")).value))
    return cfg, s


# ------------------------------------------------------------------------------ the node

class _TraversabilityNode:
    """The rclpy node and its map thread (see the module docstring)."""

    def __init__(self, ctx: Any, cfg: Config, settings: NodeSettings, model: Any) -> None:
        import rclpy

        from terragp.terrain.live_map import LiveTraversabilityMap

        self.node = rclpy.create_node("terragp_traversability", context=ctx)
        self.cfg, self.s = _declare(self.node, cfg, settings)
        tp = self.cfg.topics
        if tp.clouds is None:
            raise InputError("topics.clouds is null, but the map needs point clouds")
        if tp.odometry is None and message_class("tf2_msgs/msg/TFMessage") is None:
            raise Ros2NotInstalledError(
                "topics.odometry is null, so the poses would come from the tf tree, but "
                "tf2_msgs has no wheel installed here; publish nav_msgs/Odometry and set "
                "topics.odometry, or install tf2_msgs")
        if model is not None and model.patch_config.height_reference != "support":
            raise InputError("this model was trained with grid.height_reference: pose; a map "
                             "needs 'support': retrain with the default")
        pcfg = model.patch_config if model is not None else self.cfg.grid
        if model is not None:
            self.cfg = replace(self.cfg, grid=model.patch_config)
        self.data = LiveDemonstration(self.cfg, self.s.pending_timeout_s)
        self.lmap = LiveTraversabilityMap(
            pcfg, model.representation if model is not None else "height",
            model.predict_proba if model is not None else None, self.s.resolution_m,
            self.s.extent, 0.0, self.s.n_headings, self.s.refresh_points or None)
        self.model = model
        self.learner = (_Learner(self.data, self.lmap, model, self.s, self._on_model)
                        if self.s.learn else None)
        self.frame_id = self.cfg.frames.odom
        self._subscribe()
        self.pub_map = self.node.create_publisher(message_class("nav_msgs/msg/OccupancyGrid"),
                                                  MAP_TOPIC, map_qos())
        self.pub_cloud = self.node.create_publisher(
            message_class("sensor_msgs/msg/PointCloud2"), MAP_CLOUD_TOPIC, reliable_qos(2))
        self.pub_help = self.node.create_publisher(
            message_class("geometry_msgs/msg/PoseStamped"), HELP_TOPIC, reliable_qos(10))
        self.pub_status = self.node.create_publisher(message_class("std_msgs/msg/String"),
                                                     STATUS_TOPIC, reliable_qos(10))
        self.stats: dict[str, Any] = {"n_clouds": 0, "last_update_ns": None,
                                      "last_update_wall": None, "map_latency_ms": None,
                                      "update_ms": None, "coverage": 0.0, "help_requests": 0,
                                      "stale_cells": 0}
        self.update_ms: list[float] = []
        self.latency_ms: list[float] = []
        self._last_help = -np.inf
        self._last_refresh_pub = -np.inf
        self._model_changed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="terragp-map", daemon=True)
        self.status_timer = self.node.create_timer(1.0, self.publish_status)

    def _subscribe(self) -> None:
        tp, d = self.cfg.topics, self.data
        qos = sensor_qos(self.s.sensor_reliable)
        sub = self.node.create_subscription
        sub(message_class("sensor_msgs/msg/PointCloud2"), str(tp.clouds), d.on_cloud, qos)
        if tp.odometry is not None:
            sub(message_class("nav_msgs/msg/Odometry"), tp.odometry,
                d.handler(d.odom, tp.odometry), qos)
        if tp.imu is not None:
            sub(message_class("sensor_msgs/msg/Imu"), tp.imu, d.handler(d.imu, tp.imu), qos)
        if tp.joy is not None:
            sub(message_class("sensor_msgs/msg/Joy"), tp.joy, d.handler(d.joy, tp.joy),
                reliable_qos(50))
        tf_cls = message_class("tf2_msgs/msg/TFMessage")
        if tf_cls is not None:
            if tp.tf is not None:
                sub(tf_cls, tp.tf, d.handler(d.tf.dynamic, tp.tf), reliable_qos(100))
            if tp.tf_static is not None:
                sub(tf_cls, tp.tf_static, d.handler(d.tf.static, tp.tf_static), map_qos())

    # ---------------------------------------------------------- the map thread
    def start(self) -> None:
        self._thread.start()
        if self.learner is not None:
            self.learner.thread.start()

    def _on_model(self) -> None:
        self._model_changed.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                if not self.map_ready():
                    if self._model_changed.is_set():
                        self._model_changed.clear()
                        self.publish_map(None)
                    if not self.refresh_stale():
                        self._stop.wait(0.02)
            except Exception as err:
                if self._stop.is_set():
                    return
                self.node.get_logger().error(f"map update failed: {err}")
                self._stop.wait(0.5)

    def map_ready(self, flush: bool = False) -> bool:
        """Map the clouds that are ready; publish; True if there were any."""
        from terragp._threads import limit_blas_threads

        ready = self.data.ready(flush)
        if not ready:
            return False
        pose = self.data.latest_pose()
        stale = 0
        for stamp, pts, _ in ready:
            t0 = time.perf_counter()
            with limit_blas_threads(1):
                stale = self.lmap.add_cloud(pts, stamp,
                                            None if pose is None else pose[0][:2])["stale_cells"]
            self.update_ms.append(1e3 * (time.perf_counter() - t0))
            self.stats["last_update_ns"] = int(stamp)
            self.stats["n_clouds"] += 1
        self.publish_map(ready[-1][2])
        self.stats["stale_cells"] = stale  # once the map with them is out
        return True

    def refresh_stale(self, everything: bool = False) -> bool:
        """Refresh stale map cells (one budget's worth, or all); publish; True if any were."""
        from terragp._threads import limit_blas_threads

        if self.lmap.stale_cells == 0:
            return False
        with limit_blas_threads(1):
            r = (self.lmap.flush() if everything
                 else self.lmap.refresh(self.s.refresh_points or None))
        now = time.monotonic()  # publish the refreshed map at most every REFRESH_PUBLISH_S
        if r["refreshed_cells"] and (r["stale_cells"] == 0
                                     or now - self._last_refresh_pub >= REFRESH_PUBLISH_S):
            self._last_refresh_pub = now
            self.publish_map(None)
        self.stats["stale_cells"] = r["stale_cells"]  # 0: the map without stale cells is out
        return True

    def publish_map(self, t_recv: float | None) -> None:
        """Publish the map and cloud; ``t_recv``: when the cloud that changed it was received
        (a ``map_latency_ms`` sample), None for a refresh or a model swap."""
        from terragp.ros2._convert import occupancy_grid, traversability_cloud

        tmap = self.lmap.current()
        if tmap.x_m.size == 0 or tmap.y_m.size == 0:
            return
        stamp = self.stats["last_update_ns"] or time.time_ns()
        res = self.s.resolution_m
        origin = (float(tmap.x_m[0] - 0.5 * res), float(tmap.y_m[0] - 0.5 * res))
        self.pub_map.publish(occupancy_grid(tmap.probability, origin, res, stamp, self.frame_id))
        ix, iy = np.nonzero(np.isfinite(tmap.probability))
        z = tmap.elevation[ix, iy] if tmap.elevation is not None else np.zeros(ix.size)
        self.pub_cloud.publish(traversability_cloud(
            tmap.x_m[ix], tmap.y_m[iy], np.nan_to_num(z), tmap.probability[ix, iy],
            tmap.entropy[ix, iy], stamp, self.frame_id))
        if t_recv is not None:
            self.latency_ms.append(1e3 * (time.monotonic() - t_recv))
        self.stats.update(map_latency_ms=self.latency_ms[-1] if self.latency_ms else None,
                          last_update_wall=time.time(),
                          coverage=tmap.coverage,
                          update_ms=self.update_ms[-1] if self.update_ms else None)
        self._maybe_ask(tmap, stamp)

    def _maybe_ask(self, tmap: Any, stamp: int) -> None:
        from terragp.ros2._convert import pose_stamped
        from terragp.terrain.ask import questions_from_map

        if time.monotonic() - self._last_help < self.s.help_period_s:
            return
        pose = self.data.latest_pose()
        if pose is None or not np.isfinite(tmap.probability).any():
            return
        (px, py, _), yaw = pose
        X, Y = np.meshgrid(tmap.x_m, tmap.y_m, indexing="ij")
        dx, dy = X - px, Y - py
        ahead = ((np.hypot(dx, dy) <= self.s.help_ahead_m)
                 & (dx * np.cos(yaw) + dy * np.sin(yaw) > 0))
        if not ahead.any():
            return
        per = np.where(ahead[None], tmap.p_per_heading, np.nan)
        masked = replace(tmap, probability=np.where(ahead, tmap.probability, np.nan),
                         probability_per_heading=per)
        line = np.stack([px + np.cos(yaw) * np.linspace(0, self.s.help_ahead_m, 7),
                         py + np.sin(yaw) * np.linspace(0, self.s.help_ahead_m, 7)], axis=1)
        qs = questions_from_map(masked, line, n=1)
        if not qs or qs[0]["entropy"] < self.s.help_entropy_threshold:
            return
        q = qs[0]
        self.pub_help.publish(pose_stamped(q["x_m"], q["y_m"], 0.0, q["yaw_rad"], stamp,
                                           self.frame_id))
        self._last_help = time.monotonic()
        self.stats["help_requests"] += 1

    def status(self) -> dict:
        clf = self.model.classifier if self.model is not None else None
        n_train = self.learner.n_train if self.learner is not None else _training_size(clf)
        n_unt = (self.learner.n_untraversable if self.learner is not None
                 else _training_positives(clf))
        with self.data.lock:
            pending = len(self.data.pending)
        return {"n_train": n_train, "n_untraversable": n_unt,
                "n_labels": self.learner.n_labels() if self.learner is not None else 0,
                "labels_until_ns": self.learner.done_ns if self.learner is not None else None,
                "model": (self.model.method if self.model is not None else
                          ("gpc_height" if self.learner and self.learner.classifier else None)),
                "learning": self.learner is not None, "pending_clouds": pending,
                "dropped_clouds": len(self.data.dropped), "received": dict(self.data.counts),
                "last_dropped": self.data.dropped[-1] if self.data.dropped else None,
                **self.stats}

    def publish_status(self) -> None:
        from terragp.ros2._convert import string_msg

        self.pub_status.publish(string_msg(json.dumps(_strict(self.status()))))

    def shutdown(self) -> dict:
        """Map what is pending, take the last labels, stop the threads; the final status."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)
        while self.map_ready(flush=True):
            pass
        self.refresh_stale(everything=True)
        if self.learner is not None:
            self.learner.stop.set()
            if self.learner.thread.is_alive():
                self.learner.thread.join(timeout=60)
            with contextlib.suppress(TerragpError):  # the labels of the last clouds
                self.learner.step(final=True)
        return self.status()


def _strict(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def run_traversability_node(config: Config | None = None, model_path: str | Path | None = None,
                            settings: NodeSettings | None = None,
                            ros_args: list[str] | None = None,
                            duration_s: float | None = None,
                            stop: threading.Event | None = None) -> dict:
    """Run ``terragp node traversability`` until interrupted, ``duration_s`` or ``stop``.

    Parameters
    ----------
    config : Config, optional
        Topics, frames, button, grid (the ROS parameters override it).
    model_path : str or Path, optional
        A ``traversability`` model file (``--model``); without it ``settings.learn`` is needed.
    settings : NodeSettings, optional
    ros_args : list of str, optional
        ``--ros-args -p key:=value ...``.
    duration_s : float, optional
        Stop after this long (wall).
    stop : threading.Event, optional

    Returns
    -------
    dict
        The final status, with ``update_ms`` and ``map_latency_ms`` medians and 95th
        percentiles, ``learner_updates`` and ``saved_model``.

    Raises
    ------
    InputError
        Neither a model nor ``learn``; a model of another kind; ``save_model`` exists without
        ``force``.
    Ros2NotInstalledError
        rclpy or a message wheel is missing.
    """
    from terragp._outdir import check_output_file
    from terragp.terrain.model import load_traversability_model

    s = settings or NodeSettings()
    cfg = as_config(config)
    if model_path is None and not s.learn:
        raise InputError("node traversability needs --model MODEL, --learn, or both")
    if s.save_model and not s.learn:
        raise InputError("--save-model saves what the node learned: give --learn too")
    out = check_output_file(s.save_model, s.force) if s.save_model else None
    model = load_traversability_model(model_path) if model_path is not None else None
    require_rclpy()
    import rclpy

    with node_context(ros_args) as ctx:
        tn = _TraversabilityNode(ctx, cfg, s, model)
        from terragp.ros2._runtime import spin_in_thread

        ex, spin = spin_in_thread(tn.node, ctx)
        tn.start()
        t_end = None if duration_s is None else time.monotonic() + float(duration_s)
        try:
            while rclpy.ok(context=ctx):
                if stop is not None and stop.is_set():
                    break
                if t_end is not None and time.monotonic() > t_end:
                    break
                time.sleep(0.05)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the normal end of a node
            pass
        finally:
            final = tn.shutdown()
            with contextlib.suppress(Exception):  # the context may be shut down already
                tn.publish_status()
                time.sleep(0.2)  # let the last status out
            ex.shutdown(timeout_sec=1.0)
            spin.join(timeout=5.0)
            tn.node.destroy_node()
    final["update_ms_median"], final["update_ms_p95"] = _median_p95(tn.update_ms)
    final["map_latency_ms_median"], final["map_latency_ms_p95"] = _median_p95(tn.latency_ms)
    final["learner_updates"] = tn.learner.updates if tn.learner is not None else []
    final["saved_model"] = None
    if out is not None and tn.learner is not None and tn.learner.classifier is not None:
        final["saved_model"] = str(_save(out, tn, s.force))
    return _strict(final)


def _median_p95(v: list[float]) -> tuple[float | None, float | None]:
    if not v:
        return None, None
    return float(np.median(v)), float(np.percentile(v, 95))


def _save(out: Path, tn: _TraversabilityNode, force: bool) -> Path:
    from terragp.terrain.model import save_traversability_model

    lr = tn.learner
    if lr is None or lr.classifier is None:
        raise InputError("no model has been learned: nothing to save")
    X, y = lr.training_set()
    clf = lr.classifier
    training = {"source": "live", "n_labels_live": lr.n_labels(),
                "base_model": (tn.model.header.get("training_data_sha256")
                               if tn.model is not None else None)}
    params = clf.fitted_params_
    path, _ = save_traversability_model(
        out, clf, X, y, patch_config=tn.cfg.grid, label_config=tn.cfg.labelling,
        selection={"selection": "live", "params": params}, training=training,
        frames={"poses": tn.cfg.frames.odom, "robot": tn.cfg.frames.base}, force=force)
    return path
