"""``terragp config dump``: print the default (or a merged) bag-processing configuration."""

from __future__ import annotations

import argparse

__all__ = ["register", "cmd_dump"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``config`` (with ``dump``) to the CLI."""
    cfg = subparsers.add_parser(
        "config", help="bag-processing configuration (topics, extrinsic, grid, labels)",
        description="Configuration of bag processing, as YAML.")
    sub = cfg.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    dump = sub.add_parser(
        "dump", help="print the default configuration as YAML",
        description="Print the configuration as YAML: the defaults, or FILE completed with the "
        "defaults and checked. Save it, edit it, and pass it with --config.")
    dump.add_argument("--config", metavar="FILE", default=None,
                      help="a (partial) YAML config to check and print completed")
    dump.set_defaults(func=cmd_dump)
    cfg.set_defaults(func=lambda args: (cfg.print_help(), 2)[1])


def cmd_dump(args: argparse.Namespace) -> int:
    """Print :func:`terragp.config.dump_config` of the defaults or of ``--config``."""
    from terragp.config import dump_config, load_config

    print(dump_config(load_config(args.config)), end="")
    return 0
