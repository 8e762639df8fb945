"""``terragp bag inspect BAG``: what is in a bag and what terragp would use it for."""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from terragp.cli._args import emit, float_in, to_json
from terragp.cli.config import add_bag_config_arguments, config_from_args
from terragp.cli.node import add_ros_args, ros_args_of

__all__ = ["register", "cmd_inspect", "cmd_play"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bag`` (with ``inspect``) to the CLI."""
    bag = subparsers.add_parser("bag", help="look into ROS bags (ROS 1, ROS 2 sqlite3 and MCAP)",
                                description="Look into ROS bags without ROS installed.")
    sub = bag.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
    insp = sub.add_parser(
        "inspect", help="topics, types, counts, rates, time span, and terragp's use of each",
        description="List a bag's topics (type, message count, rate) and time span, and say which "
        "topic terragp would read for clouds, odometry, joystick, IMU, commands and tf with the "
        "given config (defaults: `terragp config dump`; a topic flag's value 'null' means "
        "absent), where the poses come from (odometry or the tf chain frames.odom -> "
        "frames.base) and where the cloud-to-base extrinsic comes from (tf, config or default).")
    insp.add_argument("bag", metavar="BAG", help="a ROS 1 .bag file or a ROS 2 bag folder")
    add_bag_config_arguments(insp)
    insp.add_argument("--json", action="store_true",
                      help="print the report as JSON (NaN and inf as null)")
    insp.add_argument("--quick", action="store_true",
                      help="read the bag's index only (fast on large bags): ROS 1 bags give the "
                      "same counts and rates, ROS 2 bags counts only (no rates)")
    insp.set_defaults(func=cmd_inspect)
    play = sub.add_parser(
        "play", help="publish a bag's messages through rclpy with their timing (extra [ros2])",
        description="Publish every message of a bag on its topic through rclpy, at its recorded "
        "time (scaled by --rate), without a ROS installation (pip install \"terragp[ros2]\"). "
        "Topics whose type has no rclpy wheel (tf2_msgs, grid_map_msgs) are skipped with a "
        "warning. QoS: reliable, keep all; /tf_static and /terragp/meta transient local.")
    play.add_argument("bag", metavar="BAG", help="a ROS 1 .bag file or a ROS 2 bag folder")
    play.add_argument("--rate", type=float_in(0.0, 1000.0, low_open=True), default=1.0,
                      help="playback speed, above 0 and at most 1000 (2 = twice as fast)")
    play.add_argument("--loop", action="store_true", help="start again at the end")
    play.add_argument("--topic", action="append", dest="topics", metavar="TOPIC",
                      help="publish only this topic (repeat)")
    play.add_argument("--wait-for", action="append", default=[], metavar="TOPIC",
                      help="before playing, wait until TOPIC has a subscriber (repeat)")
    play.add_argument("--wait-timeout-s", type=float_in(0.0, 3600.0), default=10.0,
                      help="how long --wait-for waits, 0 to 3600 s")
    play.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_ros_args(play)
    play.set_defaults(func=cmd_play)
    bag.set_defaults(func=lambda args: (bag.print_help(), 2)[1])


def cmd_inspect(args: argparse.Namespace) -> int:
    """Print :func:`terragp.io.inspect_bag`'s report; 0 on success."""
    from terragp.io import inspect_bag

    report = inspect_bag(args.bag, config_from_args(args), quick=args.quick)
    if args.json:
        print(to_json(asdict(report)))
    else:
        print(report.format())
    sys.stdout.flush()
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """:func:`terragp.ros2.bag_play.play_bag`; 0 when the bag was played."""
    from terragp.ros2.bag_play import play_bag

    res = play_bag(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                   wait_for=args.wait_for, wait_timeout_s=args.wait_timeout_s,
                   ros_args=ros_args_of(args))
    emit(args, res, f"played {args.bag}")
    return 0
