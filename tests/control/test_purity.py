"""control/ is pure: numpy, scipy, pinocchio and a few stdlib modules; nothing from the app."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

CONTROL = Path(__file__).resolve().parents[2] / "control"
MODULES = sorted(p.stem for p in CONTROL.glob("*.py") if p.stem != "__init__")

# collections: collections.abc's Mapping for annotations (control/params.py)
# numba: the compiled kernels of control.kernels (pure functions of arrays, compiled at import)
# types: control.kernels compiles control.rotations' helpers from their code objects (and
#   control.lazy annotates with ModuleType)
ALLOWED_ROOTS = {
    "__future__",
    "collections",
    "control",
    "dataclasses",
    "math",
    "numba",
    "numpy",
    "pinocchio",
    "scipy",
    "types",
    "typing",
}
# Must never be loaded by importing control (numpy/scipy/pinocchio do pull threading, time, ...
# internally, so those are checked statically below instead).
FORBIDDEN_LOADED = (
    "mujoco",
    "viser",
    "fastapi",
    "uvicorn",
    "starlette",
    "websockets",
    "pydantic",
    "asyncio",
    "multiprocessing",
    "queue",
    "open3d",
    "trimesh",
    "server",
    "webui",
    "scenes",
    "perception",
)


def test_modules_listed() -> None:
    assert {"rotations", "master", "coupling", "constraints", "dls", "errors"} <= set(MODULES)


def test_importing_control_loads_nothing_forbidden() -> None:
    code = (
        "import importlib, json, sys\n"
        f"for m in {['control'] + ['control.' + m for m in MODULES]!r}:\n"
        "    importlib.import_module(m)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {list(FORBIDDEN_LOADED)!r})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=CONTROL.parent, capture_output=True, text=True, check=True, timeout=60
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("path", sorted(CONTROL.glob("*.py")), ids=lambda p: p.name)
def test_static_imports_are_allowed(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.name}: use absolute imports (control.xxx)"
            assert node.module is not None
            roots.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in {"__import__", "open", "print", "input"}, f"{path.name}: {node.func.id}()"
    assert roots <= ALLOWED_ROOTS, f"{path.name} imports {sorted(roots - ALLOWED_ROOTS)}"


def test_only_rotations_converts_quaternion_order() -> None:
    for path in CONTROL.glob("*.py"):
        if path.name == "rotations.py":
            continue
        text = path.read_text(encoding="utf-8")
        assert "spatial.transform" not in text and "as_quat" not in text, path.name
