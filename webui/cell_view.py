"""The cell as drawn in one scene scope: geoms, the M and S frames, the spring, the cue arrows,
the scan's cloud and grasp candidates, and mode integral's plan.

Owns ``CellView``, the scene nodes of one scope (``server.scene`` for every tab, or
``client.scene`` for one tab in token mode) and how a snapshot moves them: one mesh node per
visible MJCF geom (``webui.geoms``), moved every frame from ``Snapshot.geom_xpos`` / ``geom_wxyz``
(static geoms are placed once, objects not on the table are hidden); the virtual master handle M
(large axes) and the slave TCP frame S (small axes), a grey line from the hand to M (the
hand-master spring), and one arrows node with the force parts of the constraint cue tau_c
(orange), of the guidance tau_g (green) and of the total feedback tau (blue), drawn from S and
from M at ``FORCE_SCALE_M_PER_N``; the merged point cloud and the grasp candidates as gripper
outlines (the guiding one red); mode integral's plan; mode learned's predicted mean path and its
±2σ tube coloured by stiffness (blue soft, red at K_p0), and its cue τ_learn (purple arrow); mode
coaching's path, coached segment and reference ghost (``webui.coaching_view``) and its cue τ_coach
(purple). Only
what changed is re-sent
(``POSE_EPS``). Conventions (viser's and ours): world frame W, +z up, metres; quaternions
(w, x, y, z); every pose set on a node is the world pose of that node (nodes hang under the root).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from .geoms import GeomDrawing

if TYPE_CHECKING:
    from server.snapshot import Snapshot

__all__ = [
    "CellView",
    "FORCE_MIN_N",
    "FORCE_SCALE_M_PER_N",
    "POSE_EPS",
    "grasp_outlines",
    "hidden_lines",
    "plan_frames",
]

FORCE_SCALE_M_PER_N = 0.01  # arrow length per newton of force, m/N
FORCE_MIN_N = 0.05  # forces below this are not drawn, N
POSE_EPS = 1e-6  # pose change below which a node is not re-sent (m, quaternion units)

TAU_C_RGB = (255, 140, 0)
TAU_RGB = (30, 140, 255)
TAU_G_RGB = (40, 200, 90)
TAU_LEARN_RGB = (170, 60, 220)
LEARNED_SOFT_RGB = (40, 110, 255)  # mode learned: stiffness 0
LEARNED_STIFF_RGB = (230, 40, 40)  # mode learned: stiffness K_p0
TUBE_RINGS = 20  # rings of the ±2σ tube along the learned path
TUBE_SEGMENTS = 16
SPRING_RGB = (150, 150, 150)
GRASP_RGB = (40, 90, 255)  # grasp candidates (seed 001 Fig. 4: blue)
GUIDE_RGB = (230, 30, 30)  # the candidate that drives the guidance (red)
CLOUD_POINT_M = 0.0025

OUTLINE_SEGMENTS = 4
PLAN_INITIAL_RGB = (0, 220, 230)  # seed 000 Fig. 6: the initial trajectory in cyan
PLAN_OK_RGB = (40, 200, 90)
PLAN_BAD_RGB = (230, 30, 30)
PLAN_H_RED = 1.0  # cost H at which the plan is drawn fully red
PLAN_FRAME_M = 0.03
PLAN_PERIOD_S = 0.2  # the corrector updates the plan at 100 Hz; the page redraws it at 5 Hz


def hidden_lines(scene: viser.SceneApi, name: str, colors: Any, thickness_px: float) -> Any:
    """An empty, hidden line-segments node (screen-space thickness); filled when shown."""
    return scene.add_line_segments(
        name,
        points=np.zeros((1, 2, 3), np.float32),
        colors=colors,
        thickness=thickness_px,
        thickness_units="screen",
        visible=False,
    )


class CellView:
    """The cell's geoms, the M and S frames, the spring line and the cue arrows, in one scope
    (``server.scene`` for every tab, or ``client.scene`` for one tab).

    ``geom_object``: geom id -> the name of the object it belongs to (hidden when the object is
    not on the table); ``on_object_click(event, name)``: called on a click on such a geom. The
    ``show_guidance``, ``show_grasps`` and ``show_cloud`` flags are the tab's checkboxes.
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        geoms: list[GeomDrawing],
        snap: Snapshot,
        geom_object: dict[int, str] | None = None,
        on_object_click: Callable[[Any, str], None] | None = None,
    ) -> None:
        self._nodes: list[Any] = []
        self._object_nodes: dict[str, list[Any]] = {}
        self._present: frozenset[str] = frozenset()
        self.show_guidance = True
        self.show_grasps = True
        self.show_cloud = True
        dyn: list[int] = []
        geom_object = geom_object or {}
        for d in geoms:
            g = d.geom_id
            node = scene.add_mesh_simple(
                d.node_name,
                vertices=d.vertices,
                faces=d.faces,
                color=d.color,
                opacity=d.opacity,
                flat_shading=d.flat_shading,
                side="double" if d.kind == "plane" else "front",
                cast_shadow=d.kind != "plane",
                position=snap.geom_xpos[g],
                wxyz=snap.geom_wxyz[g],
            )
            if d.kind == "plane":  # a grid on the floor gives the eye a scale
                scene.add_grid(
                    d.node_name + "/grid",
                    width=float(2 * np.max(np.abs(d.vertices[:, 0]))),
                    height=float(2 * np.max(np.abs(d.vertices[:, 1]))),
                    cell_size=0.1,
                    section_size=0.5,
                    cell_color=(120, 124, 130),
                    section_color=(95, 98, 104),
                    position=(0.0, 0.0, 0.001),
                )
            if not d.static:
                self._nodes.append(node)
                dyn.append(g)
            name = geom_object.get(g)
            if name is not None:
                self._object_nodes.setdefault(name, []).append(node)
                if on_object_click is not None:

                    def clicked(event: Any, name: str = name) -> None:
                        on_object_click(event, name)

                    node.on_click(clicked)
        self._dyn = np.array(dyn, dtype=np.int64)
        self._last_pos = np.asarray(snap.geom_xpos)[self._dyn].copy()
        self._last_wxyz = np.asarray(snap.geom_wxyz)[self._dyn].copy()

        self.master = scene.add_frame(
            "/master",
            axes_length=0.09,
            axes_radius=0.006,
            origin_radius=0.012,
            position=snap.master.position,
            wxyz=snap.master.wxyz,
        )
        self.slave = scene.add_frame(
            "/slave",
            axes_length=0.05,
            axes_radius=0.003,
            origin_radius=0.006,
            origin_color=(255, 255, 255),
            position=snap.slave.position,
            wxyz=snap.slave.wxyz,
        )
        self.spring = hidden_lines(scene, "/spring", SPRING_RGB, 2.0)
        # The merged point cloud of the scan and the grasp candidates as gripper outlines.
        self.cloud = scene.add_point_cloud(
            "/perception/cloud",
            points=np.zeros((1, 3), np.float32),
            colors=(90, 90, 90),
            point_size=CLOUD_POINT_M,
            point_shape="circle",
            visible=False,
        )
        self.grasps = hidden_lines(scene, "/perception/grasps", GRASP_RGB, 3.0)
        # Mode integral's plan (seed 000 Fig. 6): initial (cyan), current coloured by H, frames
        # along it, control points, final pre-grasp pose (yellow sphere).
        self.plan_initial = hidden_lines(scene, "/plan/initial", PLAN_INITIAL_RGB, 2.0)
        self.plan_current = hidden_lines(scene, "/plan/current", (40, 200, 90), 5.0)
        self.plan_frames = hidden_lines(scene, "/plan/frames", (200, 200, 200), 2.0)
        self.plan_control = scene.add_point_cloud(
            "/plan/control_points",
            points=np.zeros((1, 3), np.float32),
            colors=(235, 235, 235),
            point_size=0.014,
            point_shape="circle",
            visible=False,
        )
        self.plan_final = scene.add_icosphere("/plan/final", radius=0.015, color=(250, 210, 30), visible=False)
        # Mode learned (seed 003): the predicted mean, coloured by stiffness, and its ±2σ tube as rings.
        self.learned_mean = hidden_lines(scene, "/learned/mean", LEARNED_STIFF_RGB, 5.0)
        self.learned_tube = hidden_lines(scene, "/learned/tube", LEARNED_STIFF_RGB, 1.5)
        # Mode coaching (seed 004): the learned path, the coached segment, the reference's ghost.
        from .coaching_view import CoachingView

        self.coaching = CoachingView(scene)
        self._plan_key: str | None = None
        self._learned_key: str | None = None
        self._plan_drawn_at = 0.0
        self._perception_seq = -1
        self._guide: int | None = None
        self._n_grasps = 0
        # Up to six arrows: tau_c, tau_g and tau, each from S and from M.
        colors = np.array([TAU_C_RGB, TAU_C_RGB, TAU_RGB, TAU_RGB], dtype=np.uint8)
        self.arrows = scene.add_arrows(
            "/cues",
            points=np.zeros((4, 2, 3)),
            colors=colors,
            shaft_radius=0.003,
            head_radius=0.008,
            head_length=0.016,
            visible=False,
        )
        self._arrows_visible = False
        self._arrow_colors = colors

    def invalidate(self) -> None:
        """Forget what was sent, so that the next ``update`` sends it all again (after a failed
        frame, whose updates may have stopped half way)."""
        self._last_pos[:] = np.inf
        self._last_wxyz[:] = np.inf
        self._present = frozenset({"\0"})
        self._perception_seq = -1
        self._guide = -2
        self._plan_key = "\0"
        self._learned_key = "\0"
        self.coaching.invalidate()
        self._plan_drawn_at = 0.0
        self._arrows_visible = not self._arrows_visible
        self._arrow_colors = np.zeros((0, 3), np.uint8)

    def _update_perception(self, snap: Snapshot) -> None:
        per = snap.perception
        if per is None:
            return
        if per.seq != self._perception_seq:
            self._perception_seq = per.seq
            pts = np.asarray(per.points, dtype=np.float32)
            if len(pts):
                z = pts[:, 2]
                t = np.clip((z - 0.003) / 0.06, 0.0, 1.0)[:, None]  # height: table slate -> object amber
                rgb = (1 - t) * np.array([95, 105, 120]) + t * np.array([255, 185, 40])
                self.cloud.points = pts
                self.cloud.colors = rgb.astype(np.uint8)
            self._n_grasps = len(per.grasp_p)
            if self._n_grasps:
                self.grasps.points = grasp_outlines(per.grasp_p, per.grasp_R, per.widths_m)
            self._guide = -2  # force a recolour
        if self.cloud.visible != (self.show_cloud and len(per.points) > 0):
            self.cloud.visible = self.show_cloud and len(per.points) > 0
        guide = snap.guide_index if self.show_guidance else None
        if self._n_grasps and guide != self._guide:
            self._guide = guide
            colors = np.tile(np.array(GRASP_RGB, np.uint8), (self._n_grasps * OUTLINE_SEGMENTS, 1))
            if guide is not None and 0 <= guide < self._n_grasps:
                colors[guide * OUTLINE_SEGMENTS : (guide + 1) * OUTLINE_SEGMENTS] = GUIDE_RGB
            self.grasps.colors = np.repeat(colors[:, None, :], 2, axis=1)
        shown = self.show_grasps and self._n_grasps > 0
        if self.grasps.visible != shown:
            self.grasps.visible = shown

    def _update_learned(self, snap: Snapshot) -> bool:
        """Mode learned's path (a ``learned_path`` plan); returns whether there is one."""
        plan = snap.plan
        nodes = (self.learned_mean, self.learned_tube)
        if plan is None or plan.get("type") != "learned_path":
            if self._learned_key is not None:
                self._learned_key = None
                for n in nodes:
                    n.visible = False
            return False
        if plan.get("key") == self._learned_key:
            return True
        self._learned_key = plan.get("key")
        mean = np.asarray(plan["mean"], dtype=np.float64).reshape(-1, 3)
        k = np.asarray(plan["stiffness_N_per_m"], dtype=np.float64) / max(float(plan.get("K_p0") or 1.0), 1e-9)
        rgb = stiffness_colors(k)
        if len(mean) >= 2:
            self.learned_mean.points = np.stack([mean[:-1], mean[1:]], axis=1).astype(np.float32)
            self.learned_mean.colors = np.repeat(rgb[:-1, None, :], 2, axis=1)
            idx = np.unique(np.linspace(0, len(mean) - 1, TUBE_RINGS).round().astype(int))
            rings = tube_rings(mean, 2.0 * np.asarray(plan["sigma_m"], dtype=np.float64), idx, TUBE_SEGMENTS)
            self.learned_tube.points = rings
            self.learned_tube.colors = np.repeat(np.repeat(rgb[idx], TUBE_SEGMENTS, axis=0)[:, None, :], 2, axis=1)
            for n in nodes:
                if not n.visible:
                    n.visible = True
        return True

    def _update_plan(self, snap: Snapshot) -> None:
        plan = snap.plan
        nodes = (self.plan_initial, self.plan_current, self.plan_frames, self.plan_control, self.plan_final)
        if plan is None or "samples" not in plan:
            if self._plan_key is not None:
                self._plan_key = None
                for n in nodes:
                    n.visible = False
            return
        now = time.monotonic()
        if plan.get("key") == self._plan_key or now - self._plan_drawn_at < PLAN_PERIOD_S:
            return
        self._plan_key = plan.get("key")
        self._plan_drawn_at = now
        pos = np.asarray(plan["samples"]["positions"], dtype=np.float32).reshape(-1, 3)
        wxyz = np.asarray(plan["samples"]["wxyz"], dtype=np.float64).reshape(-1, 4)
        H = np.asarray(plan.get("H") or np.zeros(len(pos)), dtype=np.float64)
        init = np.asarray(plan.get("initial") or [], dtype=np.float32).reshape(-1, 3)
        if len(pos) >= 2:
            self.plan_current.points = np.stack([pos[:-1], pos[1:]], axis=1)
            t = np.clip(np.maximum(H[:-1], H[1:]) / PLAN_H_RED, 0.0, 1.0)[:, None]
            rgb = ((1 - t) * np.array(PLAN_OK_RGB) + t * np.array(PLAN_BAD_RGB)).astype(np.uint8)
            self.plan_current.colors = np.repeat(rgb[:, None, :], 2, axis=1)
            k = np.arange(0, len(pos), max(1, len(pos) // 8))
            frames = plan_frames(pos[k], wxyz[k], PLAN_FRAME_M)
            self.plan_frames.points = frames
            self.plan_frames.colors = np.tile(
                np.repeat(np.array([(230, 60, 60), (60, 200, 60), (60, 110, 240)], np.uint8)[:, None], 2, axis=1),
                (len(k), 1, 1),
            )
        if len(init) >= 2:
            self.plan_initial.points = np.stack([init[:-1], init[1:]], axis=1)
        cps = np.asarray(plan["control_points"]["positions"], dtype=np.float32).reshape(-1, 3)
        self.plan_control.points = cps
        self.plan_final.position = tuple(plan["final_pose"]["position"])
        for n in nodes:
            if not n.visible:
                n.visible = True

    def _update_objects(self, snap: Snapshot) -> None:
        present = frozenset(snap.objects)
        if present == self._present:
            return
        self._present = present
        for name, nodes in self._object_nodes.items():
            for n in nodes:
                n.visible = name in present

    def update(self, snap: Snapshot, hand_position: Any) -> int:
        """Move what moved; returns the number of geom nodes re-sent."""
        self._update_objects(snap)
        self._update_perception(snap)
        self._update_plan(snap)
        self._update_learned(snap)
        self.coaching.update(snap)
        pos = np.asarray(snap.geom_xpos)[self._dyn]
        wxyz = np.asarray(snap.geom_wxyz)[self._dyn]
        moved = np.flatnonzero(
            (np.abs(pos - self._last_pos).max(axis=1) > POSE_EPS)
            | (np.abs(wxyz - self._last_wxyz).max(axis=1) > POSE_EPS)
        )
        for i in moved:
            node = self._nodes[i]
            node.position = pos[i]
            node.wxyz = wxyz[i]
        self._last_pos[moved] = pos[moved]
        self._last_wxyz[moved] = wxyz[moved]

        self.master.position = snap.master.position
        self.master.wxyz = snap.master.wxyz
        self.slave.position = snap.slave.position
        self.slave.wxyz = snap.slave.wxyz

        m = np.asarray(snap.master.position)
        h = np.asarray(hand_position)
        stretched = bool(np.linalg.norm(m - h) > 1e-3)
        if stretched:
            self.spring.points = np.array([[h, m]], dtype=np.float32)
        if self.spring.visible != stretched:
            self.spring.visible = stretched

        # Arrows of the cues above FORCE_MIN_N only: a zero-length arrow would still draw its head.
        s = np.asarray(snap.slave.position)
        arrows = []
        cues = [(snap.tau_c, TAU_C_RGB), (snap.tau, TAU_RGB)]
        if self.show_guidance:
            cues.insert(1, (snap.tau_g, TAU_G_RGB))
        ms = snap.extras.get("mode") or {}
        for key in ("tau_learn", "tau_coach"):  # the learned modes' own cue (purple)
            if ms.get(key) is not None:
                cues.insert(1, (ms[key], TAU_LEARN_RGB))
        for wrench, rgb in cues:
            f = np.asarray(wrench[:3], dtype=np.float64)
            if np.linalg.norm(f) > FORCE_MIN_N:
                arrows += [((s, s + FORCE_SCALE_M_PER_N * f), rgb), ((m, m + FORCE_SCALE_M_PER_N * f), rgb)]
        shown = bool(arrows)
        if shown:
            self.arrows.points = np.array([a for a, _ in arrows], dtype=np.float32)
            colors = np.array([c for _, c in arrows], dtype=np.uint8)
            if colors.shape != self._arrow_colors.shape or (colors != self._arrow_colors).any():
                self.arrows.colors = colors
                self._arrow_colors = colors
        if self._arrows_visible != shown:
            self.arrows.visible = shown
            self._arrows_visible = shown
        return len(moved)


def stiffness_colors(k: Any) -> np.ndarray:
    """(n, 3) uint8: blue at 0 to red at 1 (the stiffness over K_p0, clipped)."""
    t = np.clip(np.asarray(k, dtype=np.float64), 0.0, 1.0)[:, None]
    return ((1 - t) * np.array(LEARNED_SOFT_RGB) + t * np.array(LEARNED_STIFF_RGB)).astype(np.uint8)


def tube_rings(mean: Any, radius: Any, idx: Any, segments: int) -> np.ndarray:
    """(len(idx) · segments, 2, 3) float32 line segments: a circle of ``radius[i]`` about ``mean[i]``
    in the plane normal to the path there, for each ``i`` in ``idx``."""
    mean = np.asarray(mean, dtype=np.float64)
    tangent = np.gradient(mean, axis=0)
    out = np.zeros((len(idx), segments, 2, 3), np.float32)
    ang = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    for r, i in enumerate(idx):
        t = tangent[i]
        n = np.linalg.norm(t)
        t = t / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
        a = np.cross(t, [1.0, 0.0, 0.0] if abs(t[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(t, a)
        ring = mean[i] + float(radius[i]) * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
        out[r, :, 0], out[r, :, 1] = ring[:-1], ring[1:]
    return out.reshape(-1, 2, 3)


def plan_frames(P: Any, wxyz: Any, length: float) -> np.ndarray:
    """Orientation frames (x red, y green, z blue) at the samples: (3K, 2, 3) float32."""
    from control.rotations import quat_to_matrix

    out = []
    for p, q in zip(np.asarray(P, dtype=np.float64), np.asarray(wxyz, dtype=np.float64), strict=True):
        R = quat_to_matrix(q / np.linalg.norm(q))
        out += [(p, p + length * R[:, a]) for a in range(3)]
    return np.array(out, dtype=np.float32).reshape(-1, 2, 3)


def grasp_outlines(P: Any, R: Any, widths: Any) -> np.ndarray:
    """Parallel-jaw outlines (palm bar, two fingers, stem) at each grasp: (4N, 2, 3) float32.

    TCP frame: x = closing direction, z = approach; the fingertips are 2 cm past the TCP.
    """
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    a = np.asarray(widths, dtype=np.float64).reshape(-1) / 2 + 0.008
    n = len(P)
    local = np.zeros((n, OUTLINE_SEGMENTS, 2, 3))
    local[:, 0, 0] = np.stack([-a, 0 * a, np.full(n, -0.05)], axis=1)  # palm bar
    local[:, 0, 1] = np.stack([a, 0 * a, np.full(n, -0.05)], axis=1)
    local[:, 1, 0], local[:, 1, 1] = local[:, 0, 0], local[:, 0, 0] + [0, 0, 0.07]  # left finger
    local[:, 2, 0], local[:, 2, 1] = local[:, 0, 1], local[:, 0, 1] + [0, 0, 0.07]  # right finger
    local[:, 3, 0] = [0, 0, -0.05]  # stem toward the wrist
    local[:, 3, 1] = [0, 0, -0.09]
    world = np.einsum("nij,nsej->nsei", R, local) + P[:, None, None, :]
    return world.reshape(-1, 2, 3).astype(np.float32)
