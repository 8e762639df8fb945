"""A subscriber to the node's topics and a node run in a subprocess, for the ROS 2 tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"


class Listener:
    """Subscribes (in its own rclpy context) to the node's outputs and keeps every message."""

    def __init__(self) -> None:
        import rclpy

        from terragp.ros2._runtime import (
            map_qos,
            message_class,
            node_context,
            reliable_qos,
            spin_in_thread,
        )
        from terragp.ros2.traversability_node import (
            HELP_TOPIC,
            MAP_CLOUD_TOPIC,
            MAP_TOPIC,
            STATUS_TOPIC,
        )

        self._cm = node_context()
        ctx = self._cm.__enter__()
        self.node = rclpy.create_node("terragp_test_listener", context=ctx)
        self.lock = threading.Lock()
        self.maps: list = []
        self.clouds: list = []
        self.help: list = []
        self.status: list[dict] = []
        sub = self.node.create_subscription
        sub(message_class("nav_msgs/msg/OccupancyGrid"), MAP_TOPIC, self._keep(self.maps),
            map_qos())
        sub(message_class("sensor_msgs/msg/PointCloud2"), MAP_CLOUD_TOPIC,
            self._keep(self.clouds), reliable_qos(2))
        sub(message_class("geometry_msgs/msg/PoseStamped"), HELP_TOPIC, self._keep(self.help),
            reliable_qos(100))
        sub(message_class("std_msgs/msg/String"), STATUS_TOPIC,
            lambda m: self._add(self.status, json.loads(m.data)), reliable_qos(100))
        self.ex, self.thread = spin_in_thread(self.node, ctx, threads=1)

    def _add(self, where: list, item) -> None:
        with self.lock:
            where.append(item)
            if where is self.clouds and len(where) > 2:
                del where[0]

    def _keep(self, where: list):
        return lambda m: self._add(where, m)

    def wait(self, cond, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self.lock:
                if cond(self):
                    return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self._cm.__exit__(None, None, None)


def start_node(args: list[str], ros_params: dict[str, str]) -> subprocess.Popen:
    """``terragp node traversability ARGS --json --ros-args -p k:=v ...`` in a subprocess."""
    env = dict(os.environ, PYTHONPATH=str(SRC), TERRAGP_NO_PROGRESS="1")
    cmd = [sys.executable, "-m", "terragp.cli", "node", "traversability", *args, "--json",
           "--ros-args", *[a for k, v in ros_params.items() for a in ("-p", f"{k}:={v}")]]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)


def stop_node(proc: subprocess.Popen, timeout_s: float = 60.0) -> dict:
    """SIGINT, then the node's final JSON summary."""
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, f"node exited {proc.returncode}: {err[-3000:]}"
    return json.loads(out)
