"""The package's layers hold: every import of every module (nested ones too) points down.

base (``terragp``, ``config``, ``logs``, ``errors``, private ``_*`` helpers)
    <- ``gp``, ``filters`` (siblings) <- ``io`` <- ``terrain``, ``motion`` (siblings)
    <- ``sim`` <- ``evaluation`` <- ``cli``

A module may import its own subpackage and any layer strictly below its own; never a sibling or
a layer above. The test parses the source (``ast``), so imports hidden inside functions, under
``TYPE_CHECKING`` or in ``try`` blocks count as much as top-level ones.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "terragp"

RANK = {"base": 0, "gp": 1, "filters": 1, "io": 2, "terrain": 3, "motion": 3, "sim": 4,
        "evaluation": 5, "ros2": 5, "cli": 6}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] not in RANK or parts[1] == "base":
        return "base"
    return parts[1]


def _imports(path: Path, module: str | None = None) -> list[tuple[int, str]]:
    """``(line, absolute module)`` of every terragp import in ``path``, at any depth."""
    module = module or _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            # ``from terragp import evaluation`` imports the subpackage named in the list
            if name == "terragp":
                found += [(node.lineno, f"terragp.{a.name}") for a in node.names]
            else:
                found.append((node.lineno, name))
    return [(line, name) for line, name in found if name.split(".")[0] == "terragp"]


def _modules() -> list[Path]:
    return sorted(SRC.rglob("*.py"))


def test_the_source_is_found() -> None:
    names = {_module_name(p) for p in _modules()}
    assert {"terragp.gp", "terragp.io", "terragp.cli", "terragp.errors"} <= names


@pytest.mark.parametrize("path", _modules(), ids=lambda p: _module_name(p))
def test_imports_point_down(path: Path) -> None:
    here = _layer(_module_name(path))
    bad = []
    for line, name in _imports(path):
        there = _layer(name)
        if there == here:
            continue
        if RANK[there] >= RANK[here]:
            bad.append(f"line {line}: {name} ({there}, rank {RANK[there]})")
    assert not bad, (f"{_module_name(path)} ({here}, rank {RANK[here]}) imports upward or "
                     f"sideways: " + "; ".join(bad))


def test_the_checker_sees_nested_and_relative_imports(tmp_path: Path) -> None:
    """The checker itself: nested, relative and from-package upward imports are all caught."""
    probe = tmp_path / "probe.py"
    probe.write_text("import numpy\n"
                     "def f():\n"
                     "    from ..evaluation import plots\n"
                     "    import terragp.sim\n"
                     "    from terragp import cli\n"
                     "    from . import maps\n")
    found = [name for _, name in _imports(probe, module="terragp.terrain.probe")]
    assert found == ["terragp.evaluation", "terragp.sim", "terragp.cli", "terragp.terrain"]
    assert [_layer(n) for n in found] == ["evaluation", "sim", "cli", "terrain"]
