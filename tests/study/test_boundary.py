"""study/ is a client of the console: of the project it imports only the API client, scenes and control's pure helpers.

Checked on the sources with ``ast`` (nothing is imported): every ``import`` and ``from ... import``
of every module of ``study/``, at any depth (also inside functions), must name a module of the
project that is allowed, or a module outside the project (stdlib, numpy, matplotlib, ...).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.structure import ROOT, sources

PROJECT = ("control", "perception", "scenes", "server", "study", "webui")
# server.client: the API; scenes: object shapes; control.*: pure math, one copy each
ALLOWED = ("server.client", "scenes", "control.rotations", "control.min_jerk", "study")
MODULES = list(sources("study"))


def imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every module an ``import`` or ``from`` statement brings in.

    ``from a import b`` counts as ``a.b`` (b may be a submodule: ``from server import session``);
    relative imports are resolved inside ``study``.
    """
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = "study" + (f".{base}" if base else "")
            out.extend((node.lineno, f"{base}.{a.name}") for a in node.names)
    return out


def forbidden(name: str) -> bool:
    """True for a module of the project that ``study`` may not import."""
    if name.split(".")[0] not in PROJECT:
        return False
    return not any(name == a or name.startswith(a + ".") for a in ALLOWED)


def test_the_rule_itself() -> None:
    assert not forbidden("server.client.ConsoleClient")
    assert not forbidden("scenes.load") and not forbidden("control.rotations.quat_to_matrix")
    assert not forbidden("numpy.random") and not forbidden("study.errors.StudyError")
    for bad in ("server.session", "server.session.default_master_params", "server.harness.serve_in_thread"):
        assert forbidden(bad), bad
    for bad in ("server.modes", "server.sessions", "server.app", "server.cell", "server.cell_host", "server.errors"):
        assert forbidden(bad), bad
    assert forbidden("control.master.MasterParams") and forbidden("webui.console") and forbidden("perception.grasps")
    tree = ast.parse("def f():\n    from server import session\n    import server.modes\n")
    assert [n for _, n in imported_modules(tree) if forbidden(n)] == ["server.session", "server.modes"]


def test_study_modules_are_listed() -> None:
    names = {p.stem for p in MODULES}
    assert {"runner", "operator_model", "stats", "plots", "report", "scripted", "console", "__main__"} <= names


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(Path(p).relative_to(ROOT)))
def test_study_imports_only_the_client_side(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    bad = [f"line {line}: {name}" for line, name in imported_modules(tree) if forbidden(name)]
    assert bad == [], (
        f"{path.name} imports server internals or other forbidden modules: {bad}; study/ may import only "
        f"{', '.join(ALLOWED)} of the project (docs: study/__init__.py)"
    )


def test_the_old_homes_are_gone() -> None:
    assert not list((ROOT / "server" / "study").glob("*.py"))  # (a stale __pycache__ may stay behind)
    assert not (ROOT / "server" / "operator.py").exists()


def test_importing_study_loads_no_server_internals() -> None:
    """At run time too: study loads no module of server, webui or perception beyond what the client loads."""
    code = (
        "import json, sys\n"
        "ours = lambda: sorted(m for m in sys.modules if m.split('.')[0] in ('server', 'webui', 'perception'))\n"
        "import server.client\n"
        "client = ours()\n"
        "import study, study.__main__, study.console, study.scripted\n"
        "print(json.dumps([client, ours()]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    client, with_study = json.loads(out)
    assert "server.client" in client
    assert with_study == client
