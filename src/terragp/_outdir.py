"""Output paths: never overwrite what a user saved without ``--force``."""

from __future__ import annotations

from pathlib import Path

from terragp.errors import OutputExistsError

__all__ = ["prepare_output_dir", "check_output_file"]


def prepare_output_dir(path: str | Path, force: bool = False, marker: str = "report.md") -> Path:
    """Create ``path`` as an output folder.

    Raises :class:`OutputExistsError` if it already holds ``marker`` (a previous result) and
    ``force`` is false. An empty existing folder is fine.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"output path {out} exists and is not a folder; choose another --out")
    if out.is_dir() and (out / marker).exists() and not force:
        raise OutputExistsError(
            f"{out} already holds a {marker}; pass --force to overwrite it, or choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out


def check_output_file(path: str | Path, force: bool = False) -> Path:
    """Return ``path`` if it may be written: it must not exist unless ``force``."""
    p = Path(path)
    if p.exists() and not force:
        raise OutputExistsError(f"{p} already exists; pass --force to overwrite it, or choose another path")
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    return p
