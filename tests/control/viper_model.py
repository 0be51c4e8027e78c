"""A Pinocchio model of the Adept Viper s850 built from its URDF joint-origin table.

Source: ``shared/notes/references.md`` §1 (URDF joint origins after ViSP, q equal to ViSP's q).
Six revolute-Z joints; the flange is at d6 = 0.080 m along the last joint's z axis and the TCP
frame a further ``TCP_OFFSET_M`` along z. Used by the control tests and the benchmark only; the
console's own model comes from ``scenes/`` (one MJCF for MuJoCo and Pinocchio).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

D6_M = 0.080
TCP_OFFSET_M = 0.15

#: (xyz m, rpy rad) of joint i's frame in its parent joint's frame.
JOINT_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.335), (0.0, 0.0, 0.0)),
    ((0.075, 0.0, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.365, 0.0, 0.0), (0.0, 0.0, -math.pi)),
    ((0.09, 0.405, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, math.pi)),
)

Q_MIN_DEG = (-170.0, -190.0, -29.0, -190.0, -120.0, -360.0)
Q_MAX_DEG = (170.0, 45.0, 256.0, 190.0, 120.0, 360.0)
Q_REST_DEG = (0.0, -90.0, 180.0, 0.0, 90.0, 0.0)


def build_viper() -> tuple[pin.Model, int, int]:
    """Return (model, flange_frame_id, tcp_frame_id) of a Viper s850 (nq = nv = 6)."""
    model = pin.Model()
    model.name = "viper_s850"
    parent = 0
    for i, (xyz, rpy) in enumerate(JOINT_ORIGINS):
        placement = pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i + 1}")
        inertia = pin.Inertia(1.0, np.zeros(3), np.eye(3) * 0.01)
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    flange = pin.SE3(np.eye(3), np.array([0.0, 0.0, D6_M]))
    tcp = pin.SE3(np.eye(3), np.array([0.0, 0.0, D6_M + TCP_OFFSET_M]))
    flange_id = model.addFrame(pin.Frame("flange", parent, flange, pin.FrameType.OP_FRAME))
    tcp_id = model.addFrame(pin.Frame("tcp", parent, tcp, pin.FrameType.OP_FRAME))
    model.lowerPositionLimit = np.deg2rad(np.array(Q_MIN_DEG))
    model.upperPositionLimit = np.deg2rad(np.array(Q_MAX_DEG))
    return model, flange_id, tcp_id


def visp_fMe(q: np.ndarray) -> np.ndarray:
    """Flange pose (4, 4) from ViSP's standard DH table (references.md §1), for cross-checks."""
    table = (
        (0.075, 0.335, -math.pi / 2, q[0]),
        (0.365, 0.0, 0.0, q[1]),
        (0.090, 0.0, -math.pi / 2, q[2] - math.pi),
        (0.0, 0.405, math.pi / 2, q[3]),
        (0.0, 0.0, -math.pi / 2, q[4]),
        (0.0, 0.0, 0.0, q[5] - math.pi),
        (0.0, D6_M, 0.0, 0.0),
    )
    T = np.eye(4)
    for a, d, alpha, theta in table:
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        A = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    return T
