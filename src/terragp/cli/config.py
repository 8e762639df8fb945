"""``terragp config dump``: print the default (or a merged) bag-processing configuration."""

from __future__ import annotations

import argparse

from terragp.cli._args import float_in, int_in

__all__ = ["register", "cmd_dump", "add_bag_config_arguments", "config_from_args", "NULL_TOPIC",
           "config_keys_given", "DEMONSTRATION_FLAGS", "DRIVE_FLAGS"]

_BUTTON = (0, 255)
_TOLERANCE_S = (0.0, 10.0)

#: A topic flag's value that means "absent" (``null`` in the config file).
NULL_TOPIC = "null"

# flag -> (dotted config key, type, help); shared by every command that reads a bag
_BAG_FLAGS = (
    ("--clouds-topic", "topics.clouds", str, "sensor_msgs/PointCloud2 topic"),
    ("--odom-topic", "topics.odometry", str,
     "nav_msgs/Odometry topic ('null': poses from the tf tree)"),
    ("--imu-topic", "topics.imu", str, "sensor_msgs/Imu topic"),
    ("--joy-topic", "topics.joy", str,
     "sensor_msgs/Joy topic ('null': no joystick, weak untraversable labels)"),
    ("--cmd-topic", "topics.cmd", str, "geometry_msgs/Twist or TwistStamped topic"),
    ("--joy-button", "joy.button", int_in(*_BUTTON),
     f"index of the 'untraversable' joystick button, {_BUTTON[0]} to {_BUTTON[1]}"),
    ("--odom-tolerance-s", "timing.odometry_tolerance_s", float_in(*_TOLERANCE_S, low_open=True),
     "largest time between a cloud and the nearest odometry sample, above 0 and at most "
     f"{_TOLERANCE_S[1]:g} s"),
)

#: the flags of a command that reads demonstrations (clouds, odometry, IMU, joystick)
DEMONSTRATION_FLAGS = ("--clouds-topic", "--odom-topic", "--imu-topic", "--joy-topic",
                       "--joy-button", "--odom-tolerance-s")
#: the flags of a command that reads or writes drives (commands, IMU, odometry)
DRIVE_FLAGS = ("--odom-topic", "--imu-topic", "--cmd-topic")


def add_bag_config_arguments(parser: argparse.ArgumentParser,
                             flags: tuple[str, ...] | None = None) -> None:
    """Add ``--config FILE`` and the topic/button/tolerance flags that override it (a topic
    flag's value ``null`` means absent, as ``null`` in the file).

    ``flags`` picks the override flags the command uses (:data:`DEMONSTRATION_FLAGS`,
    :data:`DRIVE_FLAGS`; ``None``: all). Use with :func:`config_from_args` in a command that
    reads a bag::

        add_bag_config_arguments(p, DRIVE_FLAGS)   # in register()
        cfg = config_from_args(args)               # in the command
    """
    group = parser.add_argument_group("bag configuration (flags override --config)")
    group.add_argument("--config", metavar="FILE", default=None,
                       help="YAML config (write one with `terragp config dump > my.yaml`)")
    for flag, key, typ, text in _BAG_FLAGS:
        if flags is not None and flag not in flags:
            continue
        metavar = "TOPIC" if typ is str else typ.__name__.upper()  # INT, FLOAT
        group.add_argument(flag, type=typ, default=None, metavar=metavar,
                           dest=f"cfg__{key.replace('.', '__')}",
                           help=f"{text} (config key {key})")


def config_from_args(args: argparse.Namespace):
    """The :class:`~terragp.config.Config` from ``--config`` and the override flags."""
    from terragp.config import load_config, override_config

    cfg = load_config(getattr(args, "config", None))
    overrides = {key: getattr(args, f"cfg__{key.replace('.', '__')}", None)
                 for _, key, _, _ in _BAG_FLAGS}
    nulls = [k for k, v in overrides.items() if v == NULL_TOPIC and k.startswith("topics.")]
    cfg = override_config(cfg, {k: v for k, v in overrides.items() if k not in nulls})
    if nulls:
        import dataclasses

        cfg = dataclasses.replace(cfg, topics=dataclasses.replace(
            cfg.topics, **{k.partition(".")[2]: None for k in nulls}))
    return cfg


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``config`` (with ``dump``) to the CLI."""
    cfg = subparsers.add_parser(
        "config", help="bag-processing configuration (topics, extrinsic, grid, labels)",
        description="Configuration of bag processing, as YAML.")
    sub = cfg.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
    dump = sub.add_parser(
        "dump", help="print the default configuration as YAML",
        description="Print the configuration as YAML: the defaults, or FILE completed with the "
        "defaults and checked. Save it, edit it, and pass it with --config.")
    dump.add_argument("--config", metavar="FILE", default=None,
                      help="a (partial) YAML config to check and print completed")
    dump.set_defaults(func=cmd_dump)
    cfg.set_defaults(func=lambda args: (cfg.print_help(), 2)[1])


def config_keys_given(args: argparse.Namespace) -> list[str]:
    """The bag-configuration options given on the command line (``--config``, ``--*-topic``)."""
    given = ["--config"] if getattr(args, "config", None) is not None else []
    return given + [flag for flag, key, _, _ in _BAG_FLAGS
                    if getattr(args, f"cfg__{key.replace('.', '__')}", None) is not None]


def cmd_dump(args: argparse.Namespace) -> int:
    """Print :func:`terragp.config.dump_config` of the defaults or of ``--config``."""
    from terragp.config import dump_config, load_config

    print(dump_config(load_config(args.config)), end="")
    return 0
