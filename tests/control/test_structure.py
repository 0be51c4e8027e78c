"""One home per helper in control/: shared helpers are public there, their copies are gone.

The restructuring of control/ (and the copies of control helpers that lived in server/) is
checked on the sources: each shared helper is imported from its one home, no other module
defines it or its old name, no module imports another module's private names, every error
derives from ``ControlError``, the notation's spellings are used, and no file passes 800 lines.
"""

from __future__ import annotations

import importlib
import re

import pytest

from tests.structure import PACKAGES, ROOT, classes_with_bases, definitions, imports_from, line_count, sources

# helper -> its one home
HOMES = {
    "CameraIntrinsics": "control.camera_model",
    "min_jerk": "control.min_jerk",
    "min_jerk_rate": "control.min_jerk",
    "solve_ik": "control.ik",
    "solve_ik_batch": "control.ik",
    "solve_ik_path": "control.ik",
    "solve_pointing_ik": "control.ik",
    "det_and_gradient": "control.arm_kinematics",
    "det_and_gradient_batch": "control.arm_kinematics",
    "forward_kinematics": "control.arm_kinematics",
    "joint_limit_penalty": "control.plan_cost",
    "homogeneous": "control.rotations",
    "quat_multiply_batch": "control.rotations",
    "quat_conjugate_batch": "control.rotations",
    "quat_normalize_batch": "control.rotations",
    "quat_to_matrix_batch": "control.rotations",
    "quat_from_rotvec_batch": "control.rotations",
    "log_so3_batch": "control.rotations",
    "left_jacobian_so3_batch": "control.rotations",
    "cross_batch": "control.rotations",
    "skew_batch": "control.rotations",
    "to_flat": "control.rotations",
    "exp_flat": "control.rotations",
    "log_flat": "control.rotations",
    "mul_flat": "control.rotations",
    "mul_abt_flat": "control.rotations",
    "trace_abt_flat": "control.rotations",
    "VIPER_Q_MIN_RAD": "control.dls",
    "VIPER_Q_MAX_RAD": "control.dls",
    "check_positive": "control.params",
    "check_count": "control.params",
}

# names of the removed copies: defined nowhere any more
GONE = (
    "PinholeCamera",
    "IkSamples",
    "_ik_view",
    "_adjugate",
    "_det_and_gradient_world",
    "_qmul",
    "_conj",
    "_quat_to_matrix",
    "_exp_half",
    "_log_small",
    "_unit_w_positive",
    "_left_jacobian",
    "_flat",
    "_exp_flat",
    "_log_flat",
    "_mul_flat",
    "_mul_abt_flat",
    "_trace_abt_flat",
    "_VIPER_Q_MIN_DEG",
    "_VIPER_Q_MAX_DEG",
)


@pytest.mark.parametrize(("name", "home"), sorted(HOMES.items()))
def test_each_shared_helper_has_one_home(name: str, home: str) -> None:
    assert hasattr(importlib.import_module(home), name), f"{name} is not in {home}"
    assert definitions(name, *PACKAGES) == [home], f"{name} is defined in {definitions(name, *PACKAGES)}"


@pytest.mark.parametrize("name", GONE)
def test_the_copies_are_gone(name: str) -> None:
    assert definitions(name, *PACKAGES) == []


def test_the_old_modules_are_gone() -> None:
    assert not (ROOT / "control" / "integral.py").exists()  # split into trajectory, plan_cost, corrector, ...
    # the server's and the study's copies of the minimum-jerk profile import the one in control
    for path in sources("server", "study"):
        if "min_jerk" in path.read_text(encoding="utf-8"):
            assert ("control.min_jerk", "min_jerk") in imports_from(path), path


def test_no_module_imports_another_modules_private_names() -> None:
    bad = [
        (str(path), module, name)
        for path in sources(*PACKAGES)
        for module, name in imports_from(path)
        if name.startswith("_") and not name.startswith("__")
    ]
    assert bad == []


def test_every_control_error_is_a_control_error() -> None:
    from control.errors import ControlError

    for path in sources("control"):
        for cls, bases in classes_with_bases(path):
            if cls.endswith("Error") or any(b.endswith(("Error", "Exception")) for b in bases):
                obj = getattr(importlib.import_module("control." + path.stem), cls)
                assert issubclass(obj, ControlError), f"{path.name}: {cls}{bases}"
    text = "".join(p.read_text(encoding="utf-8") for p in sources("control"))
    for builtin in ("ValueError", "TypeError", "KeyError", "RuntimeError"):
        assert f"raise {builtin}(" not in text, builtin


def test_the_notation_of_control_init_is_used() -> None:
    for path in sources("control"):
        text = path.read_text(encoding="utf-8")
        for old in ("hand_p", "hand_R", "hand_v", "p_object", "T_W_", "T_w_c", "T_s_c"):
            assert old not in text, f"{path.name}: {old}"


def test_every_package_spells_the_hand_as_control_init_does() -> None:
    """``p_hand`` / ``R_hand`` / ``v_hand`` (control/__init__.py) in the server, the page and the study too."""
    pattern = re.compile(r"\bhand_[pRv]\b")
    bad = [(str(path), m.group()) for path in sources(*PACKAGES) for m in pattern.finditer(path.read_text("utf-8"))]
    assert bad == []


def test_no_control_module_passes_800_lines() -> None:
    assert {p.name: line_count(p) for p in sources("control") if line_count(p) > 800} == {}
