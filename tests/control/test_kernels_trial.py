"""The trial's compiled kernels agree with their numpy references (random and hostile inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from control import kernels
from control.rotations import exp_so3, log_so3


def _ref(p: np.ndarray, R: np.ndarray, p0: np.ndarray, R0: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(p - p0)), float(np.linalg.norm(log_so3(R @ R0.T)))


def test_pose_distance_random() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        p, p0 = rng.normal(size=3), rng.normal(size=3)
        R, R0 = exp_so3(rng.normal(size=3)), exp_so3(rng.normal(size=3))
        assert kernels.pose_distance(p, R, p0, R0) == pytest.approx(_ref(p, R, p0, R0), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize(
    "rotvec",
    [np.zeros(3), [1e-13, 0, 0], [np.pi, 0, 0], [0, np.pi - 1e-9, 0], [np.pi / np.sqrt(3)] * 3, [0, 0, 1e-7]],
)
def test_pose_distance_hostile(rotvec: list[float]) -> None:
    R0 = exp_so3([0.3, -0.2, 0.1])
    R = exp_so3(rotvec) @ R0
    p = np.array([1.0, 2.0, 3.0])
    d, th = kernels.pose_distance(p, R, p, R0)
    assert d == 0.0
    assert th == pytest.approx(float(np.linalg.norm(rotvec)), abs=1e-7)
    assert th == pytest.approx(_ref(p, R, p, R0)[1], abs=1e-7)


def test_object_states_with_no_contacts_and_no_objects() -> None:
    empty = np.zeros((0, 2), np.int32)
    none = np.zeros(0, np.int64)
    pos = np.zeros((3, 3))
    out = kernels.object_states(empty, none, none, pos, pos, none, np.zeros(3), np.eye(3), np.ones(3))
    assert out == 0
    # one object (body 1) at the bin centre, no contacts: in the bin; one finger only: not held
    owner = np.array([-1, 0, -1], np.int64)
    finger = np.array([1, 0, 2], np.int64)
    bodies = np.array([1], np.int64)
    one = np.array([[0, 1]], np.int32)
    bits = kernels.object_states(one, owner, finger, pos, pos, bodies, np.zeros(3), np.eye(3), np.ones(3))
    assert bits == kernels.IN_BIN
    both = np.array([[0, 1], [1, 2]], np.int32)
    lifted = pos.copy()
    lifted[1, 2] = 0.5
    bits = kernels.object_states(both, owner, finger, lifted, lifted, bodies, np.zeros(3), np.eye(3), np.ones(3))
    assert bits == kernels.HELD | kernels.LIFTED
    # a second object (body 2, owning geom 3) in the bin: its bits are the next three
    owner2 = np.array([-1, 0, -1, 1], np.int64)
    finger2 = np.array([1, 0, 2, 0], np.int64)
    bits = kernels.object_states(
        both, owner2, finger2, lifted, lifted, np.array([1, 2], np.int64), np.zeros(3), np.eye(3), np.ones(3)
    )
    assert bits == (kernels.HELD | kernels.LIFTED) | (kernels.IN_BIN << kernels.STATE_BITS)


def test_arm_collides_on_hand_built_contacts() -> None:
    # geoms: 0 table (env), 1 arm link, 2 left finger, 3 object 0 (a target), 4 object 1 (not one)
    arm = np.array([0, 1, 1, 0, 0], np.int64)
    env = np.array([1, 0, 0, 0, 0], np.int64)
    owner = np.array([-1, -1, -1, 0, 1], np.int64)
    finger = np.array([0, 0, 1, 0, 0], np.int64)

    def hit(*pairs: tuple[int, int]) -> bool:
        geom = np.array(pairs, np.int32).reshape(-1, 2)
        return bool(kernels.arm_collides(geom, arm, env, owner, finger, 0b01))

    assert not hit()
    assert hit((0, 1)) and hit((2, 0))  # a link or a finger on the table, either order
    assert not hit((2, 3))  # a finger on the target: a grasp, not a collision
    assert hit((4, 2))  # a finger on another object
    assert hit((1, 3))  # a link on any object
    assert not hit((3, 4)) and not hit((0, 3))  # objects touching each other or the table
