"""terragp's command line: a thin shell over the library.

Each subcommand module exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` on it. :func:`main` is testable: ``main(["demo", "--out", d])``.
Errors a user can cause are printed as one line (``terragp: error: ...``) with exit code 2;
set ``TERRAGP_DEBUG=1`` to see the traceback instead. Warnings are printed as one line each
(``terragp: warning: ...``), once per kind, when the command ends. Ctrl-C, SIGTERM and SIGHUP
unwind the command as an exception, so that no temporary file or half-written output is left;
the command then prints ``terragp: interrupted`` and exits with 128 + the signal's number (130,
143, 129).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from types import FrameType
from typing import Any, TextIO

from terragp import __version__
from terragp.cli._args import TerragpParser
from terragp.errors import TerragpError

__all__ = ["main", "build_parser"]

# Subcommand modules, in the order they appear in --help. A module that is missing (work in
# progress) is skipped so that the rest of the CLI keeps working.
_SUBCOMMAND_MODULES = [
    "terragp.cli.demo",
    "terragp.cli.traversability",
    "terragp.cli.motion",
    "terragp.cli.bag",
    "terragp.cli.node",
    "terragp.cli.config",
]


def build_parser() -> argparse.ArgumentParser:
    parser = TerragpParser(
        prog="terragp",
        description="Learn terrain traversability and terrain-aware motion from a human "
        "demonstration, with Gaussian processes that know when they do not know.",
    )
    parser.add_argument("--version", action="version", version=f"terragp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name == name:
                continue
            raise
        module.register(sub)
    return parser


class _Interrupted(KeyboardInterrupt):
    """A SIGTERM or SIGHUP, raised like Ctrl-C so that every ``with``/``finally`` cleans up."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_SIGNAL_NAMES = ("SIGINT", "SIGTERM", "SIGHUP")


@contextlib.contextmanager
def _interrupts_unwind() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise an exception (KeyboardInterrupt or :class:`_Interrupted`)
    in the main thread, so that temporary files and staging folders are removed on the way out;
    further signals are ignored while that cleanup runs. Only signals left at their default
    (not ignored, e.g. under ``nohup``) are taken over; the old handlers come back at the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    taken: dict[int, Callable[[int, FrameType | None], Any] | int] = {}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        for s in taken:
            signal.signal(s, signal.SIG_IGN)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise _Interrupted(signum)

    for name in _SIGNAL_NAMES:
        s = getattr(signal, name, None)
        if s is None:
            continue
        h = signal.getsignal(s)
        if h is not None and (h is signal.default_int_handler or h == signal.SIG_DFL):
            taken[s] = h
            signal.signal(s, on_signal)
    try:
        yield
    finally:
        for s, h in taken.items():
            signal.signal(s, h)


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


class _WarningKind:
    """The warnings of one kind a command gave: how many, and the one with the largest figure."""

    def __init__(self, text: str, figure: float) -> None:
        self.text, self.figure, self.count = text, figure, 1

    def add(self, text: str, figure: float) -> None:
        self.count += 1
        if figure > self.figure:
            self.text, self.figure = text, figure

    def line(self) -> str:
        more = "" if self.count == 1 else f" ({self.count} times; the largest shown)"
        return f"terragp: warning: {self.text}{more}"


@contextlib.contextmanager
def _plain_warnings() -> Iterator[None]:
    """Print the command's warnings as ``terragp: warning: MESSAGE``, one line per kind
    (category and message with its numbers blanked out), instead of Python's
    ``file:line: Category: message`` and source line.

    The lines come when the command ends (before its error line, if it fails; none when it is
    interrupted). A kind seen several times is shown by its occurrence with the largest first
    figure (the largest jitter, the most steps out of range) and its count. Only for the command
    line: the library's warnings stay ordinary ones, and filters (``-W``, ``PYTHONWARNINGS``,
    ``ignore`` filters of libraries) still apply.
    """
    kinds: dict[tuple[type, str], _WarningKind] = {}

    def collect(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                file: TextIO | None = None, line: str | None = None) -> None:
        text = " ".join(str(message).split())
        first = _NUMBER.search(text)
        figure = abs(float(first.group())) if first else 0.0
        kind = (category, _NUMBER.sub("#", text))
        if kind in kinds:
            kinds[kind].add(text, figure)
        else:
            kinds[kind] = _WarningKind(text, figure)

    interrupted = False
    with warnings.catch_warnings():
        warnings.showwarning = collect
        # every occurrence reaches `collect` (to count them and find the largest), where no
        # filter decides otherwise: "always" as the last filter replaces the default "once per
        # code location"
        warnings.simplefilter("always", append=True)
        try:
            yield
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            if not interrupted:
                with contextlib.suppress(OSError, ValueError):  # a closed stderr
                    for k in kinds.values():
                        print(k.line(), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with _interrupts_unwind(), _plain_warnings():
            return int(args.func(args) or 0)
    except (TerragpError, ValueError, TypeError, FileNotFoundError, KeyError) as err:
        if os.environ.get("TERRAGP_DEBUG"):
            raise
        msg = str(err) if not isinstance(err, KeyError) else f"missing key {err}"
        print(f"terragp: error: {msg}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `terragp bag inspect BAG | head`
        with contextlib.suppress(OSError):  # silence the final flush of the closed pipe
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - kept open until exit
        return 0
    except OSError as err:  # permissions, full disk, ...: say which file and why
        if os.environ.get("TERRAGP_DEBUG"):
            raise
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        print(f"terragp: error: {err.strerror or err}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP: cleaned up on the way here
        print("terragp: interrupted", file=sys.stderr)
        return 128 + (err.signum if isinstance(err, _Interrupted) else int(signal.SIGINT))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
