"""The live node's tf pose source, fed without the middleware.

``terragp node traversability`` with ``topics.odometry: null`` takes its poses from ``/tf`` and
``/tf_static``, but the ``tf2_msgs`` message package has no wheel on PyPI, so no test here can
subscribe to a ``TFMessage`` over DDS. What the node does with the messages once they arrive is
:class:`terragp.ros2.traversability_node.LiveDemonstration`, which needs no rclpy: this test
gives it a tf-only bag's messages (deserialised by rosbags, the same attribute layout as
rclpy's messages) in record order, through the callbacks the node subscribes, and checks that
it places every cloud where the offline reader of the same bag places it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from terragp.config import Config, FramesConfig
from terragp.io import read_demonstration_log
from terragp.ros2.traversability_node import LiveDemonstration
from terragp.terrain.patches import placed_clouds

_spec = importlib.util.spec_from_file_location(
    "_terragp_test_rosbag_tf", Path(__file__).parents[1] / "io" / "test_rosbag_tf.py")
tfbags = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tfbags)


def test_live_tf_source_places_clouds_as_the_offline_reader(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tfbags.write_tf_bag(tmp_path / "tf", "mcap", lidar_yaw_rate=1.0)
    cfg = Config(topics=tfbags.NO_ODOM.topics, frames=FramesConfig(odom="odom",
                                                                   base="base_link"))
    assert cfg.topics.odometry is None and cfg.topics.tf == "/tf"
    offline = read_demonstration_log(bag, cfg)
    expected, _ = placed_clouds(offline)

    live = LiveDemonstration(cfg)
    callbacks = {"/points": live.on_cloud,
                 "/tf": live.handler(live.tf.dynamic, "/tf"),
                 "/tf_static": live.handler(live.tf.static, "/tf_static")}
    n_tf = 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            callbacks[conn.topic](reader.deserialize(raw, conn.msgtype))
            n_tf += conn.topic == "/tf"
    assert n_tf == 31 and live.counts["/tf"] == n_tf
    ready = live.ready(flush=True)
    assert not live.dropped
    assert [s for s, _, _ in ready] == [c.stamp_ns for c in offline.clouds]
    assert len(ready) == 10
    for (_, pts, _), ref in zip(ready, expected, strict=True):
        np.testing.assert_allclose(pts, ref, atol=1e-9)
