"""The scanned workspace of seed 001 §3.1: the table, the crop box, the look-at point, the scanning arm.

This module owns the geometric facts about the cell that the scan's stages share: the table
top's extent (:func:`default_crop_box`, the box the merged cloud is cropped to, and
:func:`in_box`), the point the views look at (:func:`look_at_point`), which geoms belong to the
gripper arm that carries the wrist camera (:func:`arm_geoms`: ignored by the collision check
against itself, hidden from the ray caster, left out of the ground truth) and the check that a
``data`` holds a layout of the scene (:func:`check_data`). No seed equation; W is the world
frame of ``docs/conventions.md`` (+z up, table top z = 0), lengths in m.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from perception.errors import ScanError
from perception.scan_params import ScanParams
from scenes import Scene

__all__ = ["arm_geoms", "check_data", "default_crop_box", "in_box", "look_at_point"]

FloatArray = NDArray[np.float64]


def _table_aabb(scene: Scene, data: mujoco.MjData | None = None) -> FloatArray:
    """(2, 3) world AABB of the table geom (from the compiled model at the given state)."""
    m = scene.mj_model
    g = scene.table_geom_id
    if data is None:
        data = scene.make_data()
    R = np.asarray(data.geom_xmat[g], dtype=float).reshape(3, 3)
    half = np.abs(R) @ np.asarray(m.geom_size[g], dtype=float)
    c = np.asarray(data.geom_xpos[g], dtype=float)
    return np.stack([c - half, c + half])


def default_crop_box(scene: Scene, params: ScanParams | None = None) -> tuple[float, float, float, float, float, float]:
    """Workspace box ``(x0, x1, y0, y1, z0, z1)`` m: the table top's extent, 1 cm below it to
    ``crop_height_m`` above it (``params.crop_box_m`` if given)."""
    params = params or ScanParams()
    if params.crop_box_m is not None:
        return params.crop_box_m
    lo, hi = _table_aabb(scene)
    top = float(hi[2])
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), top - 0.01, top + params.crop_height_m)


def look_at_point(scene: Scene, params: ScanParams) -> FloatArray:
    """The point ``a`` (3,) m the views look at: ``params.look_at_m``, else the layout region's centre, on the table."""
    if params.look_at_m is not None:
        return np.array(params.look_at_m, dtype=float)
    x0, x1, y0, y1 = scene.spec.layout_region
    top = float(_table_aabb(scene)[1, 2])
    return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), top])


def in_box(points: FloatArray, box: Sequence[float], margin: float = 0.0) -> NDArray[np.bool_]:
    """(N,) which points (N, 3) m lie in the box ``(x0, x1, y0, y1, z0, z1)`` grown by ``margin`` m."""
    x0, x1, y0, y1, z0, z1 = box
    p = points
    return (
        (p[:, 0] >= x0 - margin)
        & (p[:, 0] <= x1 + margin)
        & (p[:, 1] >= y0 - margin)
        & (p[:, 1] <= y1 + margin)
        & (p[:, 2] >= z0 - margin)
        & (p[:, 2] <= z1 + margin)
    )


def arm_geoms(scene: Scene) -> list[int]:
    """Geoms of the gripper arm, the one that scans (every body under its base)."""
    m = scene.mj_model
    root = int(m.body_rootid[m.body(scene.gripper_arm.prefix + "base").id])
    return [g for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == root]


def check_data(scene: Scene, data: mujoco.MjData) -> None:
    """:class:`~perception.errors.ScanError` unless ``data`` is an ``MjData`` of ``scene`` (the object layout)."""
    if not isinstance(data, mujoco.MjData) or data.qpos.shape != (scene.mj_model.nq,):
        raise ScanError(f"data must be an MjData of scene {scene.name!r} (nq = {scene.mj_model.nq})")
