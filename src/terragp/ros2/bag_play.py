"""``terragp bag play``: publish a bag's messages through rclpy with their timing.

For users without a ROS installation (``ros2 bag play`` needs one) and for the tests: every
message of a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 or MCAP), read by rosbags
(:func:`terragp.io.open_bag`), is converted to its rclpy class
(:func:`terragp.ros2._convert.from_bag_message`) and published on its topic when its recorded
time comes: message ``i`` at ``start + (t_i - t_0) / rate`` of the wall clock. Topics whose
message type has no rclpy wheel here (``tf2_msgs``, ``grid_map_msgs``) are skipped with a
warning naming them. QoS: reliable, keep all (it also serves best-effort subscribers);
``/tf_static`` and the bag's ``/terragp/meta`` are transient local.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from terragp.errors import InputError
from terragp.ros2._runtime import map_qos, message_class, node_context, require_rclpy, sensor_qos

__all__ = ["LATCHED_TOPICS", "play_bag"]

#: Topics published transient local (their one message reaches late subscribers).
LATCHED_TOPICS = ("/tf_static", "/terragp/meta")


def play_bag(bag: str | Path, rate: float = 1.0, loop: bool = False, *,
             topics: Sequence[str] | None = None, wait_for: Sequence[str] = (),
             wait_timeout_s: float = 10.0, ros_args: list[str] | None = None,
             node_name: str = "terragp_bag_play",
             should_stop: Callable[[], bool] | None = None) -> dict:
    """Publish a bag's messages with their recorded timing.

    Parameters
    ----------
    bag : str or Path
        ROS 1 ``.bag`` or ROS 2 bag folder.
    rate : float
        Playback speed (2 = twice as fast); > 0.
    loop : bool
        Start again at the end (until interrupted or ``should_stop``).
    topics : sequence of str, optional
        Only these topics (default all).
    wait_for : sequence of str
        Before the first message, wait until each of these topics has a subscriber (at most
        ``wait_timeout_s``; then :class:`InputError`), so that nothing is lost to discovery.
    ros_args : list of str, optional
        rclpy arguments (``--ros-args ...``).
    should_stop : callable, optional
        Polled between messages; True ends the playback.

    Returns
    -------
    dict
        ``bag``, ``published`` (messages per topic), ``skipped_topics`` (type: topics without
        an rclpy wheel), ``loops``, ``duration_s`` (wall).
    """
    from terragp.io import open_bag
    from terragp.ros2._convert import from_bag_message

    if not (rate > 0 and rate < float("inf")):
        raise InputError(f"rate={rate} must be a positive number")
    require_rclpy()
    import rclpy

    with node_context(ros_args) as ctx:
        node = rclpy.create_node(node_name, context=ctx)
        published: dict[str, int] = {}
        skipped: dict[str, str] = {}
        loops = 0
        t_wall0 = time.monotonic()
        try:
            with open_bag(bag) as reader:
                conns = [c for c in reader.connections if topics is None or c.topic in topics]
                pubs: dict[str, tuple[Any, Any]] = {}
                for c in conns:
                    cls = message_class(c.msgtype)
                    if cls is None:
                        skipped[c.topic] = c.msgtype
                        continue
                    if c.topic not in pubs:
                        qos = map_qos() if c.topic in LATCHED_TOPICS else sensor_qos(True)
                        pubs[c.topic] = (node.create_publisher(cls, c.topic, qos), cls)
                if skipped:
                    warnings.warn(
                        f"{bag}: not published (no rclpy message wheel for their type): "
                        + ", ".join(f"{t} ({m})" for t, m in sorted(skipped.items())),
                        UserWarning, stacklevel=2)
                _wait_for_subscribers(pubs, wait_for, wait_timeout_s)
                use = [c for c in conns if c.topic in pubs]
                while True:
                    t0 = None
                    start = time.monotonic()
                    for conn, t_ns, raw in reader.messages(connections=use):
                        if should_stop is not None and should_stop():
                            loop = False
                            break
                        t0 = t_ns if t0 is None else t0
                        delay = start + (t_ns - t0) / 1e9 / rate - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                        pub, cls = pubs[conn.topic]
                        pub.publish(from_bag_message(reader.deserialize(raw, conn.msgtype), cls))
                        published[conn.topic] = published.get(conn.topic, 0) + 1
                    loops += 1
                    if not loop:
                        break
        finally:
            node.destroy_node()
    return {"bag": str(bag), "published": published, "skipped_topics": skipped,
            "loops": loops, "duration_s": time.monotonic() - t_wall0}


def _wait_for_subscribers(pubs: dict[str, tuple[Any, Any]], wait_for: Sequence[str],
                          timeout_s: float) -> None:
    missing = [t for t in wait_for if t not in pubs]
    if missing:
        raise InputError(f"--wait-for {', '.join(missing)}: the bag publishes no such topic "
                         f"(it has {', '.join(sorted(pubs)) or 'none'})")
    deadline = time.monotonic() + float(timeout_s)
    while True:
        waiting = [t for t in wait_for if pubs[t][0].get_subscription_count() == 0]
        if not waiting:
            return
        if time.monotonic() > deadline:
            raise InputError(f"no subscriber on {', '.join(waiting)} after {timeout_s} s "
                             "(is the node running, on the same ROS_DOMAIN_ID?)")
        time.sleep(0.05)
