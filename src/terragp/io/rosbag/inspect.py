"""What is in a bag, and what terragp would use it for (``terragp bag inspect BAG``).

:func:`inspect_bag` lists a bag's topics (type, count, rate) and time span, and for each role
terragp reads (clouds, odometry, joystick, IMU, commands, ground truth, tf) the topic it would
use with a given config, or what to set in the config instead; then where the poses come from
(odometry, or the tf chain ``frames.odom`` -> ``frames.base``), the clouds' frame and where the
cloud-to-base extrinsic comes from (the tf tree, static or dynamic, the config, or terragp's
default mast camera), as :func:`~terragp.io.read_demonstration_log` would decide.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from terragp.config import CameraConfig, Config
from terragp.io.rosbag.reader import (
    flavour_of,
    open_bag,
    resolve_bag_path,
    rosbags_error,
    short_type,
    strip_frame,
)
from terragp.io.rosbag.tf import TfBuffer
from terragp.io.rosbag.topics import (
    CLOUD_TYPES,
    COMMAND_TYPES,
    IMU_TYPES,
    JOY_TYPES,
    ODOMETRY_TYPES,
    TF_TYPES,
)

__all__ = ["inspect_bag", "BagReport", "TopicSummary", "RoleReport"]


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: ``rate_hz`` is ``(count - 1) / (last - first)`` over the topic's own
    receive times, the same in both modes (``None`` with fewer than 2 messages, or in quick
    mode where the bag's index does not hold per-topic times: ROS 2 bags)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float | None


@dataclass(frozen=True)
class RoleReport:
    """What terragp would use for one role (``clouds``, ``odometry``, ...).

    ``topic`` is the topic it would read (``None`` if none fits; for a missing role or one of
    the wrong type, the one candidate of the right type, if there is exactly one, as a
    suggestion); ``status`` one of ``"ok"``,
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
    #: where the poses come from (``odometry /odom``, ``tf odom -> base_link``, or ``none: ...``)
    pose_source: str = ""
    #: the clouds' header frame (``None`` without clouds)
    cloud_frame: str | None = None
    #: where the cloud-to-base extrinsic comes from (tf, config, default)
    extrinsic_source: str = ""
    #: the tf tree's edges (``a->b (static)``, ``c->d (n samples)``)
    tf_edges: str = ""

    @property
    def duration_s(self) -> float:
        """Seconds from the first to the last message (0 for an empty bag)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def role(self, name: str) -> RoleReport:
        """The :class:`RoleReport` of role ``name``; ``KeyError`` if there is none."""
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
        w_type = max([len("type")] + [len(short_type(t.msgtype)) for t in self.topics])
        lines.append("")
        lines.append(f"{'topic':<{w_topic}}  {'type':<{w_type}}  {'count':>7}  {'rate_hz':>8}")
        for t in self.topics:
            rate = f"{t.rate_hz:8.2f}" if t.rate_hz is not None else f"{'-':>8}"
            lines.append(
                f"{t.topic:<{w_topic}}  {short_type(t.msgtype):<{w_type}}  {t.count:>7}  {rate}")
        lines.append("")
        lines.append("terragp would use:")
        for r in self.roles:
            # only a topic terragp reads goes in the column; a missing role's suggestions
            # follow its status, so "[missing]" never sits next to a topic it does not read
            used = r.topic if r.status in ("ok", "empty") and r.topic else "-"
            status = f"[{r.status}]"
            if r.status in ("missing", "wrong type") and r.candidates:
                status += f" (candidates: {', '.join(r.candidates)}):"
            lines.append(f"  {r.role:<13} {used:<{w_topic}}  {status} {r.note}".rstrip())
        lines.append("")
        lines.append(f"poses:         {self.pose_source}")
        lines.append(f"cloud frame:   {self.cloud_frame or '-'}")
        lines.append(f"extrinsic:     {self.extrinsic_source}")
        lines.append(f"tf tree:       {self.tf_edges or 'none'}")
        if self.flavour != "ros1" and any(t.count >= 2 and t.rate_hz is None
                                          for t in self.topics):
            lines.append("(rates: a ROS 2 bag's index holds no per-topic times; run without "
                         "--quick for them)")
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
    ("tf", "topics.tf", TF_TYPES, "dynamic transforms (poses without odometry, extrinsic)"),
    ("tf_static", "topics.tf_static", TF_TYPES, "static transforms (extrinsic)"),
)
#: What terragp cannot do (or does instead) without a role's topic (``null`` in the config).
_WITHOUT = {
    "clouds": "without it: no traversability (train --bag, map --bag)",
    "odometry": "without it: traversability poses from the tf tree (frames.odom -> "
    "frames.base); no motion training",
    "joy": "without it: training labels untraversable terrain weakly (GESTALT heuristic)",
    "imu": "without it: clouds levelled by the poses' roll and pitch; no motion models",
    "cmd": "without it: no motion (train --bag, predict --bag)",
    "ground_truth": "without it: no evaluation against true poses",
    "tf": "without it: poses need odometry; extrinsic from tf_static or the config",
    "tf_static": "without it: extrinsic from /tf or the config",
}
#: Roles that are optional: absent, they are "not used", never "missing".
_OPTIONAL = ("ground_truth", "tf", "tf_static")


def inspect_bag(bag: str | Path, config: Config | None = None, quick: bool = False) -> BagReport:
    """Summarise a bag: topics, types, counts, rates, time span, and terragp's use of each.

    Rates are ``(count - 1) / (last - first)`` over each topic's receive times. The full mode
    reads every message's time (one pass over the bag, nothing decoded but tf and the first
    cloud). ``quick`` reads the bag's index only (instant on large bags): a ROS 1 index holds
    every message's time, so counts and rates are those of the full mode; a ROS 2 bag's index
    holds counts only, so rates and per-topic stamps are unknown (``None``), never a different
    figure. For each role (clouds, odometry, joy, imu, cmd, ground_truth, tf, tf_static) the
    report gives the topic terragp would read with ``config`` (default
    :class:`~terragp.config.Config`) and, when that topic is absent or of the wrong type, the
    topics of a fitting type to put in the config instead (the odometry topic is never proposed
    as ground truth). ``pose_source``, ``cloud_frame`` and ``extrinsic_source`` say what
    :func:`~terragp.io.read_demonstration_log` would use (tf and the first cloud are read in
    both modes).

    Raises
    ------
    LogReadError
        Missing, corrupt or truncated bag.
    """
    cfg = config or Config()
    path = resolve_bag_path(bag)
    first: dict[tuple[str, str], int] = {}
    last: dict[tuple[str, str], int] = {}
    counts: dict[tuple[str, str], int] = defaultdict(int)
    bag_span: tuple[int, int] | None = None
    tf = TfBuffer(cfg)
    cloud_frame: str | None = None
    with open_bag(path) as reader:
        keys = {(c.topic, c.msgtype) for c in reader.connections}
        if quick:
            for c in reader.connections:
                k = (c.topic, c.msgtype)
                counts[k] += int(c.msgcount)
                times = [int(e.time) for e in (getattr(c.owner, "indexes", None) or {}).get(
                    c.id, [])] if path.suffix == ".bag" else []
                if times:
                    first[k] = min(first.get(k, min(times)), min(times))
                    last[k] = max(last.get(k, max(times)), max(times))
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
                raise rosbags_error(path, "cannot read the messages of bag", err) from err
        cloud_frame = _read_tf_and_cloud_frame(reader, path, cfg, tf)
    topics = []
    for k in sorted(keys):
        n = counts.get(k, 0)
        f, l_ = first.get(k), last.get(k)
        rate = None
        if n >= 2 and f is not None and l_ is not None and l_ > f:
            rate = (n - 1) / ((l_ - f) / 1e9)
        topics.append(TopicSummary(topic=k[0], msgtype=k[1], count=n, first_ns=f, last_ns=l_,
                                   rate_hz=rate))
    start: int | None
    end: int | None
    if bag_span is not None:
        start, end = bag_span
    else:
        start = min(first.values()) if first else None
        end = max(last.values()) if last else None
    roles = _roles(topics, cfg)
    pose_source = _pose_source(roles, tf, cfg)
    return BagReport(path=str(path), flavour=flavour_of(path), start_ns=start, end_ns=end,
                     message_count=sum(counts.values()), topics=topics, roles=roles,
                     pose_source=pose_source, cloud_frame=cloud_frame,
                     extrinsic_source=_extrinsic_source(cloud_frame, tf, cfg),
                     tf_edges=tf.describe_edges() if len(tf) else "")


def _read_tf_and_cloud_frame(reader: Any, path: Path, cfg: Config, tf: TfBuffer) -> str | None:
    """Fill ``tf`` from the bag's tf topics and return the first cloud's header frame."""
    tp = cfg.topics
    frame: str | None = None
    try:
        tf_conns = [c for c in reader.connections if c.msgtype in TF_TYPES
                    and c.topic in (tp.tf, tp.tf_static)]
        # rosbags reads every connection for an empty list: guard both
        for conn, t_ns, raw in reader.messages(connections=tf_conns) if tf_conns else ():
            msg = reader.deserialize(raw, conn.msgtype)
            (tf.static if conn.topic == tp.tf_static else tf.dynamic)(msg, int(t_ns))
        cloud = [c for c in reader.connections if c.topic == tp.clouds
                 and c.msgtype in CLOUD_TYPES]
        for conn, _t, raw in reader.messages(connections=cloud) if cloud else ():
            frame = strip_frame(reader.deserialize(raw, conn.msgtype).header.frame_id)
            break
    except Exception as err:  # damaged data
        raise rosbags_error(path, "cannot read the messages of bag", err) from err
    return frame


def _roles(topics: list[TopicSummary], cfg: Config) -> list[RoleReport]:
    roles: list[RoleReport] = []
    odom_topics = {cfg.topics.odometry}
    for role, key, accepted, purpose in _ROLES:
        configured = getattr(cfg.topics, role)
        candidates = tuple(t.topic for t in topics if t.msgtype in accepted)
        if role == "ground_truth":  # the robot's own odometry is no ground truth
            odom_topics |= {r.topic for r in roles if r.role == "odometry"}
            candidates = tuple(c for c in candidates if c not in odom_topics)
        if role in ("tf", "tf_static"):  # /tf is no static tree, nor /tf_static a dynamic one
            other = cfg.topics.tf_static if role == "tf" else cfg.topics.tf
            candidates = tuple(c for c in candidates if c != other)
        if configured is None:
            roles.append(RoleReport(role, key, None, None, "disabled", accepted, candidates,
                                    f"{key} is null; {_WITHOUT[role]}"))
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
        if role in _OPTIONAL and not on_topic and not candidates:
            roles.append(RoleReport(role, key, configured, None, "not used", accepted, candidates,
                                    f"{purpose}; optional, absent"))
            continue
        status = "wrong type" if on_topic else "missing"
        types = " or ".join(map(short_type, accepted))
        if candidates:  # format() lists all the candidates
            note = f"set {key}: {candidates[0]}"
        else:
            note = f"this bag has no topic of type {types}; set {key}: null ({_WITHOUT[role]})"
        if on_topic:
            note = f"{configured} is {short_type(on_topic[0].msgtype)}; " + note
        else:
            note = f"{configured} not in bag; " + note
        suggested = candidates[0] if len(candidates) == 1 else None
        roles.append(RoleReport(role, key, configured, suggested, status, accepted, candidates,
                                note))
    return roles


def _pose_source(roles: list[RoleReport], tf: TfBuffer, cfg: Config) -> str:
    """Where :func:`~terragp.io.read_demonstration_log` would take the poses from."""
    odom = next(r for r in roles if r.role == "odometry")
    if odom.status == "ok":
        return f"odometry {odom.topic}"
    f_odom, f_base = cfg.frames.odom, cfg.frames.base
    chain = tf.chain(f_odom, f_base)
    if chain is not None:
        via = f"tf {chain.describe()} ({'static' if chain.is_static else 'dynamic'})"
        return via if cfg.topics.odometry is None else (
            f"none: {odom.configured} is {odom.status}; set topics.odometry: null to use {via}")
    if cfg.topics.odometry is None:
        return (f"none: topics.odometry is null and the tf tree has no chain {f_odom} -> "
                f"{f_base}; set frames.odom and frames.base to frames of the tree")
    return f"none: {odom.note}"


def _extrinsic_source(cloud_frame: str | None, tf: TfBuffer, cfg: Config) -> str:
    """Where the cloud-to-base extrinsic would come from."""
    if cloud_frame is None:
        return "- (no clouds)"
    base, src = cfg.base_frame, cfg.camera.source
    if cloud_frame == base:
        return f"identity (clouds already in {base})"
    chain = tf.chain(base, cloud_frame, static_only=src == "tf_static") if src != "config" \
        else None
    if chain is not None:
        kind = "static" if chain.is_static else "dynamic"
        topic = cfg.topics.tf_static if chain.is_static else cfg.topics.tf
        return f"tf {topic}: {chain.describe()} ({kind})"
    if src in ("tf_static", "tf_tree"):
        return (f"none: camera.source is {src} but the tf tree has no chain {base} -> "
                f"{cloud_frame}")
    default = cfg.camera == CameraConfig(base_frame=cfg.camera.base_frame, source=src)
    return ("config: terragp's default mast camera (0.3 m ahead, 1.45 m up, 24 deg down); no "
            f"tf chain {base} -> {cloud_frame}: set camera.* for your robot") if default else \
        f"config (camera.*; no tf chain {base} -> {cloud_frame})"
