"""Open ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 and MCAP) and walk their messages.

All three flavours go through ``rosbags.highlevel.AnyReader``; nothing of ROS needs to be
installed. A ROS 1 bag is a ``.bag`` file; a ROS 2 bag is a folder holding ``metadata.yaml``
(the ``.db3`` or ``.mcap`` file inside it is accepted too and resolved to its folder).

The readers of :mod:`~terragp.io.rosbag.demonstration`, :mod:`~terragp.io.rosbag.drive`,
:mod:`~terragp.io.rosbag.maps` and :mod:`~terragp.io.rosbag.inspect` share what is here:
resolving and opening a bag, finding a role's topic (or saying which topics exist), passing
each message to its topic's handler, stamping messages and checking that time runs forward,
and reading back the provenance terragp's writers leave on :data:`META_TOPIC`.

Every problem a user's bag can have is a :class:`~terragp.errors.LogReadError` whose message says
what is wrong and what to change (usually a key of :class:`~terragp.config.Config`); a damaged
bag's message ends in :data:`REINDEX_HINT`.

Times are integer nanoseconds. Messages are stamped by ``header.stamp`` (falling back to the
bag's receive time when it is zero, and always for ``geometry_msgs/Twist``, which has no header).
"""

from __future__ import annotations

import contextlib
import json
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config
from terragp.errors import LogReadError
from terragp.io.rosbag.messages import stamp_of
from terragp.io.rosbag.topics import META_TOPIC
from terragp.io.rosbag.typestore import require_rosbags

__all__ = [
    "open_bag",
    "resolve_bag_path",
    "flavour_of",
    "REINDEX_HINT",
    "rosbags_error",
    "Handler",
    "topic_list",
    "short_type",
    "topics_of_type",
    "topic_connections",
    "iterate_messages",
    "message_stamp",
    "header_stamp_ns",
    "check_monotonic",
    "strip_frame",
    "recorded_meta",
    "merge_meta",
]

#: A message handler: called with each deserialized message and its receive time (ns).
Handler = Callable[[Any, int], None]

REINDEX_HINT = (
    "the bag may be truncated or corrupt (a recording that was killed?): try `rosbag reindex` "
    "(ROS 1) or `ros2 bag reindex` (ROS 2) on a copy, or record it again"
)


_MAX_CAUSE_CHARS = 240


def _one_line(err: BaseException) -> str:
    """What an error says, on one line and at most :data:`_MAX_CAUSE_CHARS` characters
    (rosbags' parse errors quote whole message definitions over dozens of lines)."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= _MAX_CAUSE_CHARS else text[:_MAX_CAUSE_CHARS - 3] + "..."


def rosbags_error(bag: Path, doing: str, err: BaseException) -> LogReadError:
    """A one-line :class:`LogReadError` for an error rosbags (or sqlite3, mcap) raised while
    ``doing`` (``"cannot open bag"``, ...): which file, what rosbags said, what to do."""
    said = _one_line(err)
    low = said.lower()
    if "metadata" in low or "yaml" in low:
        hint = (f"the bag's metadata.yaml is damaged: restore it, or rebuild it with "
                f"`ros2 bag reindex {bag}` on a copy")
    elif "could not parse" in low or "msgdef" in low or "message definition" in low:
        hint = ("a message definition stored in the bag is damaged, so its messages cannot be "
                "decoded: record the bag again or re-export it from an intact copy")
    else:
        hint = REINDEX_HINT
    return LogReadError(f"{doing} {bag}: rosbags says: {said}; {hint}")


# ----------------------------------------------------------------------------- opening

def resolve_bag_path(bag: str | Path) -> Path:
    """The bag's path: a ``.bag`` file or a ROS 2 bag folder (a ``.db3``/``.mcap`` file inside
    its folder resolves to the folder); :class:`LogReadError` otherwise."""
    p = Path(bag)
    if not p.exists():
        raise LogReadError(f"bag {p} not found (a ROS 1 .bag file or a ROS 2 bag folder)")
    _check_kind(p)
    if p.is_file() and p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").exists():
        _check_kind(p.parent)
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


def _check_kind(p: Path) -> None:
    """Refuse anything but a regular file or a folder (a FIFO would block the reader forever),
    and, in a ROS 2 bag folder, a metadata.yaml or storage file that is not a regular file."""
    if not (p.is_file() or p.is_dir()):
        raise LogReadError(
            f"{p} is neither a regular file nor a folder (a FIFO, socket or device?), so not a "
            f"bag; copy the recording to a file (ROS 1 .bag) or a ROS 2 bag folder and pass that")
    if p.is_dir():
        inner = [p / "metadata.yaml", *(q for q in p.iterdir() if q.suffix in (".db3", ".mcap"))]
        odd = [q for q in inner if q.exists() and not q.is_file()]
        if odd:
            raise LogReadError(
                f"{odd[0]} in bag folder {p} is not a regular file (a FIFO, socket, device or "
                f"folder?); a ROS 2 bag holds metadata.yaml and its .db3 or .mcap files")


def flavour_of(path: Path) -> str:
    """``"ros1"``, or a ROS 2 bag's storage identifier (``"mcap"``, ``"sqlite3"``); a label for
    reports, so ``"ros2"`` when ``metadata.yaml`` cannot be read."""
    if path.suffix == ".bag" and path.is_file():
        return "ros1"
    try:
        import yaml

        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
        return str(meta["rosbag2_bagfile_information"]["storage_identifier"])
    except Exception:  # only a label for reports: never fail on it
        return "ros2"


@contextlib.contextmanager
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

    path = resolve_bag_path(bag)
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" and path.is_file() else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except LogReadError:
        raise
    except Exception as err:  # rosbags raises many error types on a damaged file
        raise rosbags_error(path, "cannot open bag", err) from err
    try:
        yield reader
    finally:
        # closing a damaged bag must not mask the first error
        with contextlib.suppress(Exception):
            reader.close()


def topic_list(reader: Any) -> str:
    """``"topic (pkg/Type), ..."`` of every topic in the bag, for error messages."""
    seen: dict[str, str] = {}
    for c in reader.connections:
        seen.setdefault(c.topic, c.msgtype)
    if not seen:
        return "none (the bag is empty)"
    return ", ".join(f"{t} ({short_type(m)})" for t, m in sorted(seen.items()))


def short_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Imu`` -> ``sensor_msgs/Imu``, as users write message types."""
    return msgtype.replace("/msg/", "/")


def topics_of_type(reader: Any, accepted: tuple[str, ...]) -> list[str]:
    """The bag's topics carrying one of the ``accepted`` types, sorted."""
    return sorted({c.topic for c in reader.connections if c.msgtype in accepted})


def topic_connections(reader: Any, bag: Path, topic: str, accepted: tuple[str, ...], role: str,
                      key: str, absent: str = "") -> list[Any]:
    """The connections of ``topic``, which must exist and carry one of the ``accepted`` types.

    ``role`` ("odometry", ...) and ``key`` (``topics.odometry``) name what the topic is for and
    the config key to change; the error lists the bag's topics of an accepted type, or says
    that it has none, then ``absent`` (what to do without such a topic, e.g. set the key to
    null).
    """
    types = " or ".join(map(short_type, accepted))
    fitting = topics_of_type(reader, accepted)
    if fitting:
        where = (f"set {key} in your config (`terragp config dump`) to one of the {types} "
                 f"topics in this bag: {', '.join(fitting)}")
    else:
        where = f"this bag has no topic of type {types}"
    tail = f" {absent}" if absent else ""
    if not fitting and absent:
        tail = f": {absent.removeprefix('or ')}"
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise LogReadError(f"{bag}: no topic {topic!r} for the {role}; {where}{tail}")
    wrong = sorted({c.msgtype for c in conns if c.msgtype not in accepted})
    if wrong:
        raise LogReadError(
            f"{bag}: topic {topic!r} carries {', '.join(map(short_type, wrong))}, but the {role} "
            f"must be {types}; {where}{tail}"
        )
    return conns


def iterate_messages(reader: Any, bag: Path, handlers: dict[str, Handler],
                     conns: list[Any]) -> dict[str, int]:
    """Deserialize every message of ``conns`` in bag order and pass it to its topic's handler.

    Returns the number of messages per topic.
    """
    counts: dict[str, int] = defaultdict(int)
    try:
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            handlers[conn.topic](msg, int(t_ns))
            counts[conn.topic] += 1
    except LogReadError as err:
        if str(bag) in str(err):
            raise
        raise LogReadError(f"{bag}: {err}") from err
    except Exception as err:  # rosbags, sqlite3 and mcap errors on damaged data
        raise rosbags_error(bag, "cannot read the messages of bag", err) from err
    return counts


def message_stamp(header: Any, t_ns: int, cfg: Config) -> int:
    """``header.stamp`` in ns, or the receive time ``t_ns`` when the stamp is zero, there is no
    header, or ``timing.use_header_stamps`` is false."""
    return header_stamp_ns(header, t_ns, cfg.timing.use_header_stamps)


def header_stamp_ns(header: Any, t_ns: int, use_header_stamps: bool = True) -> int:
    """:func:`message_stamp` with ``timing.use_header_stamps`` given as a flag (the live nodes
    read it from a ROS parameter)."""
    if use_header_stamps and header is not None:
        s = stamp_of(header.stamp)
        if s > 0:
            return s
    return int(t_ns)


def check_monotonic(stamps: np.ndarray, bag: Path, topic: str) -> None:
    """:class:`LogReadError` if time goes backwards in ``stamps`` (repeated stamps are fine)."""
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


def strip_frame(frame: str) -> str:
    """A frame id without the leading ``/`` of ROS 1 (``/odom`` -> ``odom``)."""
    return frame.lstrip("/")


# ---------------------------------------------------------------------- recorded provenance

def recorded_meta(reader: Any, bag: Path) -> dict[str, Any]:
    """The JSON provenance terragp's writers leave on :data:`META_TOPIC`, or ``{}``."""
    conns = [c for c in reader.connections
             if c.topic == META_TOPIC and c.msgtype == "std_msgs/msg/String"]
    if not conns:
        return {}
    found: dict[str, Any] = {}
    iterate_messages(reader, bag,
                     {META_TOPIC: lambda msg, t: found.setdefault("text", msg.data)}, conns)
    try:
        data = json.loads(found.get("text", "{}"))
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def merge_meta(recorded: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
    """The recorder's ``meta`` (e.g. a simulator's settings), then what this reader found."""
    meta = dict(recorded.get("meta") or {})
    if "source" in meta:
        meta["recorded_source"] = meta.pop("source")
    meta.update(info)
    return meta

