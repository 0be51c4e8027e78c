"""The page's modules: one concept each, one home per name, and the session read through a type.

Checked on the sources (:mod:`tests.structure`, nothing of the page is started): no module of
``webui/`` passes 800 lines, each says in its docstring what it owns, the names that
``webui/console.py`` once held each have one home, no module imports another's private name,
and the page reads its session only through ``webui.session_view.SessionView``: never typed
``Any``, never looked up with ``getattr``, and using exactly the members the protocol declares.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from tests.structure import ROOT, definitions, imports_from, line_count, sources

HOMES = {
    "ConsoleUI": "webui.console",
    "SessionView": "webui.session_view",
    "CellView": "webui.cell_view",
    "FORCE_SCALE_M_PER_N": "webui.cell_view",
    "POSE_EPS": "webui.cell_view",
    "grasp_outlines": "webui.cell_view",
    "plan_frames": "webui.cell_view",
    "hidden_lines": "webui.cell_view",
    "RENDERINGS": "webui.rendering",
    "apply_rendering": "webui.rendering",
    "set_initial_camera": "webui.rendering",
    "STALL_AFTER_S": "webui.heartbeat",
    "HEARTBEAT_STYLE_HTML": "webui.heartbeat",
    "heartbeat_html": "webui.heartbeat",
    "scene_heartbeat_html": "webui.heartbeat",
    "status_html": "webui.status",
    "Panel": "webui.panel",
    "mode_names": "webui.panel",
    "build_tuning_folder": "webui.tuning_folder",
    "CameraFeed": "webui.camera_view",
    "CAMERA_SIZE": "webui.camera_view",
    "Tab": "webui.tab",
    "send": "webui.commands",
    "notify": "webui.commands",
    "add_hand_gizmo": "webui.hand",
}

GONE = ("_CellView", "_Tab", "_hidden_lines")

SESSION_NAMES = {"session", "_session"}  # how the page's code names its session


def _is_session(node: ast.expr) -> bool:
    """``session``, ``self._session`` or ``x.session``."""
    if isinstance(node, ast.Name):
        return node.id in SESSION_NAMES
    return isinstance(node, ast.Attribute) and node.attr in SESSION_NAMES


def _called(call: ast.Call) -> str | None:
    return call.func.id if isinstance(call.func, ast.Name) else None


def _is_any(node: ast.expr | None) -> bool:
    return node is not None and "Any" in ast.unparse(node)


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _protocol_members() -> set[str]:
    tree = _tree(ROOT / "webui" / "session_view.py")
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "SessionView")
    return {n.name for n in cls.body if isinstance(n, ast.FunctionDef)}


def test_no_webui_module_passes_800_lines() -> None:
    long = {p.name: line_count(p) for p in sources("webui") if line_count(p) > 800}
    assert not long, long


def test_every_webui_module_says_what_it_owns() -> None:
    for path in sources("webui"):
        assert ast.get_docstring(_tree(path)), f"{path.name} has no module docstring"


@pytest.mark.parametrize(("name", "home"), sorted(HOMES.items()))
def test_each_name_of_the_page_has_one_home(name: str, home: str) -> None:
    assert hasattr(importlib.import_module(home), name), f"{name} is not in {home}"
    assert definitions(name, "webui") == [home], f"{name} is defined in {definitions(name, 'webui')}"


@pytest.mark.parametrize("name", GONE)
def test_the_old_private_names_are_gone(name: str) -> None:
    assert definitions(name, "webui") == []


def test_no_webui_module_imports_a_private_name() -> None:
    for path in sources("webui"):
        private = [(m, n) for m, n in imports_from(path) if n.startswith("_") and m != "__future__"]
        assert not private, f"{path.name}: {private}"


def test_the_page_reads_the_session_through_session_view() -> None:
    used: set[str] = set()
    for path in sources("webui"):
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Call) and _called(node) in ("getattr", "hasattr"):
                assert not (node.args and _is_session(node.args[0])), f"{path.name}:{node.lineno}: {ast.unparse(node)}"
            if isinstance(node, ast.arg) and node.arg in SESSION_NAMES:
                assert not _is_any(node.annotation), f"{path.name}:{node.lineno}: session typed {ast.unparse(node)}"
            if isinstance(node, ast.AnnAssign) and _is_session(node.target):
                assert not _is_any(node.annotation), f"{path.name}:{node.lineno}: {ast.unparse(node)}"
            if isinstance(node, ast.Attribute) and _is_session(node.value):
                used.add(node.attr)
    assert used == _protocol_members(), f"used {sorted(used)}, declared {sorted(_protocol_members())}"
