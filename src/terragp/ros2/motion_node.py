"""``terragp node motion``: seed 001's Algorithm 1 live, as a ROS 2 node.

The node runs the very streaming predictor of ``terragp motion predict``
(:class:`terragp.motion.pipeline.DynamicPredictor`): every full window of 128
vertical-acceleration samples of a robot faster than the model's ``tau`` is classified (FFT,
GPC; Algorithm 1, lines 3-5), the 2-step Bayes filter updates the terrain belief (line 6) and
the terrain of the highest belief becomes the applied model (line 7); every command advances
the UKF with that terrain's GP velocity model (lines 9-10), open loop from the first pose.
At each command it publishes (line 11):

``/terragp/terrain`` (``std_msgs/String``, JSON)
    ``stamp_ns``, ``stamp``, ``belief`` (terrain -> probability), ``applied`` (the model the
    coming period applies, ``mixture`` before the first classification), ``n_classifications``,
    ``classified`` (whether a window was classified since the previous command), ``anchor``
    and ``step_ms`` (the node's compute time for this command).
``/terragp/predicted_path`` (``nav_msgs/Path``)
    The belief at the command's stamp and ``n = ceil(horizon_s / period)`` command periods
    ahead, the command held (:meth:`~terragp.motion.pipeline.DynamicPredictor.lookahead`);
    ``period`` is the median of the last ten command intervals.
``/terragp/predicted_pose`` (``geometry_msgs/PoseWithCovarianceStamped``)
    The pose at the horizon with the UKF's (x, y, yaw) covariance in the 6 x 6.

``anchor``: ``open_loop`` (default) starts the look-ahead from the open-loop belief, which is
what ``motion predict`` computes offline: the path's first pose at command ``k`` is row ``k``
of its ``prediction.csv``, its second (when the next command comes one period later) row
``k + 1``. ``pose`` starts it from the measured pose at the command (odometry interpolated at
its stamp) with the filter's velocities, for a planner that wants where the robot will be.

Ordering. The offline replay feeds every IMU sample stamped at or before a command before that
command. Live, the two topics arrive independently, so :class:`MotionStream` holds the IMU
samples and processes a command once the IMU (and, where a pose is needed, the odometry) has
passed its stamp, or ``sync_timeout_s`` after it arrived: the same inputs in the same order
give the same outputs as offline, at the cost of at most one IMU period of waiting. A stamp
more than :data:`RESTART_JUMP_S` before the newest of its topic (a bag played again) starts a
new drive: a fresh predictor, standing at the next first pose.

:class:`MotionStream` is pure Python (no rclpy); :func:`run_motion_node` wraps it in a node;
:func:`terragp.cli.node_motion.add_motion_parser` adds ``motion`` to a ``terragp node`` command
group.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config, as_config
from terragp.errors import InputError, TerragpError
from terragp.filters import ukf
from terragp.logs import DriveLog
from terragp.motion.model_file import MotionModel, load_motion_model
from terragp.motion.pipeline import DynamicPredictor, initial_pose_state
from terragp.ros2._runtime import (
    _require_message,
    map_qos,
    node_context,
    reliable_qos,
    require_rclpy,
    sensor_qos,
)

__all__ = [
    "ANCHORS",
    "DEFAULT_HORIZON_S",
    "OUTPUT_TOPICS",
    "RESTART_JUMP_S",
    "MotionStream",
    "MotionUpdate",
    "run_motion_node",
]

#: Where the look-ahead starts: the open-loop belief (as ``motion predict``) or the measured pose.
ANCHORS = ("open_loop", "pose")
DEFAULT_HORIZON_S = 3.0
#: Seed 001's command rate (about 3 Hz): the look-ahead period before two commands are known.
DEFAULT_PERIOD_S = 1.0 / 3.0
OUTPUT_TOPICS = {"terrain": "/terragp/terrain", "predicted_path": "/terragp/predicted_path",
                 "predicted_pose": "/terragp/predicted_pose"}
_N_PERIODS = 10  # command intervals whose median is the look-ahead period
_MAX_IMU_BUFFER = 200_000  # samples held before the first command (33 min at 100 Hz)
_MAX_POSES = 400
#: A stamp this far (s) before the newest of its topic starts a new drive (a bag looped).
RESTART_JUMP_S = 1.0


@dataclass(frozen=True)
class MotionUpdate:
    """What the node publishes for one command.

    Attributes
    ----------
    stamp_ns : int
        The command's stamp.
    classes : tuple of str
        The terrains.
    belief : ndarray (C,)
        The Bayes filter's terrain belief at the stamp.
    applied : str
        The model the command's period applies (``mixture`` before the first classification).
    classified : bool
        Whether a window was classified since the previous command.
    n_classifications : int
        Windows classified so far.
    path_stamp_ns : ndarray (n + 1,)
        The stamp and ``n`` periods ahead.
    path_mean : ndarray (n + 1, 3)
        ``x, y, theta`` (UKF mean); row 0 at the stamp (open loop: the offline prediction's
        row for this command).
    path_cov : ndarray (n + 1, 3, 3)
    state_mean, state_cov : ndarray (5,), (5, 5)
        The open-loop belief ``[x, y, theta, v_prev, omega_prev]`` at the stamp.
    anchor : str
        Where the look-ahead started (:data:`ANCHORS`; ``open_loop`` also when ``pose`` was
        asked but no pose has arrived).
    period_s : float
        The look-ahead's step.
    step_s : float
        Compute time of this command (the IMU it released, the filter, the look-ahead).
    wait_s : float
        How long the command waited for the IMU or pose to pass its stamp.
    """

    stamp_ns: int
    classes: tuple[str, ...]
    belief: np.ndarray
    applied: str
    classified: bool
    n_classifications: int
    path_stamp_ns: np.ndarray
    path_mean: np.ndarray
    path_cov: np.ndarray
    state_mean: np.ndarray
    state_cov: np.ndarray
    anchor: str
    period_s: float
    step_s: float = 0.0
    wait_s: float = 0.0


@dataclass
class _Counters:
    commands: int = 0
    imu: int = 0
    dropped_commands: int = 0
    dropped_imu: int = 0
    dropped_poses: int = 0
    timed_out: int = 0
    restarts: int = 0


class MotionStream:
    """Commands, IMU and poses as they arrive -> :class:`MotionUpdate` per command.

    Parameters
    ----------
    model : MotionModel
        A ``motion train`` model.
    horizon_s : float
        Look-ahead (s); 0 publishes the belief at the command only.
    anchor : {"open_loop", "pose"}
        Where the look-ahead starts (module docstring).
    sync_timeout_s : float
        How long a command waits for the IMU (and pose) to pass its stamp.
    use_imu, use_pose : bool
        Whether IMU and pose topics are subscribed: without them a command never waits for
        them (without IMU no window is classified; without a pose the start is the origin).
    command_period_s : float, optional
        Fixed look-ahead period; default the median of the last ten command intervals
        (:data:`DEFAULT_PERIOD_S` before the second command).
    initial_terrain : str, optional
        As ``motion predict --initial-terrain``.

    Raises
    ------
    InputError
        A bad ``anchor``, ``horizon_s``, ``sync_timeout_s``, ``command_period_s`` or
        ``initial_terrain``.
    """

    def __init__(self, model: MotionModel, *, horizon_s: float = DEFAULT_HORIZON_S,
                 anchor: str = "open_loop", sync_timeout_s: float = 0.05, use_imu: bool = True,
                 use_pose: bool = True, command_period_s: float | None = None,
                 initial_terrain: str | None = None) -> None:
        if anchor not in ANCHORS:
            raise InputError(f"anchor must be one of {list(ANCHORS)}, got {anchor!r}")
        if not (math.isfinite(horizon_s) and 0.0 <= horizon_s <= 600.0):
            raise InputError(f"horizon_s must be between 0 and 600 s, got {horizon_s}")
        if not (math.isfinite(sync_timeout_s) and 0.0 <= sync_timeout_s <= 10.0):
            raise InputError(f"sync_timeout_s must be between 0 and 10 s, got {sync_timeout_s}")
        if command_period_s is not None and not (math.isfinite(command_period_s)
                                                 and 0.0 < command_period_s <= 60.0):
            raise InputError("command_period_s must be a period in (0, 60] s or unset (the "
                             f"measured command period), got {command_period_s}")
        if initial_terrain is not None and initial_terrain not in model.velocity:
            raise InputError(f"unknown terrain {initial_terrain!r}; the model knows "
                             f"{sorted(model.velocity)}")
        self.model = model
        self.horizon_s = float(horizon_s)
        self.anchor = anchor
        self.sync_timeout_s = float(sync_timeout_s)
        self.use_imu, self.use_pose = bool(use_imu), bool(use_pose)
        self.command_period_s = command_period_s
        self.initial_terrain = initial_terrain
        self.counters = _Counters()
        self._restart()
        self.classes = tuple(self.predictor.classes)

    def _restart(self) -> None:
        """A new drive: a fresh predictor (standing, the prior belief) and empty buffers."""
        m = self.model
        self.predictor = DynamicPredictor(m.classifier, m.velocity, tau_mps=m.tau_mps,
                                          initial_terrain=self.initial_terrain)
        self._imu: deque[tuple[int, float]] = deque()
        self._imu_last: int | None = None  # the newest IMU stamp received
        self._poses: deque[tuple[int, float, float, float]] = deque(maxlen=_MAX_POSES)
        self._cmds: deque[tuple[int, float, float, float]] = deque()  # stamp, v, omega, arrival
        self._last_cmd: int | None = None  # the newest command stamp accepted
        self._stamps: deque[int] = deque(maxlen=_N_PERIODS + 1)
        self._started = False

    def _jumped_back(self, stamp_ns: int, last: int | None) -> bool:
        """Time went back more than :data:`RESTART_JUMP_S` (a bag played again, ``--loop``):
        restart (counted) and take the message."""
        if last is not None and stamp_ns < last - RESTART_JUMP_S * 1e9:
            self.counters.restarts += 1
            self._restart()
            return True
        return False

    # -- inputs --------------------------------------------------------------------------
    def add_imu(self, stamp_ns: int, az: float) -> None:
        """One IMU sample; one stamped at or before the newest one is dropped (counted),
        unless time went back over :data:`RESTART_JUMP_S`: then the stream restarts."""
        self._jumped_back(stamp_ns, self._imu_last)
        if self._imu_last is not None and stamp_ns <= self._imu_last:
            self.counters.dropped_imu += 1
            return
        self._imu_last = int(stamp_ns)
        self._imu.append((int(stamp_ns), float(az)))
        self.counters.imu += 1
        if not self._started and len(self._imu) > _MAX_IMU_BUFFER:
            self._imu.popleft()

    def add_pose(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        """One measured pose in the odometry frame; out-of-order ones are dropped (counted);
        a jump back restarts, as for the IMU."""
        self._jumped_back(stamp_ns, self._poses[-1][0] if self._poses else None)
        if self._poses and stamp_ns <= self._poses[-1][0]:
            self.counters.dropped_poses += 1
            return
        self._poses.append((int(stamp_ns), float(x), float(y), float(yaw)))

    def add_command(self, stamp_ns: int, v: float, omega: float, arrival_s: float) -> None:
        """One command ``(v, omega)``, arrived at ``arrival_s`` (a monotonic clock, as
        :meth:`poll`'s). A repeated, older or non-finite command is dropped (counted), as the
        offline replay drops repeated stamps; a jump back restarts, as for the IMU."""
        self._jumped_back(stamp_ns, self._last_cmd)
        if not (math.isfinite(v) and math.isfinite(omega)) or (
                self._last_cmd is not None and stamp_ns <= self._last_cmd):
            self.counters.dropped_commands += 1
            return
        self._last_cmd = int(stamp_ns)
        self._cmds.append((int(stamp_ns), float(v), float(omega), float(arrival_s)))

    # -- processing ----------------------------------------------------------------------
    def _needs_pose(self) -> bool:
        return self.use_pose and (not self._started or self.anchor == "pose")

    def _ready(self, stamp_ns: int, arrival_s: float, now_s: float) -> bool:
        imu_ok = not self.use_imu or (self._imu_last is not None and self._imu_last > stamp_ns)
        pose_ok = not self._needs_pose() or (bool(self._poses)
                                            and self._poses[-1][0] >= stamp_ns)
        return (imu_ok and pose_ok) or now_s - arrival_s >= self.sync_timeout_s

    def poll(self, now_s: float) -> list[MotionUpdate]:
        """Process the commands whose inputs are complete (or that waited long enough)."""
        out = []
        while self._cmds and self._ready(self._cmds[0][0], self._cmds[0][3], now_s):
            stamp, v, omega, arrival = self._cmds.popleft()
            out.append(self._process(stamp, v, omega, now_s - arrival))
        return out

    def replay(self, log: DriveLog) -> list[MotionUpdate]:
        """What the node publishes for a drive: its IMU, odometry (where ``log.meta``
        says it has one) and commands fed in stamp order (at equal stamps the command first, as
        it may arrive before the IMU of its stamp), each command released as soon as its inputs
        are complete, as on the robot but without waiting."""
        from terragp._geometry import yaw_from_quaternion

        az = np.asarray(log.imu.linear_acceleration, dtype=float)[:, 2]
        ev: list[tuple[int, int, float, float, float]] = [
            (int(t), 1, float(a), 0.0, 0.0) for t, a in
            zip(np.asarray(log.imu.stamp_ns), az, strict=True)]
        if log.meta.get("odometry", True):
            yaw = yaw_from_quaternion(np.asarray(log.pose.orientation, dtype=float))
            ev += [(int(t), 2, float(p[0]), float(p[1]), float(y)) for t, p, y in
                   zip(np.asarray(log.pose.stamp_ns), log.pose.position, yaw, strict=True)]
        c = log.commands
        ev += [(int(t), 0, float(v), float(w), 0.0) for t, v, w in
               zip(np.asarray(c.stamp_ns), c.linear_x, c.angular_z, strict=True)]
        ev.sort(key=lambda e: (e[0], e[1]))
        out: list[MotionUpdate] = []
        for t, kind, a, b, w in ev:
            if kind == 1:
                self.add_imu(t, a)
            elif kind == 2:
                self.add_pose(t, a, b, w)
            else:
                self.add_command(t, a, b, 0.0)
            out += self.poll(0.0)  # no time passes: a command goes once its inputs are in
        return out + self.poll(math.inf)

    @property
    def last_imu_ns(self) -> int | None:
        """The newest IMU stamp received (None before the first)."""
        return self._imu_last

    def pending(self) -> int:
        """Commands waiting for their inputs."""
        return len(self._cmds)

    def _pose_at(self, stamp_ns: int) -> np.ndarray | None:
        """The measured pose at ``stamp_ns``: linear between the poses around it, the yaw along
        the shorter arc (``np.interp`` of the unwrapped yaw, as ``motion predict``); the
        nearest end outside them; None without a pose."""
        if not self._poses:
            return None
        t = np.fromiter((p[0] for p in self._poses), dtype=np.int64, count=len(self._poses))
        P = np.asarray(self._poses, dtype=float)  # column 0 (the stamp) is not used as floats
        i = int(np.searchsorted(t, stamp_ns, side="left"))
        if i == 0:
            return P[0, 1:].copy()
        if i == t.size:
            return P[-1, 1:].copy()
        t0, t1 = int(t[i - 1]), int(t[i])
        yaw = np.unwrap(P[i - 1 : i + 1, 3])
        # as np.interp over the series: the offsets from the series' first stamp, as floats
        tq, tf0, tf1 = float(stamp_ns - int(t[0])), float(t0 - int(t[0])), float(t1 - int(t[0]))
        f = (tq - tf0) / (tf1 - tf0)
        a, b = P[i - 1, 1:3], P[i, 1:3]
        return np.array([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]),
                         yaw[0] + f * (yaw[1] - yaw[0])])

    def _period_s(self) -> float:
        if self.command_period_s is not None:
            return float(self.command_period_s)
        if len(self._stamps) < 2:
            return DEFAULT_PERIOD_S
        return float(np.median(np.diff(np.asarray(self._stamps, dtype=np.int64)))) * 1e-9

    def _process(self, stamp: int, v: float, omega: float, wait_s: float) -> MotionUpdate:
        t0 = time.perf_counter()
        pred = self.predictor
        n_imu = 0
        while n_imu < len(self._imu) and self._imu[n_imu][0] <= stamp:
            n_imu += 1
        if n_imu:
            chunk = [self._imu.popleft() for _ in range(n_imu)]
            pred.add_imu(np.array([c[0] for c in chunk], dtype=np.int64),
                         np.array([c[1] for c in chunk], dtype=float))
        if not self._started:  # standing at the measured pose at the first command (or 0)
            start = self._pose_at(stamp)
            if start is not None:
                pred.state = initial_pose_state(*start)
            self._started = True
        n_before = len(pred.classifications)
        half = 0.5 * self.model.track_width_m * omega  # l = v - omega b / 2, r = v + omega b / 2
        pred.add_command(stamp, v - half, v + half)
        self._stamps.append(stamp)
        self.counters.commands += 1
        if wait_s >= self.sync_timeout_s and self.sync_timeout_s > 0:
            self.counters.timed_out += 1
        period = self._period_s()
        # steps to cover the horizon; a period a few ns off 1 / rate does not add one
        n = math.ceil(self.horizon_s / period - 1e-6) if self.horizon_s > 0 else 0
        anchor, start_state = "open_loop", None
        if self.anchor == "pose":
            xyt = self._pose_at(stamp)
            if xyt is not None:
                anchor = "pose"
                base = initial_pose_state(*xyt)
                mean = np.concatenate([xyt, pred.state.mean[3:]])
                cov = pred.state.cov.copy()
                cov[:3, :] = 0.0
                cov[:, :3] = 0.0
                cov[:3, :3] = base.cov[:3, :3]
                start_state = ukf.GaussianState(mean, cov)
        means, covs = pred.lookahead(n, period, start_state)
        stamps = stamp + np.round(np.arange(n + 1) * period * 1e9).astype(np.int64)
        applied = pred.applied or ""
        return MotionUpdate(
            stamp_ns=stamp, classes=self.classes, belief=pred.belief.belief.copy(),
            applied=applied, classified=len(pred.classifications) > n_before,
            n_classifications=len(pred.classifications), path_stamp_ns=stamps,
            path_mean=means[:, :3].copy(), path_cov=covs[:, :3, :3].copy(),
            state_mean=pred.state.mean.copy(), state_cov=pred.state.cov.copy(), anchor=anchor,
            period_s=period, step_s=time.perf_counter() - t0, wait_s=max(wait_s, 0.0))


# ------------------------------------------------------------------------------------- node

def _parameters(cfg: Config, model_path: str, horizon_s: float, anchor: str,
                initial_terrain: str | None) -> dict[str, Any]:
    """The node's ROS parameters (name -> default); ``topics.*`` ``''`` means absent."""
    tp = cfg.topics
    return {
        "model": model_path, "horizon_s": float(horizon_s), "anchor": anchor,
        "sync_timeout_s": 0.05, "command_period_s": 0.0,
        "initial_terrain": initial_terrain or "",
        "topics.cmd": tp.cmd or "", "topics.imu": tp.imu or "",
        "topics.odometry": tp.odometry or "",
        "motion.command_type": cfg.motion.command_type,
        "timing.use_header_stamps": bool(cfg.timing.use_header_stamps),
        "frames.odom": cfg.frames.odom,
        **{f"output.{k}": v for k, v in OUTPUT_TOPICS.items()},
    }


def _coerce(name: str, value: Any, default: Any) -> Any:
    """A ROS parameter's value as its default's type (``-p horizon_s:=2`` is an integer to
    ROS), or :class:`InputError` naming it."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(value, (str, int, float)) and not isinstance(value, bool):
        return str(value)
    kind = {bool: "true or false", float: "a number"}.get(type(default), "a string")
    raise InputError(f"ROS parameter {name} must be {kind}, got {value!r}")


def run_motion_node(model: str | Path | MotionModel | None = None, *,
                    config: Config | None = None, horizon_s: float = DEFAULT_HORIZON_S,
                    anchor: str = "open_loop", initial_terrain: str | None = None,
                    ros_args: list[str] | None = None, node_name: str = "terragp_motion",
                    max_updates: int | None = None, duration_s: float | None = None,
                    on_update: Callable[[MotionUpdate], None] | None = None) -> dict:
    """Run ``terragp node motion`` until Ctrl-C, ``max_updates`` commands or ``duration_s``.

    Parameters
    ----------
    model : str, Path or MotionModel, optional
        A ``motion train`` model (or the ROS parameter ``model``).
    config : Config, optional
        Topics (``topics.cmd``, ``topics.imu``, ``topics.odometry``; null = not subscribed),
        ``motion.command_type`` (``auto``: the type the command topic carries),
        ``timing.use_header_stamps``, ``frames.odom`` (the output frame without odometry).
    horizon_s, anchor, initial_terrain
        As :class:`MotionStream`; ROS parameters of the same names override them.
    ros_args : list of str, optional
        rclpy arguments, ``["--ros-args", "-p", "name:=value", ...]`` (remappings too).
    node_name : str
    max_updates, duration_s : optional
        Stop after that many published commands, or that many seconds (tests, benchmarks).
    on_update : callable, optional
        Called with each :class:`MotionUpdate` after it is published.

    Returns
    -------
    dict
        ``n_updates``, ``n_classifications``, the stream's counters, ``step_ms`` (compute per
        command) and ``publish_ms`` (from the callback that released a command to its last
        publish), each as ``median`` and ``p95``.

    Raises
    ------
    Ros2NotInstalledError
        rclpy or a message wheel absent (``pip install "terragp[ros2]"``).
    InputError
        No model, a topic of the wrong type, a bad parameter.
    ModelFileError
        ``model`` is not a motion model file.
    """
    cfg = as_config(config)
    rclpy = require_rclpy()
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from terragp.ros2 import _motion_convert as mc

    model_path = "" if model is None or isinstance(model, MotionModel) else str(model)
    with node_context(ros_args) as context:
        node = rclpy.create_node(node_name, context=context)
        try:
            params = _parameters(cfg, model_path, horizon_s, anchor, initial_terrain)
            any_type = ParameterDescriptor(dynamic_typing=True)
            values = {k: _coerce(k, node.declare_parameter(k, v, any_type).value, v)
                      for k, v in params.items()}
            stream, topics, ctype = _stream_of(values, model, mc)
            live = _LiveMotion(node, stream, topics, ctype, values, mc, on_update)
            executor = _executor(context, SingleThreadedExecutor)
            executor.add_node(node)
            t_end = None if duration_s is None else time.monotonic() + float(duration_s)
            try:
                while context.ok() and live.fatal is None:
                    executor.spin_once(timeout_sec=0.05)
                    if max_updates is not None and len(live.publish_s) >= max_updates:
                        break
                    if t_end is not None and time.monotonic() >= t_end:
                        break
            except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C, SIGTERM: stop
                pass
            if live.fatal is not None:
                raise live.fatal
            return live.summary()
        finally:
            node.destroy_node()


def _stream_of(values: dict[str, Any], model: str | Path | MotionModel | None, mc: Any
               ) -> tuple[MotionStream, dict[str, str | None], str]:
    """The stream, the input topics and the command type the parameters ask for."""
    if isinstance(model, MotionModel) and values["model"] == "":
        mm = model
    elif values["model"]:
        mm = load_motion_model(values["model"])
    else:
        raise InputError("terragp node motion needs a model: --model MODEL (a model file "
                         "of `terragp motion train`) or -p model:=MODEL")
    topics = {k: (values[f"topics.{k}"] or None) for k in ("cmd", "imu", "odometry")}
    if topics["cmd"] is None:
        raise InputError("topics.cmd is empty: the node predicts from the commands; set "
                         "-p topics.cmd:=/cmd_vel")
    ctype = str(values["motion.command_type"])
    if ctype not in ("auto", *mc.COMMAND_TYPES):
        raise InputError(f"motion.command_type must be auto, Twist or TwistStamped, got "
                         f"{ctype!r}")
    period = float(values["command_period_s"])
    stream = MotionStream(
        mm, horizon_s=float(values["horizon_s"]), anchor=str(values["anchor"]),
        sync_timeout_s=float(values["sync_timeout_s"]),
        use_imu=topics["imu"] is not None, use_pose=topics["odometry"] is not None,
        command_period_s=period if period > 0 else None,
        initial_terrain=values["initial_terrain"] or None)
    return stream, topics, ctype


def _executor(context: Any, fallback: Any) -> Any:
    """rclpy's EventsExecutor (its C++ event queue takes a 100 Hz IMU and odometry without
    rebuilding a wait set per message) where it exists and ``TERRAGP_ROS_EXECUTOR`` is not
    ``single``; else ``fallback`` (the SingleThreadedExecutor)."""
    import os

    if os.environ.get("TERRAGP_ROS_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return fallback(context=context)


def _quantiles_ms(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None}
    a = np.asarray(values, dtype=float) * 1e3
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


class _LiveMotion:
    """The node's subscriptions, type checks and publishers around a :class:`MotionStream`."""

    def __init__(self, node: Any, stream: MotionStream, topics: dict[str, str | None],
                 command_type: str, values: dict[str, Any], mc: Any,
                 on_update: Callable[[MotionUpdate], None] | None) -> None:
        self.node, self.stream, self.topics, self.mc = node, stream, topics, mc
        self.command_type = command_type
        self.use_header = bool(values["timing.use_header_stamps"])
        self.frame_id = str(values["frames.odom"]) or "odom"
        self.on_update = on_update
        self.fatal: TerragpError | None = None
        self.step_s: list[float] = []
        self.publish_s: list[float] = []
        self._cmd_sub: Any = None
        self._clock_warned = False
        self._expected: dict[str, tuple[str, ...]] = {}
        # best effort, but deep: the default 5 lose IMU samples at 100 Hz whenever a command's
        # step runs long, and one lost sample breaks a 128-sample window
        if topics["imu"] is not None:
            self._expected[topics["imu"]] = ("sensor_msgs/msg/Imu",)
            node.create_subscription(_require_message("sensor_msgs/msg/Imu"), topics["imu"],
                                     self._on_imu, sensor_qos(depth=1000))
        if topics["odometry"] is not None:
            self._expected[topics["odometry"]] = ("nav_msgs/msg/Odometry",)
            node.create_subscription(_require_message("nav_msgs/msg/Odometry"), topics["odometry"],
                                     self._on_pose, sensor_qos(depth=200))
        cmd_topic = str(topics["cmd"])
        self._expected[cmd_topic] = (tuple(mc.COMMAND_TYPES.values()) if command_type == "auto"
                                     else (mc.COMMAND_TYPES[command_type],))
        if command_type != "auto":
            self._subscribe_commands(mc.COMMAND_TYPES[command_type])
        self.pubs = {
            "terrain": node.create_publisher(_require_message("std_msgs/msg/String"),
                                             values["output.terrain"], reliable_qos(10)),
            "path": node.create_publisher(_require_message("nav_msgs/msg/Path"),
                                          values["output.predicted_path"], map_qos()),
            "pose": node.create_publisher(
                _require_message("geometry_msgs/msg/PoseWithCovarianceStamped"),
                values["output.predicted_pose"], reliable_qos(10)),
        }
        self._check_types()
        node.create_timer(0.5, self._check_types)
        node.create_timer(min(0.01, max(stream.sync_timeout_s / 2, 0.001)), self._on_timer)
        node.get_logger().info(
            f"terragp node motion: terrains {list(stream.classes)}, commands "
            f"{cmd_topic} ({command_type}), IMU {topics['imu']}, pose {topics['odometry']}, "
            f"horizon {stream.horizon_s} s, anchor {stream.anchor}, command step "
            + ("compiled (numba)" if stream.predictor.compiled_step
               else 'numpy (pip install "terragp[fast]" compiles it)'))

    # -- types ---------------------------------------------------------------------------
    def _subscribe_commands(self, type_name: str) -> None:
        self._cmd_sub = self.node.create_subscription(
            _require_message(type_name), str(self.topics["cmd"]), self._on_command,
            sensor_qos(depth=10))
        self._cmd_type = type_name

    def _check_types(self) -> None:
        """A topic published with another type than the node needs is an error; with
        ``motion.command_type: auto`` the command subscription is made once the topic's type
        is seen."""
        graph = dict(self.node.get_topic_names_and_types())
        for topic, expected in self._expected.items():
            seen = graph.get(topic, [])
            wrong = [t for t in seen if t not in expected]
            if wrong:
                self.fatal = InputError(
                    f"{topic} carries {', '.join(wrong)}, but terragp node motion needs "
                    f"{' or '.join(expected)} there; set the topic with -p topics.<name>:=TOPIC"
                    + (" or motion.command_type" if topic == self.topics["cmd"] else ""))
                return
        if self._cmd_sub is None:
            seen = graph.get(str(self.topics["cmd"]), [])
            if len(seen) > 1:
                self.fatal = InputError(
                    f"{self.topics['cmd']} carries both {' and '.join(seen)}; choose one with "
                    "-p motion.command_type:=Twist or TwistStamped")
            elif seen:
                self._subscribe_commands(seen[0])

    # -- callbacks -----------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(self.node.get_clock().now().nanoseconds)

    def _on_imu(self, msg: Any) -> None:
        t0 = time.perf_counter()
        self.stream.add_imu(*self.mc.imu_az_of(msg, self._now_ns(), self.use_header))
        self._release(t0)

    def _on_pose(self, msg: Any) -> None:
        t0 = time.perf_counter()
        stamp, x, y, yaw, frame = self.mc.odometry_xyt_of(msg, self._now_ns(), self.use_header)
        self.frame_id = frame
        self.stream.add_pose(stamp, x, y, yaw)
        self._release(t0)

    def _on_command(self, msg: Any) -> None:
        t0 = time.perf_counter()
        stamp, v, w = self.mc.command_of(msg, self._now_ns(), self.use_header)
        imu_last = self.stream.last_imu_ns
        if (not self._clock_warned and imu_last is not None
                and abs(imu_last - stamp) > 5_000_000_000):
            # a plain Twist is stamped by the node's clock, the IMU by its header: a bag
            # played without /clock puts them on different clocks
            self._clock_warned = True
            self.node.get_logger().warning(
                f"commands and IMU are {abs(imu_last - stamp) * 1e-9:.1f} s apart: plain "
                "geometry_msgs/Twist is stamped by this node's clock, the IMU by its header; "
                "set -p timing.use_header_stamps:=false (receive times for all) or run with "
                "use_sim_time and a /clock")
        self.stream.add_command(stamp, v, w, time.monotonic())
        self._release(t0)

    def _on_timer(self) -> None:
        if self.stream.pending():
            self._release(time.perf_counter())

    def _release(self, t0: float) -> None:
        """Process and publish the commands that are ready (``t0``: the callback's start)."""
        try:
            updates = self.stream.poll(time.monotonic())
        except TerragpError as err:
            self.fatal = err
            return
        for u in updates:
            self._publish(u)
            self.step_s.append(u.step_s)
            self.publish_s.append(time.perf_counter() - t0)
            if self.on_update is not None:
                self.on_update(u)

    def _publish(self, u: MotionUpdate) -> None:
        mc = self.mc
        self.pubs["terrain"].publish(mc.terrain_message(
            u.stamp_ns, dict(zip(u.classes, u.belief.tolist(), strict=True)),
            applied=u.applied, classified=u.classified, n_classifications=u.n_classifications,
            anchor=u.anchor, horizon_s=float(u.path_stamp_ns[-1] - u.stamp_ns) * 1e-9,
            step_ms=u.step_s * 1e3))
        self.pubs["path"].publish(mc.path_message(u.path_stamp_ns, u.path_mean, self.frame_id))
        self.pubs["pose"].publish(mc.pose_with_covariance_message(
            int(u.path_stamp_ns[-1]), u.path_mean[-1], u.path_cov[-1], self.frame_id))

    def summary(self) -> dict:
        c = self.stream.counters
        return {"n_updates": len(self.publish_s),
                "n_classifications": len(self.stream.predictor.classifications),
                "commands": c.commands, "imu_samples": c.imu,
                "imu_gaps": int(self.stream.predictor.n_gaps),
                "dropped_commands": c.dropped_commands,
                "dropped_imu": c.dropped_imu, "dropped_poses": c.dropped_poses,
                "timed_out": c.timed_out, "restarts": c.restarts,
                "step_ms": _quantiles_ms(self.step_s),
                "publish_ms": _quantiles_ms(self.publish_s)}
