"""One error root per layer: every exception class a layer defines derives from that layer's base.

The roots: ``control.errors.ControlError``, ``perception.errors.PerceptionError``,
``scenes.SceneError``, ``records.errors.RecordError`` and, for the server layer (``server``
with its client, and ``webui``),
``server.errors.ConsoleError``. No module of these raises a bare built-in error either. The
classes are found by importing every module of each package and reading the exception classes
it defines (not the ones it imports).
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from pathlib import Path
from types import ModuleType

import pytest

import control
import perception
import records
import scenes
import server
import webui
from control.errors import ControlError
from perception.errors import PerceptionError
from records.errors import RecordError
from scenes import SceneError
from server.errors import ConsoleError

LAYERS: dict[str, tuple[ModuleType, type[Exception]]] = {
    "control": (control, ControlError),
    "perception": (perception, PerceptionError),
    "scenes": (scenes, SceneError),
    "records": (records, RecordError),
    "server": (server, ConsoleError),
    "webui": (webui, ConsoleError),
}
SKIP_PREFIXES = ("server.study",)  # the study harness: a client package of its own


def _modules(pkg: ModuleType) -> list[ModuleType]:
    mods = [pkg]
    for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
        if info.name.startswith(SKIP_PREFIXES) or info.name.endswith("__main__"):
            continue
        mods.append(importlib.import_module(info.name))
    return mods


def _exceptions_defined(mod: ModuleType) -> list[type[BaseException]]:
    return [
        obj
        for _, obj in inspect.getmembers(mod, inspect.isclass)
        if issubclass(obj, BaseException) and obj.__module__ == mod.__name__
    ]


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_every_exception_of_a_layer_derives_from_its_root(layer: str) -> None:
    pkg, root = LAYERS[layer]
    found = [exc for mod in _modules(pkg) for exc in _exceptions_defined(mod)]
    if root.__module__.split(".")[0] == pkg.__name__:  # (webui raises the server's errors)
        assert root in found
    strays = sorted(f"{e.__module__}.{e.__qualname__}" for e in found if not issubclass(e, root))
    assert not strays, f"{layer}: exceptions outside {root.__qualname__}: {strays}"


def test_the_client_and_the_internal_faults_keep_their_wire_codes() -> None:
    from server.client import ClientError, ClientUsageError
    from server.errors import CellGone, ConfigError, ServerFault, SnapshotTooLarge

    e = ClientError("out_of_range", "gain 3 > 2", of="tune")
    assert isinstance(e, ConsoleError)
    assert (e.code, e.message, e.of, str(e)) == ("out_of_range", "gain 3 > 2", "tune", "out_of_range: gain 3 > 2")
    u = ClientUsageError("give exactly one of command and width_m")
    assert isinstance(u, ValueError) and u.code == "bad_message"
    assert CellGone("x").code == "cell_crashed" and issubclass(CellGone, ServerFault)
    assert issubclass(SnapshotTooLarge, ValueError) and issubclass(ConfigError, ValueError)
    assert ServerFault("x").code == "internal"


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_no_module_raises_a_bare_builtin_error(layer: str) -> None:
    pkg, _ = LAYERS[layer]
    root = Path(pkg.__file__).parent  # type: ignore[arg-type]
    allowed = {("server/app.py", "TypeError")}  # json's default= hook must raise TypeError (json's protocol)
    bad = []
    for path in sorted(root.rglob("*.py")):
        rel = f"{root.name}/{path.relative_to(root)}"
        if rel.startswith(SKIP_PREFIXES[0].replace(".", "/")):
            continue
        text = path.read_text(encoding="utf-8")
        for builtin in ("ValueError", "TypeError", "KeyError", "RuntimeError", "Exception"):
            if f"raise {builtin}(" in text and (rel, builtin) not in allowed:
                bad.append((rel, builtin))
    assert bad == []
