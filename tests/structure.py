"""Source-level facts for the structure tests: where names are defined, what is imported, file sizes.

Reads the sources with ``ast`` (nothing is imported), so it can look at ``server`` and ``webui``
from the control and perception tests without loading them.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("control", "perception", "scenes", "server", "study", "webui")


def sources(*packages: str) -> Iterator[Path]:
    """The ``.py`` files of ``packages`` (directories under the repository root), sorted."""
    for pkg in packages:
        yield from sorted((ROOT / pkg).rglob("*.py"))


@functools.cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


@functools.cache
def top_level_names(path: Path) -> frozenset[str]:
    """Names a module defines at top level (functions, classes, assigned names; not imports)."""
    out: set[str] = set()
    for node in _tree(path).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, ast.Assign):
            out.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.add(node.target.id)
    return frozenset(out)


def definitions(name: str, *packages: str) -> list[str]:
    """The modules of ``packages`` that define ``name`` at top level."""
    return [module_name(p) for p in sources(*packages) if name in top_level_names(p)]


def imports_from(path: Path) -> list[tuple[str, str]]:
    """``(module, name)`` of every ``from module import name`` in the file (at any depth)."""
    out = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.ImportFrom) and node.module is not None:
            out.extend((node.module, a.name) for a in node.names)
    return out


def classes_with_bases(path: Path) -> list[tuple[str, list[str]]]:
    """``(class name, [base names])`` of the top-level classes of the file."""
    out = []
    for node in _tree(path).body:
        if isinstance(node, ast.ClassDef):
            bases = [b.id if isinstance(b, ast.Name) else ast.unparse(b) for b in node.bases]
            out.append((node.name, bases))
    return out


def line_count(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())
