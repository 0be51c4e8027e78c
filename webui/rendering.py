"""How the 3D view is lit (``RENDERINGS``) and where its camera starts.

Owns the two lightings of a tab's view and the initial viewpoint of every tab. "full": viser's
defaults, the built-in environment map and cascaded shadows from the default lights (shadows are
a depth cue worth having on a GPU). "fast": no environment map and no shadows, a hemisphere fill
light instead; for browsers that render WebGL in software (no GPU: viser then warns "Software
WebGL rendering detected"), where the shadow passes make the page take 20-60 s to warm up and
then draw a few frames a second (bench/bench_page.py measures both). Each tab can switch in its
"View" folder. The initial camera looks at the table from the operator's side (world frame W,
+z up, metres).
"""

from __future__ import annotations

from typing import Final, Literal, get_args

import mujoco
import numpy as np
import viser

from server.errors import ConfigError

from .geoms import GeomDrawing
from .loopsafe import LoopSafety

__all__ = [
    "CAMERA_OFFSET_M",
    "RENDERINGS",
    "Rendering",
    "apply_rendering",
    "check_page_settings",
    "open_page_server",
    "page_url",
    "set_initial_camera",
]

Rendering = Literal["full", "fast"]
RENDERINGS: tuple[Rendering, ...] = get_args(Rendering)
FULL_HDRI: Final = "city"  # viser's built-in default environment map
FILL_SKY_RGB = (255, 255, 255)
FILL_GROUND_RGB = (110, 110, 120)
FILL_INTENSITY = 2.2
CAMERA_OFFSET_M = (-1.1, -0.8, 1.0)  # initial camera position from the table centre, m


def apply_rendering(client: viser.ClientHandle, rendering: Rendering) -> None:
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


def set_initial_camera(server: viser.ViserServer, model: mujoco.MjModel, geoms: list[GeomDrawing]) -> None:
    """Look at the table from the operator's side: behind, beside (the bin's side, -y) and
    above the gripper arm, aimed at the centre of the geom named ``table`` (or of the cell's
    static geoms, ``geoms`` as drawn, when there is none)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    table = next((g for g in range(model.ngeom) if model.geom(g).name == "table"), -1)
    if table >= 0:
        look_at = np.array(data.geom_xpos[table])
    else:
        static = [d.geom_id for d in geoms if d.static and d.kind != "plane"]
        look_at = np.mean(data.geom_xpos[static], axis=0) if static else np.zeros(3)
    server.initial_camera.position = tuple(look_at + np.asarray(CAMERA_OFFSET_M))
    server.initial_camera.look_at = tuple(look_at)
    server.initial_camera.up = (0.0, 0.0, 1.0)


def check_page_settings(rate_hz: float, rendering: str, token: str | None) -> None:
    """A page's start-up settings (``ConsoleUI``, ``ReplayUI``): a frame rate in [1, 120], one of
    :data:`RENDERINGS`, a token that is ``None`` or not empty; else :class:`ConfigError`."""
    if not (1.0 <= rate_hz <= 120.0):
        raise ConfigError(f"rate_hz must be in [1, 120], got {rate_hz}")
    if rendering not in RENDERINGS:
        raise ConfigError(f"rendering must be one of {RENDERINGS}, got {rendering!r}")
    if token is not None and not token:
        raise ConfigError("token must be a non-empty string or None")


def open_page_server(
    host: str, port: int, label: str, model: mujoco.MjModel, geoms: list[GeomDrawing], stall_after_s: float
) -> tuple[viser.ViserServer, LoopSafety]:
    """A page's viser server (``ConsoleUI``, ``ReplayUI``): made loop-safe before anything else
    uses it (``webui.loopsafe``: every buffer's wake-up goes through the loop), themed, +z up,
    first seen from the operator's side."""
    server = viser.ViserServer(host=host, port=port, verbose=False)
    safety = LoopSafety(server, stall_after_s=stall_after_s)
    safety.install()
    server.gui.set_panel_label(label)
    server.gui.configure_theme(
        control_width="large",
        show_logo=False,
        show_share_button=False,
        brand_color=(40, 110, 170),
    )
    server.scene.set_up_direction("+z")
    set_initial_camera(server, model, geoms)
    return server, safety


def page_url(server: viser.ViserServer | None, host: str, port: int) -> str:
    """A page's address, e.g. ``http://127.0.0.1:8080/`` (the server's port once it runs)."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    return f"http://{shown}:{server.get_port() if server is not None else port}/"
