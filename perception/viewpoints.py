"""The pre-programmed viewpoints of the scan of seed 001 §3.1: where the wrist camera looks from.

This module owns the views of the scan, "18 different pre-programmed positions around the
scene" (seed 001 §3.1, ``shared/seeds/001_3c3a64885f4bcf6f.txt``): :func:`plan_viewpoints`
places the camera centres ``c_i = a + r (cos e cos φ, cos e sin φ, sin e)`` on rings of elevation
``e`` around the look-at point ``a`` (:func:`perception.workspace.look_at_point`), the optical
axis ``z_C ∥ a − c_i``, solves the arm's joints ``q_i`` by the pointing IK
(:func:`control.ik.solve_pointing_ik`: position and pointing, roll free, within the joint limits;
the camera's mount ``T_sc`` on the TCP from :func:`perception.cameras.camera_mount`) and checks
them for collisions with the layout; a view that cannot be reached without collision is replaced
by a higher/closer one or skipped (and reported in the notes). Frames as in ``docs/conventions.md``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from control.ik import solve_pointing_ik
from perception.cameras import camera_mount, wrist_camera
from perception.errors import ScanError
from perception.scan_params import ScanParams
from perception.workspace import arm_geoms, look_at_point
from scenes import Scene

__all__ = ["Viewpoint", "plan_viewpoints", "viewpoints"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Viewpoint:
    """A planned view: joint configuration ``q`` (6,) rad and the camera centre it realises."""

    index: int
    q: FloatArray
    position_m: FloatArray  # (3,) camera centre c_i in W
    azimuth_rad: float
    elevation_rad: float
    distance_m: float
    note: str = ""


class _CollisionChecker:
    """Does the gripper arm at ``q`` penetrate anything else (table, objects, bin, other arm)?

    On a copy of the model the gripper arm's geoms get ``contype = 4``, ``conaffinity = 3``: with
    MuJoCo's rule ``(ct₁ & ca₂) | (ct₂ & ca₁)`` they then collide with every other geom (the
    cell's arms otherwise never collide with each other) but not among themselves. Contacts of
    the arm's base body (it stands on its pedestal) are ignored.
    """

    def __init__(self, scene: Scene, data: mujoco.MjData) -> None:
        self.scene = scene
        m = copy.deepcopy(scene.mj_model)
        arm = arm_geoms(scene)
        m.geom_contype[arm] = 4
        m.geom_conaffinity[arm] = 3
        self.m = m
        self.d = mujoco.MjData(m)
        self.d.qpos[:] = data.qpos
        base = m.body(scene.gripper_arm.prefix + "base").id
        self.arm_moving = {g for g in arm if int(m.geom_bodyid[g]) != base}
        self.arm = set(arm)

    def free(self, q: FloatArray) -> bool:
        m, d = self.m, self.d
        d.qpos[self.scene.gripper_arm.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            one_moving = (g1 in self.arm_moving) != (g2 in self.arm_moving)
            if one_moving and not (g1 in self.arm and g2 in self.arm) and c.dist < 0.0:
                return False
        return True


def plan_viewpoints(
    scene: Scene, params: ScanParams | None = None, data: mujoco.MjData | None = None
) -> tuple[tuple[Viewpoint, ...], tuple[str, ...]]:
    """The pre-programmed views (seed 001 §3.1) and notes on the replaced or skipped ones.

    ``n_views`` camera centres on ``len(view_elevations_rad)`` rings around the look-at point
    (ring ``k`` of ``n_k`` views at azimuths ``φ = 2π (j + k/2)/n_k``, 0 = +x), each solved by
    :func:`control.ik.solve_pointing_ik` from a few seeds and accepted if collision-free with ``data``'s layout
    (default: home keyframe). An unreachable view is retried at higher elevation (+10°, +20°,
    +30°, at most 85°) and 0.1 m closer; if none works it is skipped. Views are ordered ring by
    ring, by azimuth, so that consecutive views overlap (odometry edges).
    """
    params = params or ScanParams()
    if data is None:
        data = scene.make_data()
    arm = scene.gripper_arm
    pdata = arm.model.createData()
    _, T_sc = camera_mount(scene, wrist_camera(scene))
    a = look_at_point(scene, params)
    checker = _CollisionChecker(scene, data)
    rings = params.view_elevations_rad
    sizes = [params.n_views // len(rings) + (1 if k < params.n_views % len(rings) else 0) for k in range(len(rings))]
    seeds = [
        np.array(arm.q_home, dtype=float),
        np.array([0.0, -1.2, 2.6, 0.0, 1.2, 0.0]),
        np.array([0.0, -1.8, 2.9, 0.0, 0.6, 0.0]),
    ]
    views: list[Viewpoint] = []
    notes: list[str] = []
    index = 0
    for k, (e0, n_k) in enumerate(zip(rings, sizes, strict=True)):
        for j in range(n_k):
            phi = 2.0 * math.pi * (j + 0.5 * k) / n_k
            phi = math.atan2(math.sin(phi), math.cos(phi))
            found = None
            why = ""  # of the view as planned
            for dr in (0.0, -0.1):
                for de in (0.0, 10.0, 20.0, 30.0):
                    e = min(e0 + math.radians(de), math.radians(85.0))
                    r = max(params.view_distance_m + dr, params.min_range_m + 0.1)
                    c = a + r * np.array([math.cos(e) * math.cos(phi), math.cos(e) * math.sin(phi), math.sin(e)])
                    axis = (a - c) / np.linalg.norm(a - c)
                    for s in seeds:
                        s = s.copy()
                        s[0] = float(np.clip(math.atan2(c[1], c[0]), arm.q_min[0], arm.q_max[0]))
                        q = solve_pointing_ik(
                            arm.model, pdata, arm.tcp_frame_id, T_sc, c, axis, s, q_min=arm.q_min, q_max=arm.q_max
                        )
                        if q is not None and checker.free(q):
                            found = (q, c, e, r)
                            break
                        if q is not None and not why and dr == 0.0 and de == 0.0:
                            why = "in collision"
                    if not why:
                        why = "no IK solution within the joint limits"
                    if found:
                        break
                if found:
                    break
            label = f"view at azimuth {math.degrees(phi):.0f}°, elevation {math.degrees(e0):.0f}°"
            if found is None:
                notes.append(f"{label}: skipped (no reachable collision-free configuration)")
                continue
            q, c, e, r = found
            note = ""
            if abs(e - e0) > 1e-9 or abs(r - params.view_distance_m) > 1e-9:
                note = f"replaced by elevation {math.degrees(e):.0f}°, distance {r:.2f} m (as planned: {why})"
                notes.append(f"{label}: {note}")
            q.setflags(write=False)
            views.append(Viewpoint(index, q, c, phi, e, r, note))
            index += 1
    if len(views) < 2:
        raise ScanError(f"only {len(views)} of {params.n_views} views are reachable: {notes}")
    return tuple(views), tuple(notes)


def viewpoints(scene: Scene, params: ScanParams | None = None) -> list[FloatArray]:
    """Joint configurations (6,) rad of the reachable views (see :func:`plan_viewpoints`)."""
    return [v.q for v in plan_viewpoints(scene, params)[0]]
