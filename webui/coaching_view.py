"""Mode coaching's drawings in one scene scope (seed 004 §3-4).

Owns ``CoachingView``: the learned path (a ``coaching_path`` plan) as a line coloured by the
stiffness across it (blue soft, red at the largest, ``k_o/ε``), the coached segment of the last
cycle as a thick orange line beside it, a tube of rings whose radius shows the compliance across the
path (``RING_M_AT_1000 · 1000/k_⊥``: a wide ring where the path gives way), and, from
``state.mode_state``, the reference pose of the handle as a translucent ghost of the gripper with the
path frame ``[t n b]`` (red, green, blue) at it. Only what changed is re-sent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from control.rotations import matrix_to_quat, quat_to_matrix

from .cell_view import hidden_lines, stiffness_colors, tube_rings

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = ["CoachingView", "compliance_radius"]

ZONE_RGB = (255, 150, 20)
GHOST_RGB = (120, 220, 255)
GHOST_OPACITY = 0.35
FRAME_M = 0.05  # the path frame's axes at the reference, m
RING_M_AT_1000 = 0.004  # the tube's radius at k_⊥ = 1,000 N/m, m
RING_MAX_M = 0.03
RINGS = 24
RING_SEGMENTS = 14
_AXES_RGB = np.array([(230, 60, 60), (60, 200, 60), (60, 110, 240)], np.uint8)


def compliance_radius(k_perp: Any) -> np.ndarray:
    """The tube's radius (n,) m for the across-path stiffnesses (n, 2): ``RING_M_AT_1000 · 1000/k``
    of the softer direction, at most ``RING_MAX_M``."""
    k = np.min(np.asarray(k_perp, dtype=np.float64).reshape(-1, 2), axis=1)
    return np.minimum(RING_MAX_M, RING_M_AT_1000 * 1000.0 / np.maximum(k, 1e-6))


class CoachingView:
    def __init__(self, scene: viser.SceneApi) -> None:
        self.path = hidden_lines(scene, "/coaching/path", (230, 40, 40), 5.0)
        self.zone = hidden_lines(scene, "/coaching/zone", ZONE_RGB, 9.0)
        self.tube = hidden_lines(scene, "/coaching/tube", (230, 40, 40), 1.5)
        self.axes = hidden_lines(scene, "/coaching/frame", (200, 200, 200), 4.0)
        self.ghost = scene.add_frame("/coaching/ghost", show_axes=False, visible=False)
        # a gripper of boxes in the TCP frame (z along the fingers, the TCP between the fingertips)
        scene.add_box("/coaching/ghost/palm", GHOST_RGB, (0.09, 0.035, 0.03), opacity=GHOST_OPACITY,
                      position=(0.0, 0.0, -0.105), cast_shadow=False)  # fmt: skip
        for i, x in enumerate((-0.035, 0.035)):
            scene.add_box(f"/coaching/ghost/finger{i}", GHOST_RGB, (0.012, 0.022, 0.075), opacity=GHOST_OPACITY,
                          position=(x, 0.0, -0.045), cast_shadow=False)  # fmt: skip
        self._key: str | None = None
        self._shown = False

    def invalidate(self) -> None:
        self._key = "\0"
        self._shown = not self._shown

    def _show(self, on: bool) -> None:
        if on != self._shown:
            for n in (self.path, self.tube, self.axes, self.ghost):
                n.visible = on
            if not on:
                self.zone.visible = False
            self._shown = on

    def update(self, snap: Snapshot) -> bool:
        """Draw mode coaching's path and reference; returns whether the mode is coaching."""
        plan = snap.plan
        if snap.mode != "coaching" or plan is None or plan.get("type") != "coaching_path":
            if self._key is not None:
                self._key = None
            self._show(False)
            return False
        if plan.get("key") != self._key:
            self._key = plan.get("key")
            pts = np.asarray(plan["points"], dtype=np.float64).reshape(-1, 3)
            k_perp = np.asarray(plan["k_perp_N_per_m"], dtype=np.float64).reshape(-1, 2)
            k_max = max(float(plan.get("k_max_N_per_m") or 1.0), 1e-9)
            rgb = stiffness_colors(k_perp.min(axis=1) / k_max)
            if len(pts) >= 2:
                self.path.points = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                self.path.colors = np.repeat(rgb[:-1, None, :], 2, axis=1)
                idx = np.unique(np.linspace(0, len(pts) - 1, RINGS).round().astype(int))
                self.tube.points = tube_rings(pts, compliance_radius(k_perp), idx, RING_SEGMENTS)
                self.tube.colors = np.repeat(np.repeat(rgb[idx], RING_SEGMENTS, axis=0)[:, None, :], 2, axis=1)
                zone = np.asarray(plan.get("zone") or [False] * len(pts), dtype=bool)
                seg = zone[:-1] & zone[1:]
                if seg.any():
                    self.zone.points = np.stack([pts[:-1][seg], pts[1:][seg]], axis=1).astype(np.float32)
                self.zone.visible = bool(seg.any())
        ms = snap.extras.get("mode") or {}
        p_ref, wxyz_ref, frame = ms.get("p_ref"), ms.get("wxyz_ref"), ms.get("frame")
        if p_ref is None or wxyz_ref is None or frame is None:
            self._show(False)
            return True
        self._show(True)
        # the gripper where it would be with the handle at the reference (master and slave are
        # coupled 1:1: the slave's offset from the handle carried over)
        p_m = np.asarray(snap.master.position)
        offset = np.asarray(snap.slave.position) - p_m
        p = np.asarray(p_ref) + offset
        self.ghost.position = p
        R = quat_to_matrix(wxyz_ref) @ quat_to_matrix(snap.master.wxyz).T @ quat_to_matrix(snap.slave.wxyz)
        self.ghost.wxyz = matrix_to_quat(R)
        axes = np.asarray(frame, dtype=np.float64).reshape(3, 3)  # rows t, n, b
        pr = np.asarray(p_ref, dtype=np.float64)
        self.axes.points = np.stack([np.tile(pr, (3, 1)), pr + FRAME_M * axes], axis=1).astype(np.float32)
        self.axes.colors = np.repeat(_AXES_RGB[:, None, :], 2, axis=1)
        return True
