"""``terragp bag inspect BAG``: what is in a bag and what terragp would use it for."""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from terragp.cli._args import to_json
from terragp.cli.config import add_bag_config_arguments, config_from_args

__all__ = ["register", "cmd_inspect"]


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
