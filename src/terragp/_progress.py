"""Progress bars for long stages (tqdm on stderr, silent when not a terminal or when disabled)."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from tqdm.auto import tqdm

__all__ = ["progress", "stage"]

T = TypeVar("T")


def _enabled() -> bool:
    if os.environ.get("TERRAGP_NO_PROGRESS"):
        return False
    return sys.stderr.isatty()


def progress(iterable: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    """Wrap ``iterable`` in a progress bar named ``desc`` (disabled outside a terminal)."""
    yield from tqdm(iterable, desc=desc, total=total, disable=not _enabled(), leave=False,
                    file=sys.stderr)


@contextmanager
def stage(name: str, timings: dict[str, float] | None = None, echo: bool = True):
    """Time a named stage; print ``[stage] name: 1.23 s`` and record it in ``timings``."""
    t0 = time.perf_counter()
    yield
    dt = time.perf_counter() - t0
    if timings is not None:
        timings[name] = dt
    if echo:
        print(f"[stage] {name}: {dt:.2f} s", file=sys.stderr, flush=True)
