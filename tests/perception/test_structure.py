"""One home per helper in perception/: shared helpers are public there, their copies are gone.

Checked on the sources (:mod:`tests.structure`): the camera pose, mount and intrinsics, the
MuJoCo-to-OpenCV axes and the geom-to-mesh converter each have one home (webui/geoms.py imports
the converter), so does every name of the grasp pipeline, every importer imports a shared name
from its home (no re-exports), the old names are gone, every error derives from
``PerceptionError``, the transform names follow ``control/__init__.py`` and no module passes 800
lines.
"""

from __future__ import annotations

import importlib

import pytest

from tests.structure import PACKAGES, ROOT, classes_with_bases, definitions, imports_from, line_count, sources

HOMES = {
    "MJ_TO_CV": "perception.cameras",
    "camera_pose": "perception.cameras",
    "arm_camera_pose": "perception.cameras",
    "camera_mount": "perception.cameras",
    "camera_intrinsics": "perception.cameras",
    "camera_id": "perception.cameras",
    "geom_mesh": "perception.geom_mesh",
    "GeomMesh": "perception.geom_mesh",
    "PerceptionError": "perception.errors",
    "ScanError": "perception.errors",
    "GraspError": "perception.errors",
    "in_box": "perception.workspace",
    "arm_geoms": "perception.workspace",
    "pose_error": "perception.scoring",
    "point_cloud": "perception.registration",
    "ScanParams": "perception.scan_params",
    "ScanResult": "perception.scan_result",
    "cache_key": "perception.scan_cache",
    "Tracker": "perception.tracker",
    "HandGeometry": "perception.grasp_params",
    "GraspParams": "perception.grasp_params",
    "GraspSet": "perception.grasp_set",
    "R_TOP_DOWN": "perception.grasp_set",
    "canonical_flip": "perception.grasp_set",
    "grasp_angle": "perception.grasp_set",
    "grasp_distance": "perception.grasp_set",
    "TablePlane": "perception.segmentation",
    "check_cloud": "perception.segmentation",
    "workspace_crop": "perception.segmentation",
    "segment_table": "perception.segmentation",
    "cluster_objects": "perception.segmentation",
    "detect_grasps": "perception.grasp_detection",
    "filter_grasps": "perception.grasps",
    "grasp_candidates": "perception.grasps",
}

GONE = (
    "_MJ_TO_CV",
    "tcp_to_camera",
    "_tcp_from_camera",
    "_wrist_camera_id",
    "camera_model",
    "_geom_mesh",
    "_triangles",
    "_pose",
    "_Truth",
    "_pose_error",
    "_in_box",
    "_arm_geoms",
    "_check_cloud",
    "_canonical",
)

#: No perception module passes this many lines (house style: one concept per module).
MAX_LINES = 800


@pytest.mark.parametrize(("name", "home"), sorted(HOMES.items()))
def test_each_shared_helper_has_one_home(name: str, home: str) -> None:
    assert hasattr(importlib.import_module(home), name), f"{name} is not in {home}"
    assert definitions(name, *PACKAGES) == [home], f"{name} is defined in {definitions(name, *PACKAGES)}"


@pytest.mark.parametrize("name", GONE)
def test_the_copies_are_gone(name: str) -> None:
    assert definitions(name, *PACKAGES) == []


def test_each_shared_helper_is_imported_from_its_home() -> None:
    users = [p for d in (*PACKAGES, "tests", "bench", "examples") for p in sorted((ROOT / d).rglob("*.py"))]
    bad = [
        (str(path.relative_to(ROOT)), module, name)
        for path in users
        for module, name in imports_from(path)
        if module.split(".")[0] == "perception" and name in HOMES and module != HOMES[name]
    ]
    assert bad == []


def test_webui_draws_the_shared_meshes() -> None:
    geoms = ROOT / "webui" / "geoms.py"
    assert ("perception.geom_mesh", "geom_mesh") in imports_from(geoms)
    assert "trimesh" not in geoms.read_text(encoding="utf-8")


def test_every_perception_error_is_a_perception_error() -> None:
    from perception.errors import PerceptionError

    for path in sources("perception"):
        for cls, bases in classes_with_bases(path):
            if cls.endswith("Error") or any(b.endswith(("Error", "Exception")) for b in bases):
                obj = getattr(importlib.import_module("perception." + path.stem), cls)
                assert issubclass(obj, PerceptionError), f"{path.name}: {cls}{bases}"
    for path in sources("perception"):
        text = path.read_text(encoding="utf-8")
        assert "from control.errors import" not in text, path.name
        for builtin in ("KeyError", "RuntimeError"):
            assert f"raise {builtin}(" not in text, f"{path.name}: {builtin}"


def test_transform_names_follow_the_notation() -> None:
    for path in sources("perception"):
        text = path.read_text(encoding="utf-8")
        for old in ("T_W_", "T_S_C", "T_w_c", "T_s_c", "T_b_"):
            assert old not in text, f"{path.name}: {old}"


def test_no_perception_module_passes_800_lines() -> None:
    long = {p.name: line_count(p) for p in sources("perception") if line_count(p) > MAX_LINES}
    assert long == {}, long
