"""``terragp node ...``: terragp as live ROS 2 nodes (``pip install "terragp[ros2]"``).

A thin dispatcher: one ``_add_<name>`` / ``_<name>`` pair per node, each one call of
:mod:`terragp.ros2`. Arguments after ``--ros-args`` go to rclpy unchanged (``-p key:=value``
sets a ROS parameter, which overrides ``--config``).
"""

from __future__ import annotations

import argparse

from terragp.cli._args import add_output_arguments, emit, float_in
from terragp.cli.config import (
    DEMONSTRATION_FLAGS,
    DRIVE_FLAGS,
    add_bag_config_arguments,
    config_from_args,
)

__all__ = ["register", "add_ros_args"]


def add_ros_args(p: argparse.ArgumentParser) -> None:
    """``--ros-args ...``: the rest of the command line, for rclpy."""
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   metavar="ARG", help="everything after it goes to rclpy, e.g. --ros-args -p "
                   "topics.clouds:=/points -p map.resolution_m:=0.25")


def ros_args_of(args: argparse.Namespace) -> list[str] | None:
    """The rclpy arguments of the command line (``--ros-args`` and what follows)."""
    return None if args.ros_args is None else ["--ros-args", *args.ros_args]


def _add_run_arguments(p: argparse.ArgumentParser, flags: tuple[str, ...]) -> None:
    """What every node takes: ``--duration-s``, the config and its topic ``flags``,
    ``--json``, ``--ros-args``."""
    p.add_argument("--duration-s", type=float_in(0.0, 1e7, low_open=True), default=None,
                   help="stop after this many seconds (default: run until Ctrl-C)")
    add_bag_config_arguments(p, flags)
    add_output_arguments(p)
    add_ros_args(p)


def _add_traversability(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "traversability", help="the live traversability map, with --model and/or --learn",
        description="Subscribe to the clouds, odometry, IMU and joystick of the config and "
        "publish /terragp/traversability (nav_msgs/OccupancyGrid, reliable, transient local), "
        "/terragp/traversability_cloud (sensor_msgs/PointCloud2), /terragp/help_request "
        "(geometry_msgs/PoseStamped) and /terragp/status (std_msgs/String, JSON). Runs until "
        "Ctrl-C (or --duration-s), then prints a summary. See docs/ros2.md.")
    p.add_argument("--model", metavar="MODEL", default=None,
                   help="a traversability model file (terragp traversability train)")
    p.add_argument("--learn", action="store_true",
                   help="learn while driving: driven patches and presses become labels, the "
                   "model is updated in the background (without --model: the map stays unknown "
                   "until both classes have learn.min_labels_per_class labels)")
    p.add_argument("--save-model", metavar="PATH", default=None,
                   help="with --learn: write the learned model here on shutdown")
    p.add_argument("--force", action="store_true", help="overwrite --save-model")
    p.add_argument("--resolution-m", type=float_in(0.05, 100.0), default=0.5,
                   help="map cell size (map.resolution_m), 0.05 to 100 m")
    _add_run_arguments(p, DEMONSTRATION_FLAGS)
    p.set_defaults(func=_traversability)


def _traversability(args: argparse.Namespace) -> int:
    from terragp.ros2.traversability_node import NodeSettings, run_traversability_node

    settings = NodeSettings(resolution_m=args.resolution_m, learn=args.learn,
                            save_model=args.save_model, force=args.force)
    res = run_traversability_node(config_from_args(args), args.model, settings,
                                  ros_args=ros_args_of(args), duration_s=args.duration_s)
    emit(args, res, "node traversability stopped",
         [(k, res.get(k)) for k in ("n_clouds", "n_train", "n_labels", "help_requests",
                                    "coverage", "update_ms_median", "update_ms_p95",
                                    "map_latency_ms_p95", "saved_model")])
    return 0


def _add_motion(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "motion", help="Brunner et al.'s dynamic approach live: terrain belief and predicted path",
        description="Subscribe to the commands (geometry_msgs/Twist or TwistStamped, "
        "topics.cmd), the IMU (sensor_msgs/Imu, topics.imu) and the odometry "
        "(nav_msgs/Odometry, topics.odometry) and, at each command, publish the terrain belief "
        "(/terragp/terrain, std_msgs/String JSON), the predicted path over the horizon "
        "(/terragp/predicted_path, nav_msgs/Path) and the pose at the horizon with its "
        "covariance (/terragp/predicted_pose, geometry_msgs/PoseWithCovarianceStamped). ROS "
        "parameters override the options and the config: model, horizon_s, anchor, "
        "sync_timeout_s, command_period_s, initial_terrain, topics.cmd, topics.imu, "
        "topics.odometry ('' = absent), motion.command_type, timing.use_header_stamps, "
        "frames.odom, output.terrain, output.predicted_path, output.predicted_pose. Runs until "
        "Ctrl-C (or --duration-s), then prints a summary. See docs/ros2.md.")
    p.add_argument("--model", metavar="MODEL", default=None,
                   help="a motion model file (terragp motion train)")
    p.add_argument("--horizon-s", type=float_in(0.0, 600.0), default=3.0,
                   help="look-ahead of the predicted path, 0 to 600 s (0: the pose at the "
                   "command only; default 3.0)")
    p.add_argument("--anchor", choices=("open_loop", "pose"), default="open_loop",
                   help="start of the look-ahead: open_loop, the open-loop belief as "
                   "`motion predict` computes it (default open_loop), or pose, the odometry at "
                   "each command (for a planner)")
    p.add_argument("--initial-terrain", default=None, metavar="TERRAIN",
                   help="model applied before the first classification (default: the "
                   "mixture of all terrain models weighted by the classifier's prior)")
    _add_run_arguments(p, DRIVE_FLAGS)
    p.set_defaults(func=_motion)


def _motion(args: argparse.Namespace) -> int:
    from pathlib import Path

    from terragp.errors import InputError
    from terragp.motion.model_file import load_motion_model
    from terragp.ros2.motion_node import run_motion_node

    if args.model is not None and not Path(args.model).exists():
        raise InputError(f"--model {args.model}: no such file; train one with "
                         "`terragp motion train`")
    model = load_motion_model(args.model) if args.model else None  # before rclpy starts
    res = run_motion_node(model, config=config_from_args(args), horizon_s=args.horizon_s,
                          anchor=args.anchor, initial_terrain=args.initial_terrain,
                          ros_args=ros_args_of(args), duration_s=args.duration_s)
    emit(args, res, "node motion stopped",
         [(k, res.get(k)) for k in ("n_updates", "n_classifications", "imu_samples",
                                    "imu_gaps", "timed_out", "restarts")]
         + [(f"{k} median / p95", f"{res[k]['median']} / {res[k]['p95']}")
            for k in ("step_ms", "publish_ms")])
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``node`` (with its subcommands) to the CLI."""
    node = subparsers.add_parser(
        "node", help="run terragp as live ROS 2 nodes (extra [ros2])",
        description='Live ROS 2 nodes through rclpy (pip install "terragp[ros2]"; no ROS '
        "distribution needed).")
    sub = node.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
    _add_traversability(sub)
    _add_motion(sub)
    node.set_defaults(func=lambda args: (node.print_help(), 2)[1])
