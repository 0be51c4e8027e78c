"""A scripted operator that picks an object and drops it into the bin over the websocket API.

It uses only what a person at the page has: hand poses (the gizmo), the clutch and the gripper
buttons, plus the object poses that the operator sees on screen (from ``state``) and the bin
(the ``regions`` of the connection's ``hello``). Hand motions are minimum-jerk segments; the
hand is the *desired* TCP pose (scale 1, the master is mapped 1:1 into the world frame). Works
in ``lockstep`` sessions (it calls ``step``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from control.min_jerk import min_jerk
from control.rotations import exp_so3, log_so3, matrix_to_quat, quat_to_matrix
from server.client import ConsoleConnection
from study.errors import RegionsMissing

DROP_HEIGHT_M = 0.24  # height of the TCP at the release (z in W, m; the table top is z = 0)


def bin_drop_point(regions: Mapping[str, Any] | None) -> np.ndarray:
    """Where the gripper releases: above the bin's centre at ``DROP_HEIGHT_M`` (3,) m, W.

    ``regions``: the session's wire ``regions`` (``ConsoleConnection.regions``).

    Raises:
        RegionsMissing: ``regions`` is None (a console that does not send them).
    """
    if regions is None:
        raise RegionsMissing("the console sent no 'regions' (the bin) in its hello; docs/protocol.md")
    c = regions["bin"]["center_m"]
    return np.array([float(c[0]), float(c[1]), DROP_HEIGHT_M])


def grasp_orientation(R_home: np.ndarray, object_wxyz: np.ndarray) -> np.ndarray:
    """Top-down grasp: the home orientation turned about z_W to the object's yaw modulo 90°."""
    R_o = quat_to_matrix(object_wxyz)
    yaw = math.atan2(R_o[1, 0], R_o[0, 0])
    yaw = (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R_home


class ScriptedOperator:
    """Drives one lockstep connection; ``ticks_per_command`` ticks between two hand poses."""

    def __init__(self, conn: ConsoleConnection, *, ticks_per_command: int = 10) -> None:
        self.conn = conn
        self.n = ticks_per_command
        self.state = conn.step(1)
        self.p_hand = np.array(self.state["hand"]["position"])
        self.R_hand = quat_to_matrix(np.array(self.state["hand"]["wxyz"]))

    def wait(self, seconds: float) -> dict[str, Any]:
        self.state = self.conn.step(max(1, int(round(seconds * 1000))))
        return self.state

    def move(self, p: np.ndarray, R: np.ndarray | None = None, duration_s: float = 1.0) -> dict[str, Any]:
        p0, R0 = self.p_hand.copy(), self.R_hand.copy()
        R1 = R0 if R is None else R
        w = log_so3(R1 @ R0.T)
        steps = max(1, int(duration_s * 1000 / self.n))
        for k in range(1, steps + 1):
            s = min_jerk(k / steps)
            self.p_hand = p0 + s * (np.asarray(p) - p0)
            self.R_hand = exp_so3(s * w) @ R0
            self.conn.hand_pose(self.p_hand.tolist(), matrix_to_quat(self.R_hand).tolist())
            self.state = self.conn.step(self.n)
        return self.state

    def pick_and_place(self, name: str, log: Callable[[str], None] | None = None) -> dict[str, Any]:
        say = log or (lambda _m: None)
        obj = self.state["objects"][name]
        p_o = np.array(obj["position"])
        R_g = grasp_orientation(self.R_hand, np.array(obj["wxyz"]))
        # grasp point: the object's centre, for a cube 2 cm above its bottom face
        centre = p_o + quat_to_matrix(np.array(obj["wxyz"])) @ np.array([0.0, 0.0, 0.02])
        say(f"approach {name} at {np.round(centre, 3).tolist()}")
        self.conn.gripper(command="open")
        self.move(centre + [0, 0, 0.15], R_g, 2.0)
        self.move(centre + [0, 0, 0.004], None, 1.5)
        self.wait(0.3)
        say("close")
        self.conn.gripper(command="close")
        self.wait(0.6)
        say("lift")
        self.move(centre + [0, 0, 0.18], None, 1.2)
        say("to the bin")
        self.move(bin_drop_point(self.conn.regions), None, 2.0)
        self.wait(0.3)
        say("release")
        self.conn.gripper(command="open")
        return self.wait(1.0)
