"""``terragp node motion``: the command line of :func:`terragp.ros2.motion_node.run_motion_node`.

:func:`add_motion_parser` adds ``motion`` to the ``terragp node`` command group. Building the
parser imports nothing heavy (every ``terragp`` command builds it): the node's module, the
model and rclpy are imported when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_motion_parser"]

# the defaults of terragp.ros2.motion_node, repeated so that building the parser stays light
# (tests/ros2/test_motion_node.py checks that they agree)
_HORIZON_S = 3.0
_ANCHORS = ("open_loop", "pose")
_OUTPUTS = ("/terragp/terrain", "/terragp/predicted_path", "/terragp/predicted_pose")


def add_motion_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``motion`` to a ``terragp node`` command group (``func`` is set)."""
    terrain, path, pose = _OUTPUTS
    p = subparsers.add_parser(
        "motion", help="seed 001's Algorithm 1 live: terrain belief and predicted path",
        description="Subscribe to the commands (geometry_msgs/Twist or TwistStamped, "
        "topics.cmd), the IMU (sensor_msgs/Imu, topics.imu) and the odometry "
        "(nav_msgs/Odometry, topics.odometry); at each command publish the terrain belief "
        f"({terrain}, std_msgs/String JSON), the predicted path ({path}, nav_msgs/Path) and "
        f"the pose at the horizon ({pose}, PoseWithCovarianceStamped). ROS parameters "
        "(--ros-args -p name:=value) override the options: model, horizon_s, anchor, "
        "sync_timeout_s, command_period_s, initial_terrain, topics.cmd, topics.imu, "
        "topics.odometry ('' = absent), motion.command_type, timing.use_header_stamps, "
        "frames.odom, output.terrain, output.predicted_path, output.predicted_pose. At the end "
        "(Ctrl-C or --duration) it prints a JSON summary on stderr. Needs "
        "pip install \"terragp[ros2]\".")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="a model file of `terragp motion train`")
    p.add_argument("--config", default=None, metavar="FILE", help="a terragp YAML config")
    p.add_argument("--horizon", type=float, default=_HORIZON_S, metavar="S",
                   help=f"look-ahead in seconds (default {_HORIZON_S:g})")
    p.add_argument("--anchor", choices=_ANCHORS, default=_ANCHORS[0],
                   help="start of the look-ahead: the open-loop belief, as `motion predict` "
                   "(default), or the measured pose at each command")
    p.add_argument("--initial-terrain", default=None, metavar="TERRAIN",
                   help="model applied before the first classification (default: the "
                   "mixture of all terrain models weighted by the classifier's prior)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[],
                   help="ROS arguments (-p name:=value, remappings), last on the line")
    p.set_defaults(func=_run)
    return p


def _run(args: argparse.Namespace) -> int:
    from terragp.config import load_config
    from terragp.errors import InputError
    from terragp.motion.model_file import load_motion_model
    from terragp.ros2.motion_node import run_motion_node

    cfg = load_config(args.config) if args.config else None
    if args.model is not None and not Path(args.model).exists():
        raise InputError(f"--model {args.model}: no such file; train one with "
                         "`terragp motion train`")
    mm = load_motion_model(args.model) if args.model else None  # checked before rclpy starts
    result = run_motion_node(mm, config=cfg, horizon_s=args.horizon, anchor=args.anchor,
                             initial_terrain=args.initial_terrain, ros_args=args.ros_args,
                             duration_s=args.duration)
    print(json.dumps(result, allow_nan=False), file=sys.stderr)
    return 0
