"""The browser console: a viser page on one ``server.Session``.

Wiring only (STYLE.md, lesson 9): snapshots in, batched viser updates out; operator input in,
``server.protocol`` messages to ``session.handle`` out.

Conventions (viser's and ours): world frame W, +z up, metres; quaternions (w, x, y, z);
every pose set on a scene node is the world pose of that node (nodes hang under the root).

What the page shows
- the cell: one mesh node per visible MJCF geom (``webui.geoms``), moved every frame from
  ``Snapshot.geom_xpos`` / ``geom_wxyz``; static geoms are placed once;
- the operator's hand as a transform gizmo (one per browser tab); while this tab holds
  control, dragging it sends ``HandPose`` and a ``Ping`` every 100 ms keeps the server's
  200 ms watchdog fed; in the other tabs the gizmo follows ``Snapshot.hand``;
- the virtual master handle M (large axes) and the slave TCP frame S (small axes), a grey
  line from the hand to M (the hand-master spring), and one arrows node with the force parts
  of the constraint cue tau_c (orange) and of the total feedback tau (blue), drawn from S and
  from M at ``FORCE_SCALE_M_PER_N``;
- per tab, on the right: the status (mode, clutch, who controls, e-stop, watchdog hold,
  trial, loop health, sim time; an HTML table with coloured badges) and the controls (take /
  release control, clutch, mode, e-stop, gripper, scene reset, trial); on the left: the four
  bracelet vibration meters and plots of H and of |f|, |f_c| over the last 10 s.
  Controls that the session accepts only from the controlling client are disabled in the
  other tabs; the e-stop is always enabled (anyone may engage it). A refused command shows
  the session's error code and message as a transient notification.

Updates from threads: the update thread, the keep-alive thread and viser's callback threads all
call viser directly; ``webui.loopsafe`` makes that safe (viser 1.1.1 woke its websocket senders
with an ``asyncio.Event`` set from the calling thread, and a sender could miss the wake-up and stop
sending to a tab for good: see that module for the mechanism). The update thread survives any
exception of a frame or of one tab; a tab whose update failed is sent everything afresh next frame.

"Updates stalled": each tab's panel starts with a badge that the update thread re-sends with
every slow refresh (10 Hz). Its "live" and "stalled" faces swap by a CSS animation delayed by
``STALL_AFTER_S``, which restarts whenever the badge's HTML is replaced; so when the tab stops
getting updates, whatever the reason (the server's sender stuck, the update thread stuck, the
network or the socket gone), the browser's own clock turns the badge red and shows a banner over
the view, without a message from the server. The shared scene (no token) has a second one, sent
through the shared buffer: a banner over the view that appears only when the shared scene
stalls. Server side, ``webui.loopsafe.LoopSafety`` notes a connection whose queued messages are
not sent (``ConsoleUI.page_stats``).

Access token: viser 1.1 does not pass the page URL or its query string to the server (the
websocket path arrives as ``/``), so ``?token=`` cannot be checked. When a token is set, a tab
sees an empty scene and a modal asking for the token; the token is remembered in the tab's
browser localStorage. Until then the tab gets no session client, no scene and no controls:
with a token, the cell is drawn per tab (client-scoped nodes) instead of once for all.
"""

from __future__ import annotations

import hmac
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import viser
import viser.uplot
from pydantic import ValidationError

from server import protocol
from server.errors import ConsoleError, NotController

from .geoms import GeomDrawing, drawings
from .history import History
from .loopsafe import LoopSafety

__all__ = [
    "ConsoleUI",
    "FORCE_SCALE_M_PER_N",
    "HEARTBEAT_STYLE_HTML",
    "STALL_AFTER_S",
    "heartbeat_html",
    "mode_names",
    "scene_heartbeat_html",
]

log = logging.getLogger(__name__)

FORCE_SCALE_M_PER_N = 0.01  # arrow length per newton of force, m/N
FORCE_MIN_N = 0.05  # forces below this are not drawn, N
PING_PERIOD_S = 0.1  # keep-alive period while a tab holds control (watchdog: 200 ms)
SLOW_PERIOD_S = 0.1  # status text, plots, the heartbeat badge: ~10 Hz
STALL_AFTER_S = 2.0  # no heartbeat for this long: the page shows "updates stalled"
CAMERA_PERIOD_S = 0.1  # the camera arm's image: 10 Hz to the controlling tab, 2 Hz to watchers
CAMERA_SIZE = (320, 240)
POSE_EPS = 1e-6  # pose change below which a node is not re-sent (m, quaternion units)
TOKEN_KEY = "haptic_console_token"
PANEL_WIDTH_PX = 340
CAMERA_OFFSET_M = (-1.1, -0.8, 1.0)  # initial camera position from the table centre, m

TAU_C_RGB = (255, 140, 0)
TAU_RGB = (30, 140, 255)
TAU_G_RGB = (40, 200, 90)
SPRING_RGB = (150, 150, 150)
GRASP_RGB = (40, 90, 255)  # grasp candidates (seed 001 Fig. 4: blue)
GUIDE_RGB = (230, 30, 30)  # the candidate that drives the guidance (red)
CLOUD_POINT_M = 0.0025
# How the 3D view is lit. "full": viser's defaults, the built-in environment map and cascaded
# shadows from the default lights (shadows are a depth cue worth having on a GPU). "fast": no
# environment map and no shadows, a hemisphere fill light instead; for browsers that render
# WebGL in software (no GPU: viser then warns "Software WebGL rendering detected"), where the
# shadow passes make the page take 20-60 s to warm up and then draw a few frames a second
# (bench/bench_page.py measures both). Each tab can switch in its "View" folder.
RENDERINGS = ("full", "fast")
FULL_HDRI: Final = "city"  # viser's built-in default environment map
FILL_SKY_RGB = (255, 255, 255)
FILL_GROUND_RGB = (110, 110, 120)
FILL_INTENSITY = 2.2


# Plot scales, set once (viser 1.1's plot keeps its x window relative to the data's x span, and
# under a starved browser a changing span or changed options make it drift; so the x data is a
# fixed grid of ages, see History.resampled). y: at least [0, 1], growing with the data.
_PLOT_SCALES: dict[str, Any] = {
    "x": viser.uplot.Scale(time=False, auto=True),
    "y": viser.uplot.Scale(
        auto=True,
        range={"min": {"pad": 0.1, "soft": 0.0, "mode": 2}, "max": {"pad": 0.1, "soft": 1.0, "mode": 2}},
    ),
}


def mode_names() -> tuple[str, ...]:
    """The session modes offered in the mode dropdown (``server.modes.MODE_NAMES``)."""
    try:
        from server.modes import MODE_NAMES
    except ImportError:
        return ("teleop",)
    return tuple(MODE_NAMES) or ("teleop",)


# --------------------------------------------------------------------------- the heartbeat badge

# Both faces of the tab's badge sit in one grid cell (the panel's layout never moves); CSS
# animations delayed by STALL_AFTER_S (fill forwards) hide the live face and show the stalled face
# and a banner over the view once the delay runs out. Replacing a badge's HTML (each heartbeat;
# data-seq makes it differ) makes new elements, whose animations start again: a badge that keeps
# being replaced stays live. The style sheet is its own element, sent once per tab: a style
# element replaced 10 times a second would restyle the whole page each time.
_HB_DELAY = f"0s linear {STALL_AFTER_S:.1f}s forwards"  # an animation that jumps to its end after STALL_AFTER_S
HEARTBEAT_STYLE_HTML = (
    "<style>"
    ".hb{display:grid;font-size:0.85em;font-weight:600}"
    ".hb>span{grid-area:1/1;border-radius:4px;padding:2px 8px;color:white}"
    f".hb-live{{background:#2e8b57;animation:hb-hide {_HB_DELAY}}}"
    f".hb-stalled{{background:#c0392b;visibility:hidden;animation:hb-show {_HB_DELAY}}}"
    ".hb-banner{position:fixed;left:50%;transform:translateX(-50%);z-index:10000;padding:6px 14px;"
    "border-radius:6px;background:#c0392b;color:white;font-weight:700;white-space:nowrap;"
    f"box-shadow:0 2px 10px rgba(0,0,0,.45);visibility:hidden;animation:hb-show {_HB_DELAY}}}"
    "@keyframes hb-hide{to{visibility:hidden}}"
    "@keyframes hb-show{to{visibility:visible}}"
    "</style>"
)


def heartbeat_html(seq: int, rate_hz: float) -> str:
    """A tab's badge: "live" while it keeps being replaced, "updates stalled" (and a banner over
    the view) once STALL_AFTER_S passes without a replacement. ``seq`` makes each differ."""
    return (
        f"<div class='hb hb-tab' data-seq='{seq}'>"
        f"<span class='hb-live'>● updates live · {rate_hz:.0f} frames/s</span>"
        f"<span class='hb-stalled'>⚠ updates stalled: none for over {STALL_AFTER_S:.0f} s</span></div>"
        f"<div class='hb-banner' style='bottom:24px'>⚠ Updates stalled: this page is not live "
        f"(nothing from the server for over {STALL_AFTER_S:.0f} s)</div>"
    )


def scene_heartbeat_html(seq: int) -> str:
    """The shared scene's badge, sent to every tab through the shared buffer: nothing while it
    keeps being replaced, a banner over the view once STALL_AFTER_S passes without one."""
    return (
        f"<div class='hb-shared' data-seq='{seq}'><div class='hb-banner' style='bottom:66px'>"
        f"⚠ Scene updates stalled: the 3D view is not live (none for over {STALL_AFTER_S:.0f} s)</div></div>"
    )


# --------------------------------------------------------------------------- the 3D cell


def _hidden_lines(scene: viser.SceneApi, name: str, colors: Any, thickness_px: float) -> Any:
    """An empty, hidden line-segments node (screen-space thickness); filled when shown."""
    return scene.add_line_segments(
        name,
        points=np.zeros((1, 2, 3), np.float32),
        colors=colors,
        thickness=thickness_px,
        thickness_units="screen",
        visible=False,
    )


class _CellView:
    """The cell's geoms, the M and S frames, the spring line and the cue arrows, in one scope
    (``server.scene`` for every tab, or ``client.scene`` for one tab)."""

    def __init__(
        self,
        scene: viser.SceneApi,
        geoms: list[GeomDrawing],
        snap: Any,
        geom_object: dict[int, str] | None = None,
        on_object_click: Any = None,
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
        self.spring = _hidden_lines(scene, "/spring", SPRING_RGB, 2.0)
        # The merged point cloud of the scan and the grasp candidates as gripper outlines.
        self.cloud = scene.add_point_cloud(
            "/perception/cloud",
            points=np.zeros((1, 3), np.float32),
            colors=(90, 90, 90),
            point_size=CLOUD_POINT_M,
            point_shape="circle",
            visible=False,
        )
        self.grasps = _hidden_lines(scene, "/perception/grasps", GRASP_RGB, 3.0)
        # Mode integral's plan (seed 000 Fig. 6): initial (cyan), current coloured by H, frames
        # along it, control points, final pre-grasp pose (yellow sphere).
        self.plan_initial = _hidden_lines(scene, "/plan/initial", PLAN_INITIAL_RGB, 2.0)
        self.plan_current = _hidden_lines(scene, "/plan/current", (40, 200, 90), 5.0)
        self.plan_frames = _hidden_lines(scene, "/plan/frames", (200, 200, 200), 2.0)
        self.plan_control = scene.add_point_cloud(
            "/plan/control_points",
            points=np.zeros((1, 3), np.float32),
            colors=(235, 235, 235),
            point_size=0.014,
            point_shape="circle",
            visible=False,
        )
        self.plan_final = scene.add_icosphere("/plan/final", radius=0.015, color=(250, 210, 30), visible=False)
        self._plan_key: str | None = None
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
        self._plan_drawn_at = 0.0
        self._arrows_visible = not self._arrows_visible
        self._arrow_colors = np.zeros((0, 3), np.uint8)

    def _update_perception(self, snap: Any) -> None:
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

    def _update_plan(self, snap: Any) -> None:
        plan = getattr(snap, "plan", None)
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

    def _update_objects(self, snap: Any) -> None:
        present = frozenset(snap.objects)
        if present == self._present:
            return
        self._present = present
        for name, nodes in self._object_nodes.items():
            for n in nodes:
                n.visible = name in present

    def update(self, snap: Any, hand_position: Any) -> int:
        """Move what moved; returns the number of geom nodes re-sent."""
        self._update_objects(snap)
        self._update_perception(snap)
        self._update_plan(snap)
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


OUTLINE_SEGMENTS = 4
PLAN_INITIAL_RGB = (0, 220, 230)  # seed 000 Fig. 6: the initial trajectory in cyan
PLAN_OK_RGB = (40, 200, 90)
PLAN_BAD_RGB = (230, 30, 30)
PLAN_H_RED = 1.0  # cost H at which the plan is drawn fully red
PLAN_FRAME_M = 0.03
PLAN_PERIOD_S = 0.2  # the corrector updates the plan at 100 Hz; the page redraws it at 5 Hz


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


# --------------------------------------------------------------------------- one browser tab


@dataclass
class _Tab:
    """The state and GUI handles of one connected, authorised browser tab."""

    client: viser.ClientHandle
    cid: str  # session client id
    view: _CellView | None = None  # client-scoped cell (token mode only)
    gizmo: Any = None
    dragging: bool = False
    holds_control: bool = False
    took_control_at: float = 0.0
    last_ping: float = 0.0
    last_hint: float = 0.0
    mode_user_set_at: float = 0.0
    h: dict[str, Any] = field(default_factory=dict)  # GUI handles
    last_status: str = ""
    last_vib: np.ndarray = field(default_factory=lambda: np.full(4, -1.0))
    flags: dict[str, Any] = field(default_factory=dict)  # last values pushed to the GUI
    lock: threading.RLock = field(default_factory=threading.RLock)  # update thread vs callbacks
    heartbeats: int = 0  # badges sent (see heartbeat_html)

    def invalidate(self) -> None:
        """Forget what was sent to this tab's panel and scene: the next frame sends it all."""
        self.last_status = ""
        self.last_vib = np.full(4, -1.0)
        self.flags = {}
        if self.view is not None:
            self.view.invalidate()


class ConsoleUI:
    """The viser page of one session (see the module docstring).

    ``session`` provides ``connect``, ``disconnect``, ``handle``, ``snapshot``, ``clock``,
    ``id`` and ``scene.mj_model`` (``server/session.py``). ``token``: if set, a tab must enter
    it before it sees or controls anything.
    """

    def __init__(
        self,
        session: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        rate_hz: float = 30.0,
        rendering: str = "full",
    ) -> None:
        if not (1.0 <= rate_hz <= 120.0):
            raise ValueError(f"rate_hz must be in [1, 120], got {rate_hz}")
        if rendering not in RENDERINGS:
            raise ValueError(f"rendering must be one of {RENDERINGS}, got {rendering!r}")
        self._rendering = rendering
        if token is not None and not token:
            raise ValueError("token must be a non-empty string or None")
        self._session = session
        self._host = host
        self._port = port
        self._token = token
        self._period_s = 1.0 / rate_hz
        self._geoms = drawings(session.scene.mj_model)
        self._geom_object = {g: o.name for o in session.scene.objects for g in o.geom_ids}
        self._object_names = tuple(o.name for o in session.scene.objects)
        self._modes = mode_names()
        self._history = History(window_s=10.0)
        self._server: viser.ViserServer | None = None
        self._shared: _CellView | None = None
        self._tabs: dict[int, _Tab] = {}
        self._gone: set[int] = set()  # viser clients that disconnected (an authorisation may lag)
        self._pending: set[int] = set()  # viser clients being authorised
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._frame_s: deque[float] = deque(maxlen=600)  # compute time of the recent frames, s
        self._frame_t: deque[float] = deque(maxlen=120)  # when they started (monotonic), s
        self.frame_errors = 0  # frames (or tabs of a frame) whose update raised
        self._safety: LoopSafety | None = None
        self._scene_heartbeat: Any = None  # the shared scene's badge (no token)
        self._scene_heartbeats = 0
        self._camera: Any = None  # perception.camera.CameraImageSource, made in the update thread
        self._camera_failed = False
        self._camera_t = 0.0
        self.camera_frames = 0

    # ----------------------------------------------------------------------- lifecycle

    @property
    def url(self) -> str:
        """The page's address, e.g. ``http://127.0.0.1:8080/``."""
        port = self._server.get_port() if self._server is not None else self._port
        host = "127.0.0.1" if self._host in ("0.0.0.0", "") else self._host
        return f"http://{host}:{port}/"

    @property
    def running(self) -> bool:
        return self._server is not None

    def start(self) -> None:
        """Start the viser server, the 30 Hz update thread and the keep-alive thread."""
        if self._server is not None:
            return
        self._stop.clear()
        server = viser.ViserServer(host=self._host, port=self._port, verbose=False)
        self._server = server
        # Before anything else uses the server: every buffer's wake-up goes through the loop.
        self._safety = LoopSafety(server, stall_after_s=STALL_AFTER_S)
        self._safety.install()
        server.gui.set_panel_label("Haptic shared-control console")
        server.gui.configure_theme(
            control_width="large",
            show_logo=False,
            show_share_button=False,
            brand_color=(40, 110, 170),
        )
        server.scene.set_up_direction("+z")
        self._set_initial_camera(server)
        snap = self._session.snapshot()
        if self._token is None:
            with server.atomic():
                self._shared = _CellView(server.scene, self._geoms, snap, self._geom_object, self._on_object_click)
            self._scene_heartbeat = server.gui.add_html(scene_heartbeat_html(0), order=-0.5)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        for target, name in ((self._update_loop, "webui-update"), (self._ping_loop, "webui-ping")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads, release the session clients, stop the server."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        with self._lock:
            tabs = list(self._tabs.values())
            self._tabs.clear()
        for tab in tabs:
            self._safe(lambda tab=tab: self._session.disconnect(tab.cid))
        if self._safety is not None:
            self._safety.stop()
            self._safety = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._shared = None
        self._scene_heartbeat = None
        if self._camera is not None:
            self._safe(self._camera.close)
            self._camera = None

    def frame_stats(self) -> dict[str, float]:
        """Compute time of the recent update frames (up to 600): count, mean, p50, p95, p99, max
        in ms; and the update thread's frame rate over its last frames (frames/s)."""
        d = np.array(self._frame_s, dtype=np.float64)
        if not len(d):
            return {
                "frames": 0,
                "mean_ms": 0.0,
                "p50_ms": 0.0,
                "p95_ms": 0.0,
                "p99_ms": 0.0,
                "max_ms": 0.0,
                "rate_hz": 0.0,
            }
        p50, p95, p99 = np.percentile(d, [50, 95, 99]) * 1e3
        return {
            "frames": float(len(d)),
            "mean_ms": float(d.mean() * 1e3),
            "p50_ms": float(p50),
            "p95_ms": float(p95),
            "p99_ms": float(p99),
            "max_ms": float(d.max() * 1e3),
            "rate_hz": self._rate_hz(),
        }

    def page_stats(self) -> dict[str, Any]:
        """The page's health: badges sent, failed frames, and from ``webui.loopsafe``: buffers
        made loop-safe, lost wake-ups repaired, stall episodes and the clients stalled now."""
        safety = self._safety
        with self._lock:
            heartbeats = sum(t.heartbeats for t in self._tabs.values())
        return {
            "heartbeats": heartbeats,
            "scene_heartbeats": self._scene_heartbeats,
            "frame_errors": self.frame_errors,
            "buffers_made_safe": safety.installed if safety else 0,
            "lost_wakeups_repaired": safety.woken if safety else 0,
            "stall_episodes": safety.stalls if safety else 0,
            "stalled_clients": sorted(safety.stalled()) if safety else [],
        }

    def _rate_hz(self) -> float:
        t = list(self._frame_t)
        if len(t) < 2 or t[-1] <= t[0]:
            return 0.0
        return (len(t) - 1) / (t[-1] - t[0])

    def __enter__(self) -> ConsoleUI:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ----------------------------------------------------------------------- camera

    def _set_initial_camera(self, server: viser.ViserServer) -> None:
        """Look at the table from the operator's side: behind, beside (the bin's side, -y) and
        above the gripper arm, aimed at the centre of the geom named ``table`` (or of the cell's
        static geoms when there is none)."""
        import mujoco

        model = self._session.scene.mj_model
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        table = next((g for g in range(model.ngeom) if model.geom(g).name == "table"), -1)
        if table >= 0:
            look_at = np.array(data.geom_xpos[table])
        else:
            static = [d.geom_id for d in self._geoms if d.static and d.kind != "plane"]
            look_at = np.mean(data.geom_xpos[static], axis=0) if static else np.zeros(3)
        server.initial_camera.position = tuple(look_at + np.asarray(CAMERA_OFFSET_M))
        server.initial_camera.look_at = tuple(look_at)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    # ----------------------------------------------------------------------- clients

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._rendering != "full":  # "full" is viser's default: nothing to send
            self._apply_rendering(client, self._rendering)
        if self._token is None:
            self._authorise(client)
            return
        try:
            stored = client.local_storage.get_item(TOKEN_KEY, timeout=3.0)
        except (RuntimeError, TimeoutError):
            stored = None
        if stored is not None and hmac.compare_digest(stored.encode(), self._token.encode()):
            self._authorise(client)
        else:
            self._ask_token(client)

    def _ask_token(self, client: viser.ClientHandle) -> None:
        assert self._token is not None
        with client.gui.add_modal("Access token required") as modal:
            client.gui.add_markdown("This console is protected. Enter the access token printed by the server.")
            text = client.gui.add_text("Token", "")
            button = client.gui.add_button("Enter", icon=viser.Icon.LOCK_OPEN)

        @button.on_click
        def _(event: Any) -> None:
            del event
            given = text.value.strip()
            if hmac.compare_digest(given.encode(), (self._token or "").encode()):
                if modal.closed:  # a double click
                    return
                modal.close()
                client.local_storage.set_item(TOKEN_KEY, given)
                self._authorise(client)
            else:
                self._notify(client, "unauthorized", "Wrong token: ask whoever started the server.")

    def _authorise(self, client: viser.ClientHandle) -> None:
        """Give the tab a session client, its scene (token mode), gizmo and panel; once."""
        vid = client.client_id
        with self._lock:
            if vid in self._tabs or vid in self._pending or vid in self._gone or self._stop.is_set():
                return
            self._pending.add(vid)
        try:
            cid = self._session.connect()
            tab = _Tab(client=client, cid=cid)
            snap = self._session.snapshot()
            with client.atomic():
                if self._token is not None:
                    tab.view = _CellView(client.scene, self._geoms, snap, self._geom_object, self._on_object_click)
                self._build_gizmo(tab, snap)
                self._build_panel(tab)
            with self._lock:
                if vid in self._gone or self._stop.is_set():  # left while being set up
                    self._safe(lambda: self._session.disconnect(cid))
                    return
                self._tabs[vid] = tab
        finally:
            with self._lock:
                self._pending.discard(vid)
        self._refresh_slow(tab, snap)

    def _on_object_click(self, event: Any, name: str) -> None:
        """A click on an object selects it as the target of mode fixed (seed 001 §4.3.1.2)."""
        client = getattr(event, "client", None)
        if client is None:
            return
        with self._lock:
            tab = self._tabs.get(client.client_id)
        if tab is None:
            return
        if self._send(tab, protocol.SelectObject, object=name):
            self._notify(tab.client, "target", f"{name} selected (mode fixed points at it)", "blue", 3.0)
            if "target" in tab.h and name in tab.h["target"].options:
                tab.h["target"].value = name

    def _views(self, tab: _Tab) -> list[_CellView]:
        return [v for v in (tab.view, self._shared) if v is not None]

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            tab = self._tabs.pop(client.client_id, None)
            self._gone.add(client.client_id)
        if tab is not None:
            self._safe(lambda: self._session.disconnect(tab.cid))

    @staticmethod
    def _safe(fn: Any) -> None:
        try:
            fn()
        except Exception:  # noqa: BLE001 - teardown must go on
            log.exception("webui: ignored error during teardown")

    # ----------------------------------------------------------------------- sending

    def _send(self, tab: _Tab, cls: type[protocol.ClientModel], *, quiet: bool = False, **fields: Any) -> bool:
        """Build ``cls(**fields)`` (a ``server.protocol`` message) and pass it to
        ``session.handle``; a refusal is shown in the tab as a transient notification."""
        try:
            try:
                msg = cls(**fields)
            except ValidationError as e:
                raise protocol.errors_to_console_error(e, cls, cls.model_fields["type"].default) from None
            self._session.handle(tab.cid, msg)
        except ConsoleError as e:
            if isinstance(e, NotController):
                tab.holds_control = False
            if not quiet:
                self._notify(tab.client, e.code, e.message)
            return False
        except Exception as e:  # noqa: BLE001 - a bug in the server must not kill the page
            log.exception("webui: session.handle failed")
            if not quiet:
                self._notify(tab.client, "internal", f"{type(e).__name__}: {e}")
            return False
        return True

    @staticmethod
    def _notify(client: viser.ClientHandle, title: str, body: str, color: Any = "red", seconds: float = 5.0) -> None:
        try:
            client.add_notification(title, body, color=color, auto_close_seconds=seconds, with_close_button=True)
        except Exception:  # noqa: BLE001 - the tab may have just closed
            log.debug("webui: notification to a closed tab dropped", exc_info=True)

    def _controls(self, tab: _Tab, snap: Any) -> bool:
        """Whether this tab holds control, from the snapshot and the local take/release."""
        if snap.controller == tab.cid:
            return True
        # The snapshot may lag a just-granted take_control by a tick or a frame.
        return tab.holds_control and time.monotonic() - tab.took_control_at < 0.5

    # ----------------------------------------------------------------------- gizmo

    def _build_gizmo(self, tab: _Tab, snap: Any) -> None:
        gizmo = tab.client.scene.add_transform_controls(
            "/hand",
            scale=0.2,
            line_width=3.0,
            depth_test=False,
            opacity=0.45,
            position=snap.hand.position,
            wxyz=snap.hand.wxyz,
        )
        tab.gizmo = gizmo

        # async: runs on viser's event loop, so the start/update/end events of a drag arrive in
        # order (a plain def runs in a thread pool, where an "update" may overtake the "end").
        # session.handle only takes a lock and queues: it does not block the loop.
        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            tab.dragging = phase != "end"
            snap_now = self._session.snapshot()
            if not self._controls(tab, snap_now):
                # On release, when the gizmo snaps back to the hand (a hint at "start" was seen
                # to get lost while the browser is busy with the drag).
                now = time.monotonic()
                if phase == "end" and now - tab.last_hint > 3.0:
                    tab.last_hint = now
                    self._notify(tab.client, "not in control", "Take control to move the hand.", "yellow", 8.0)
                return
            ok = self._send(
                tab,
                protocol.HandPose,
                quiet=phase == "update",
                position=tuple(float(v) for v in gizmo.position),
                wxyz=tuple(float(v) for v in gizmo.wxyz),
            )
            if ok:
                tab.last_ping = time.monotonic()

    # ----------------------------------------------------------------------- panel

    @staticmethod
    def _apply_rendering(client: viser.ClientHandle, rendering: str) -> None:
        """Light this tab's 3D view the ``rendering`` way (see ``RENDERINGS``)."""
        fast = rendering == "fast"
        scene = client.scene
        scene.configure_default_lights(enabled=True, cast_shadow=not fast)
        scene.configure_environment_map(None if fast else FULL_HDRI)
        scene.add_light_hemisphere(
            "/view/fill",
            sky_color=FILL_SKY_RGB,
            ground_color=FILL_GROUND_RGB,
            intensity=FILL_INTENSITY,
            position=(0.0, 0.0, 1.0),  # three.js lights the hemisphere from its position: +z is the sky
            visible=fast,
        )

    def _build_panel(self, tab: _Tab) -> None:
        gui = tab.client.gui
        h = tab.h
        gui.add_html(HEARTBEAT_STYLE_HTML, order=-2)
        h["heartbeat"] = gui.add_html(heartbeat_html(0, 0.0), order=-1)
        h["status"] = gui.add_html("<div>connecting…</div>", order=0)

        with gui.add_folder("Control", order=1):
            h["take"] = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
            h["release"] = gui.add_button("Release control", icon=viser.Icon.HAND_OFF)
            h["clutch"] = gui.add_checkbox(
                "Clutch", False, hint="Engaged: the hand is decoupled, the slave holds still."
            )
            h["mode"] = gui.add_dropdown("Mode", self._modes, initial_value=self._modes[0])
            h["estop"] = gui.add_button(
                "EMERGENCY STOP",
                color="red",
                icon=viser.Icon.ALERT_OCTAGON,
                hint="Toggle the emergency stop.",
            )

        with gui.add_folder("Gripper", order=2):
            h["open"] = gui.add_button("Open gripper", icon=viser.Icon.ARROWS_HORIZONTAL)
            h["close"] = gui.add_button("Close gripper", icon=viser.Icon.ARROWS_MINIMIZE)
            h["width"] = gui.add_slider("Width (m)", min=0.0, max=0.10, step=0.001, initial_value=0.08)

        with gui.add_folder("Scene & trial", order=3):
            h["reset"] = gui.add_button("Reset scene", icon=viser.Icon.REFRESH)
            h["task"] = gui.add_dropdown("Trial task", ("cube", "all"), initial_value="cube")
            h["trial_start"] = gui.add_button("Start trial", icon=viser.Icon.PLAYER_PLAY)
            h["trial_stop"] = gui.add_button("Stop trial", icon=viser.Icon.PLAYER_STOP)

        with gui.add_folder("Grasps & guidance", order=4):
            h["scan"] = gui.add_button("Rescan the cell", icon=viser.Icon.SCAN)
            h["replan"] = gui.add_button(
                "Re-plan (integral)", icon=viser.Icon.ROUTE, hint="Mode integral: a new plan from the gripper's pose."
            )
            h["target"] = gui.add_dropdown(
                "Target object",
                ("—", *self._object_names),
                initial_value="—",
                hint="The object mode fixed points the approach axis at (or click the object).",
            )
            h["show_guidance"] = gui.add_checkbox(
                "Show guidance",
                True,
                hint="The τ_g arrow and the red guiding candidate (off: as in the paper's study).",
            )
            h["show_grasps"] = gui.add_checkbox("Show candidates", True)
            h["show_cloud"] = gui.add_checkbox("Show point cloud", True)

        with gui.add_folder("View", order=4.5, expand_by_default=False):
            h["fast_render"] = gui.add_checkbox(
                "Fast rendering",
                self._rendering == "fast",
                hint="No shadows and no environment lighting: for a browser without a GPU "
                "(software WebGL), where it draws several times more frames a second.",
            )

        with gui.add_folder("Tuning", order=5, expand_by_default=False):
            self._build_tuning(tab)

        # The cues (meters, plots) in their own panel on the left, the controls on the right.
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH_PX)
        cues = gui.add_panel()
        h["cues_panel"] = cues
        with cues.add_tab("Cues", icon=viser.Icon.ACTIVITY):
            with gui.add_folder("Vibration", order=1):
                h["vib_label"], h["vib"] = [], []
                for i in range(4):
                    h["vib_label"].append(gui.add_html(self._vib_html(i, 0.0)))
                    h["vib"].append(gui.add_progress_bar(0.0, color="teal"))

            with gui.add_folder("Plots (last 10 s)", order=2):
                age = np.linspace(-self._history.window_s, 0.0, 2)
                h["plot_H"] = gui.add_uplot(
                    (age, np.zeros(2)),
                    (
                        viser.uplot.Series(label="t − now (s)"),
                        viser.uplot.Series(label="H", stroke="#c0392b", width=2),
                    ),
                    title="Constraint cost H",
                    scales=_PLOT_SCALES,
                    legend=viser.uplot.Legend(show=True),
                    aspect=2.2,
                )
                h["plot_f"] = gui.add_uplot(
                    (age, np.zeros(2), np.zeros(2), np.zeros(2)),
                    (
                        viser.uplot.Series(label="t − now (s)"),
                        viser.uplot.Series(label="|f| total (N)", stroke="#1e8cff", width=2),
                        viser.uplot.Series(label="|f_c| cue (N)", stroke="#ff8c00", width=2),
                        viser.uplot.Series(label="|f_g| guidance (N)", stroke="#28c85a", width=2),
                    ),
                    title="Feedback force |τ| (force part)",
                    scales=_PLOT_SCALES,
                    legend=viser.uplot.Legend(show=True),
                    aspect=2.2,
                )
        with cues.add_tab("Camera", icon=viser.Icon.CAMERA):
            h["camera"] = gui.add_image(
                np.zeros((CAMERA_SIZE[1], CAMERA_SIZE[0], 3), np.uint8), label="camera arm (a2_camera)", format="jpeg"
            )
            h["camera_info"] = gui.add_html("<div style='font-size:0.8em'>camera: starting…</div>")
        cues.dock_left()
        cues.set_width(PANEL_WIDTH_PX)

        # Callbacks: GUI events with ``client`` None come from programmatic sets: ignore them.
        @h["take"].on_click
        def _(event: Any) -> None:
            if self._send(tab, protocol.TakeControl):
                tab.holds_control = True
                tab.took_control_at = time.monotonic()
                tab.last_ping = 0.0
                snap = self._session.snapshot()
                tab.gizmo.position = snap.hand.position  # start from where the hand is
                tab.gizmo.wxyz = snap.hand.wxyz
                self._refresh_slow(tab, snap)

        @h["release"].on_click
        def _(event: Any) -> None:
            tab.holds_control = False
            self._send(tab, protocol.ReleaseControl)
            self._refresh_slow(tab, self._session.snapshot())

        @h["clutch"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            self._send(tab, protocol.Clutch, engaged=bool(h["clutch"].value))

        @h["mode"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            tab.mode_user_set_at = time.monotonic()
            self._send(tab, protocol.Mode, mode=str(h["mode"].value))

        @h["estop"].on_click
        def _(event: Any) -> None:
            engaged = not bool(self._session.snapshot().estop)
            self._send(tab, protocol.EStop, engaged=engaged)

        @h["open"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Gripper, command="open")

        @h["close"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Gripper, command="close")

        @h["width"].on_update
        def _(event: Any) -> None:
            if event.client is None:
                return
            self._send(tab, protocol.Gripper, width_m=float(h["width"].value))

        @h["reset"].on_click
        def _(event: Any) -> None:
            if self._send(tab, protocol.Reset):
                self._history.clear()

        @h["trial_start"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.TrialStart, task=str(h["task"].value))

        @h["trial_stop"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.TrialStop)

        @h["scan"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.Scan)

        @h["replan"].on_click
        def _(event: Any) -> None:
            self._send(tab, protocol.PlanReset)

        @h["target"].on_update
        def _(event: Any) -> None:
            if event.client is None or h["target"].value == "—":
                return
            self._send(tab, protocol.SelectObject, object=str(h["target"].value))

        @h["fast_render"].on_update
        def _(event: Any) -> None:
            if event.client is not None:
                self._apply_rendering(tab.client, "fast" if h["fast_render"].value else "full")

        for key, attr in (
            ("show_guidance", "show_guidance"),
            ("show_grasps", "show_grasps"),
            ("show_cloud", "show_cloud"),
        ):

            def toggle(event: Any, key: str = key, attr: str = attr) -> None:
                if event.client is None:
                    return
                for view in self._views(tab):
                    setattr(view, attr, bool(h[key].value))

            h[key].on_update(toggle)

    # The tuning folder is derived from the tunables' declarations (server.tuning.TUNABLES): each
    # tunable with a page widget (control.params.PageWidget) gets a slider (numbers; range, step and
    # display scale from the widget: degrees and millimetres are easier to read), a dropdown
    # (choices) or a checkbox (booleans), in declaration order within each group.
    _TUNE_GUI: tuple[str, ...] = ("number", "choice", "bool")  # the order of the groups

    def _build_tuning(self, tab: _Tab) -> None:
        from server.tuning import TUNABLES

        gui = tab.client.gui
        tuning = getattr(self._session, "tuning", None) or {}
        shown = sorted((t for t in TUNABLES.values() if t.page is not None), key=lambda t: self._TUNE_GUI.index(t.kind))
        widgets: dict[str, Any] = {}
        for t in shown:
            assert t.page is not None
            value = tuning.get(t.name, t.default)
            if t.kind == "number":
                lo, hi = t.page_range
                initial = min(max(float(value) * t.page.scale, lo), hi)
                widgets[t.name] = gui.add_slider(t.page.label, min=lo, max=hi, step=t.page.step, initial_value=initial)
            elif t.kind == "choice":
                widgets[t.name] = gui.add_dropdown(t.page.label, t.choices, initial_value=str(value))
            else:
                widgets[t.name] = gui.add_checkbox(t.page.label, bool(value))
        tab.h["tune"] = widgets

        for t in shown:
            assert t.page is not None
            scale = t.page.scale if t.kind == "number" else None

            def changed(
                event: Any,
                name: str = t.name,
                handle: Any = widgets[t.name],
                scale: float | None = scale,
                lo: float = t.lo,
                hi: float = t.hi,
            ) -> None:
                if event.client is None:
                    return
                value: Any = handle.value
                if scale is not None:  # page units -> SI, kept inside the range against the scale's rounding
                    value = min(max(float(value) / scale, lo), hi)
                self._send(tab, protocol.Tune, params={name: value})

            widgets[t.name].on_update(changed)

    @staticmethod
    def _vib_html(i: int, x: float) -> str:
        return (
            f"<div class='vib-label' style='font-size:0.8em;display:flex;justify-content:space-between;"
            f"margin:0 6px -4px 6px'><span>bracelet motor {i + 1}</span><b>{x:.2f}</b></div>"
        )

    def _loop_text(self, snap: Any) -> str:
        """RTF, tick compute p99 and lateness p99 (the cell's own figures), clock; a badge when the
        session's cell is not running (crashed: Reset scene starts a fresh one; paused)."""
        h = snap.health
        text = f"RTF {h.rtf:.2f} · tick p99 {h.tick_p99_s * 1e3:.2f} ms · late p99 {h.late_p99_s * 1e3:.2f} ms"
        status = getattr(self._session, "status", "running")
        if status == "crashed":
            return (
                "<span style='background:#c0392b;color:white;border-radius:4px;padding:1px 6px;"
                "font-weight:600'>CELL CRASHED · Reset scene</span> " + text
            )
        if status == "paused":
            return f"{text} · {snap.clock} · paused"
        return f"{text} · {snap.clock}"

    def _status_html(self, tab: _Tab, snap: Any) -> str:
        you = self._controls(tab, snap)
        control = "you" if you else ("nobody" if snap.controller is None else "another tab")
        tr = snap.trial
        if tr.active:
            trial = f"{tr.task} · {tr.elapsed_s:.1f} s" + (" · started" if tr.started else "")
            if tr.grasped:
                trial += f" · holding {', '.join(tr.grasped)}"
            if tr.in_bin:
                trial += f" · in bin {len(tr.in_bin)}"
        else:
            trial = "idle"

        def badge(text: str, bg: str, fg: str = "white") -> str:
            return (
                f"<span style='background:{bg};color:{fg};border-radius:4px;"
                f"padding:1px 6px;font-weight:600'>{text}</span>"
            )

        rows = [
            ("Mode", badge(snap.mode, "#2c6e9e")),
            (
                "Control",
                badge(control, "#2e8b57" if you else ("#7f8c8d" if control == "nobody" else "#b9770e")),
            ),
            (
                "Clutch",
                badge("engaged · decoupled", "#b9770e") if snap.clutch else badge("released · coupled", "#2e8b57"),
            ),
            ("E-stop", badge("ENGAGED", "#c0392b") if snap.estop else badge("off", "#7f8c8d")),
            ("Watchdog", badge("HOLD", "#c0392b") if snap.watchdog_hold else badge("ok", "#7f8c8d")),
            ("Trial", trial),
            ("Scan", self._perception_text(snap)),
            *([("Plan", self._plan_text(snap))] if getattr(snap, "plan", None) else []),
            ("Gripper", f"{snap.gripper_width_m * 100:.1f} cm"),
            (
                "Loop",
                self._loop_text(snap),
            ),
            ("Sim time", f"<span class='sim-time'>t = {snap.t:.2f} s</span>"),
        ]
        body = "".join(
            f"<tr><td style='padding:1px 8px 1px 0;opacity:0.7'>{k}</td>"
            f"<td class='status-{k.lower().replace(' ', '-')}'>{v}</td></tr>"
            for k, v in rows
        )
        return f"<table style='font-size:0.9em;width:100%'>{body}</table>"

    @staticmethod
    def _plan_text(snap: Any) -> str:
        plan, ms = snap.plan, snap.extras.get("mode") or {}
        H = max(plan.get("H") or [0.0])
        lam = ms.get("lambda") or [0.0, 0.0, 0.0]
        f = ms.get("f") or [0.0, 0.0, 0.0]
        return (
            f"u {float(ms.get('u', 0.0)):.2f} · λ ({', '.join(f'{x:+.2f}' for x in lam)}) · "
            f"|f| {float(np.linalg.norm(f)):.1f} N · future H max {H:.2f}"
        )

    @staticmethod
    def _perception_text(snap: Any) -> str:
        per = snap.perception
        if per is None or per.status == "none":
            return "not scanned (a guided/fixed mode or Rescan starts it)"
        if per.status in ("scanning", "detecting"):
            return f"{per.status} {per.progress * 100:.0f}% · {per.message}"
        if per.status == "failed":
            return f"<span style='color:#c0392b'>failed: {per.message}</span>"
        text = f"{len(per.grasp_p)} candidates"
        if snap.guide_index is not None:
            text += f" · guiding #{snap.guide_index} |f_g| {float(np.linalg.norm(snap.tau_g[:3])):.1f} N"
        if snap.selected_object:
            text += f" · target {snap.selected_object}"
        return text

    # ----------------------------------------------------------------------- per-frame updates

    def _refresh_fast(self, tab: _Tab, snap: Any) -> None:
        """Gizmo follow and vibration meters (every frame)."""
        with tab.lock:
            self._refresh_fast_locked(tab, snap)

    def _refresh_fast_locked(self, tab: _Tab, snap: Any) -> None:
        if tab.gizmo is not None and not tab.dragging:
            if (
                np.abs(np.asarray(tab.gizmo.position) - snap.hand.position).max() > POSE_EPS
                or np.abs(np.asarray(tab.gizmo.wxyz) - snap.hand.wxyz).max() > POSE_EPS
            ):
                tab.gizmo.position = snap.hand.position
                tab.gizmo.wxyz = snap.hand.wxyz
        vib = np.clip(np.asarray(snap.vibration, dtype=np.float64), 0.0, 1.0)
        if np.abs(vib - tab.last_vib).max() >= 0.01:
            for i, x in enumerate(vib):
                if abs(x - tab.last_vib[i]) >= 0.01:
                    tab.h["vib"][i].value = float(round(100.0 * x, 1))
                    tab.h["vib_label"][i].content = self._vib_html(i, float(x))
            tab.last_vib = vib

    def _refresh_slow(self, tab: _Tab, snap: Any) -> None:
        """Status, enabled states, mode dropdown and plots (~10 Hz)."""
        with tab.lock:
            self._refresh_slow_locked(tab, snap)

    def _refresh_slow_locked(self, tab: _Tab, snap: Any) -> None:
        h = tab.h
        if not h:
            return
        you = self._controls(tab, snap)
        if snap.controller is not None and snap.controller != tab.cid:
            tab.holds_control = False
        status = self._status_html(tab, snap)
        if status != tab.last_status:
            h["status"].content = status
            tab.last_status = status
        flags = {
            "you": you,
            "estop": bool(snap.estop),
            "clutch": bool(snap.clutch),
            "mode": snap.mode,
        }
        old = tab.flags
        tab.flags = {}  # until all of them are applied (a failure half way re-sends them all)
        if old.get("you") != you:
            h["take"].disabled = you
            h["release"].disabled = not you
            h["clutch"].disabled = not you
            h["open"].disabled = not you
            h["close"].disabled = not you
            h["width"].disabled = not you
            h["mode"].disabled = not you
            h["reset"].disabled = not you
            h["trial_start"].disabled = not you
            h["trial_stop"].disabled = not you
            h["scan"].disabled = not you
            h["replan"].disabled = not you
            h["target"].disabled = not you
            for handle in h.get("tune", {}).values():
                handle.disabled = not you
            if tab.gizmo is not None:
                tab.gizmo.opacity = 1.0 if you else 0.45
        if old.get("estop") != flags["estop"]:
            h["estop"].label = "RELEASE E-STOP" if snap.estop else "EMERGENCY STOP"
        if old.get("clutch") != flags["clutch"] and h["clutch"].value != snap.clutch:
            h["clutch"].value = bool(snap.clutch)
        if h["mode"].value != snap.mode and snap.mode in self._modes and time.monotonic() - tab.mode_user_set_at > 1.0:
            h["mode"].value = snap.mode
        tab.flags = flags

        age, H, f, f_c, f_g = self._history.resampled()
        h["plot_H"].data = (age, H)
        h["plot_f"].data = (age, f, f_c, f_g)
        # Last: a badge that arrives says that the whole refresh before it did.
        tab.heartbeats += 1
        h["heartbeat"].content = heartbeat_html(tab.heartbeats, self._rate_hz())

    def _update_loop(self) -> None:
        """The update thread: a frame every period. Nothing that a frame raises ends it (an
        error is logged once per kind every 10 s); only ``stop()`` does."""
        next_t = time.monotonic()
        last_slow = 0.0
        errors: dict[str, float] = {}  # "Type: message" -> when last logged
        while not self._stop.is_set():
            t_start = time.monotonic()
            t0 = time.perf_counter()
            slow = t_start - last_slow >= SLOW_PERIOD_S
            try:
                snap = self._session.snapshot()
                self._frame(snap, slow=slow, errors=errors)
            except BaseException as e:  # noqa: B036 - the page's only update thread: it must go on
                self.frame_errors += 1
                self._log_frame_error(errors, e, "webui: frame update failed")
                with self._lock:
                    tabs = list(self._tabs.values())
                for tab in tabs:
                    tab.invalidate()
                if self._shared is not None:
                    self._shared.invalidate()
            self._frame_s.append(time.perf_counter() - t0)
            self._frame_t.append(t_start)
            if slow:
                last_slow = t_start
            next_t += self._period_s
            delay = next_t - time.monotonic()
            if delay < -self._period_s:  # fell behind: do not try to catch up
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    @staticmethod
    def _log_frame_error(errors: dict[str, float], e: BaseException, what: str) -> None:
        key = f"{type(e).__name__}: {e}"
        now = time.monotonic()
        if now - errors.get(key, -1e9) > 10.0:
            errors[key] = now
            log.error(what, exc_info=e)

    def _frame(self, snap: Any, *, slow: bool, errors: dict[str, float] | None = None) -> None:
        """One frame: the shared scene, then each tab on its own (one tab's failure is logged,
        that tab is sent everything afresh next frame, and the other tabs are updated)."""
        server = self._server
        if server is None:
            return
        self._history.push(snap)
        with self._lock:
            tabs = list(self._tabs.values())
        controller_tab = next((t for t in tabs if t.cid == snap.controller), None)
        hand = snap.hand.position
        if controller_tab is not None and controller_tab.dragging:
            hand = controller_tab.gizmo.position  # the live hand, ahead of the snapshot
        if self._shared is not None:
            with server.atomic():
                self._shared.update(snap, hand)
                if slow and self._scene_heartbeat is not None:
                    self._scene_heartbeats += 1
                    self._scene_heartbeat.content = scene_heartbeat_html(self._scene_heartbeats)
        image = self._camera_image(snap, bool(tabs))
        live = server.get_clients()
        for tab in tabs:
            if tab.client.client_id not in live:  # closed, its disconnect callback not yet run
                continue
            try:
                self._frame_tab(tab, snap, hand, image, slow=slow)
            except Exception as e:  # noqa: BLE001 - one tab must not stop the others
                self.frame_errors += 1
                self._log_frame_error(errors if errors is not None else {}, e, "webui: update of a tab failed")
                tab.invalidate()

    def _frame_tab(self, tab: _Tab, snap: Any, hand: Any, image: Any, *, slow: bool) -> None:
        with tab.client.atomic():
            if tab.view is not None:
                tab.view.update(snap, hand)
            self._refresh_fast(tab, snap)
            if slow:
                self._refresh_slow(tab, snap)
            # 10 Hz to the tab in control; tabs that only watch get every 5th image (2 Hz),
            # so that several open tabs do not each decode and upload 10 images a second
            watcher = tab.cid != snap.controller
            if image is not None and "camera" in tab.h and not (watcher and self.camera_frames % 5):
                tab.h["camera"].image = image
                cam = snap.extras.get("camera") or {}
                tab.h["camera_info"].content = (
                    f"<div style='font-size:0.8em'>{self._camera.backend} · target {cam.get('target')} · "
                    f"{'both in view' if cam.get('in_view') else 'recentring'}</div>"
                )

    def _camera_image(self, snap: Any, wanted: bool) -> Any:
        """Arm 2's camera image at 10 Hz (MuJoCo EGL, or the projected drawing without GL)."""
        now = time.monotonic()
        if not wanted or self._camera_failed or snap.qpos is None or now - self._camera_t < CAMERA_PERIOD_S:
            return None
        self._camera_t = now
        try:
            if self._camera is None:
                from perception.camera import CameraImageSource

                self._camera = CameraImageSource(self._session.scene, *CAMERA_SIZE)
            img = self._camera.render_qpos(np.asarray(snap.qpos))
        except Exception:  # noqa: BLE001 - no camera image is no reason to stop the page
            log.exception("webui: camera image unavailable")
            self._camera_failed = True
            return None
        self.camera_frames += 1
        return img

    def _ping_loop(self) -> None:
        """The keep-alive thread: a ``Ping`` every PING_PERIOD_S from the tab in control (the
        session's 200 ms watchdog). Survives any exception, like the update thread."""
        errors: dict[str, float] = {}
        while not self._stop.wait(PING_PERIOD_S / 2):
            try:
                now = time.monotonic()
                with self._lock:
                    tabs = list(self._tabs.values())
                snap = self._session.snapshot()
                for tab in tabs:
                    if self._controls(tab, snap) and now - tab.last_ping >= PING_PERIOD_S:
                        tab.last_ping = now
                        self._send(tab, protocol.Ping, quiet=True)
            except BaseException as e:  # noqa: B036 - the watchdog's feed must go on
                self._log_frame_error(errors, e, "webui: keep-alive failed")
