"""Tests of the GPD-style grasp detector and the seed 001 §3.1 filter (perception/grasps.py and the
modules it composes: grasp_params.py, grasp_set.py, segmentation.py, grasp_detection.py).

Clouds are built here from exact geometry (box faces and spheres with outward normals, a table
patch, a little noise), the way a merged scan of the cell would look, so that these tests do not
depend on ``perception.scan``. The last test measures grasp success in MuJoCo physics: every
candidate on the default scene is executed (joint-space move to the pre-grasp, IK along the
approach axis, close, lift 10 cm) and must lift its object by friction.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import scenes
from control import constraints
from control.ik import solve_ik
from perception.errors import GraspError
from perception.grasp_detection import detect_grasps
from perception.grasp_params import GraspParams, HandGeometry
from perception.grasp_set import GraspSet, grasp_distance
from perception.grasps import filter_grasps, grasp_candidates
from perception.segmentation import cluster_objects, segment_table, workspace_crop

FloatArray = np.ndarray
HAND = HandGeometry()
SPACING_M = 0.0035


# --------------------------------------------------------------------------------------------
# Cloud builders (true geometry with outward normals)
# --------------------------------------------------------------------------------------------
def box_surface(
    centre: FloatArray, R: FloatArray, half: FloatArray, spacing: float = SPACING_M
) -> tuple[FloatArray, FloatArray]:
    """Points (M, 3) on a grid over the 6 faces of a box and their outward normals (M, 3)."""
    pts, nrm = [], []
    for ax in range(3):
        u, v = (a for a in range(3) if a != ax)
        nu = max(math.ceil(2 * half[u] / spacing), 1)
        nv = max(math.ceil(2 * half[v] / spacing), 1)
        gu = (np.arange(nu) + 0.5) / nu * 2 * half[u] - half[u]
        gv = (np.arange(nv) + 0.5) / nv * 2 * half[v] - half[v]
        U, V = np.meshgrid(gu, gv, indexing="ij")
        for sign in (-1.0, 1.0):
            loc = np.zeros((U.size, 3))
            loc[:, u], loc[:, v], loc[:, ax] = U.ravel(), V.ravel(), sign * half[ax]
            n = np.zeros(3)
            n[ax] = sign
            pts.append(loc @ R.T + centre)
            nrm.append(np.tile(R @ n, (U.size, 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def sphere_surface(centre: FloatArray, radius: float, spacing: float = SPACING_M) -> tuple[FloatArray, FloatArray]:
    """Fibonacci-lattice points (M, 3) on a sphere and their outward normals."""
    n = int(4 * math.pi * radius**2 / spacing**2)
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = math.pi * (1 + 5**0.5) * k
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return centre + radius * d, d


def table_patch(
    x0: float, x1: float, y0: float, y1: float, spacing: float = SPACING_M
) -> tuple[FloatArray, FloatArray]:
    """Grid points (M, 3) on the plane z = 0 with normals +z."""
    X, Y = np.meshgrid(np.arange(x0, x1, spacing), np.arange(y0, y1, spacing), indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    return P, np.tile([0.0, 0.0, 1.0], (len(P), 1))


def merge(
    parts: Sequence[tuple[FloatArray, FloatArray]],
    solids: Sequence[tuple[FloatArray, FloatArray, FloatArray]] = (),
    *,
    noise_m: float = 0.0005,
    normal_noise: float = 0.03,
    seed: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """Concatenate surface parts, drop points hidden inside/under the boxes ``solids`` (centre, R,
    half) other than their own (contact faces, bottoms on the table), add noise."""
    rng = np.random.default_rng(seed)
    P = np.concatenate([p for p, _ in parts])
    N = np.concatenate([n for _, n in parts])
    owner = np.concatenate([np.full(len(p), i) for i, (p, _) in enumerate(parts)])
    keep = np.ones(len(P), dtype=bool)
    for j, (c, R, h) in enumerate(solids):
        loc = (P - c) @ R
        keep &= ~(np.all(np.abs(loc) <= h + 0.0012, axis=1) & (owner != j))
    P, N = P[keep], N[keep]
    P = P + rng.normal(0.0, noise_m, P.shape)
    N = N + rng.normal(0.0, normal_noise, N.shape)
    return P, N / np.linalg.norm(N, axis=1, keepdims=True)


def yaw(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def scene_cloud(
    scene: scenes.Scene, data: mujoco.MjData, seed: int = 0, spacing: float = SPACING_M
) -> tuple[FloatArray, FloatArray]:
    """A merged-scan-like cloud of the objects (true MuJoCo box geoms) on a table patch, points
    every ``spacing`` m (as a voxel-downsampled merged scan), 0.5 mm and 1.7° of noise."""
    mj = scene.mj_model
    solids = []
    for o in scene.objects:
        for g in o.geom_ids:
            assert mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            solids.append((data.geom_xpos[g].copy(), data.geom_xmat[g].reshape(3, 3).copy(), mj.geom_size[g].copy()))
    parts = [box_surface(c, R, h, spacing) for c, R, h in solids]
    parts.append(table_patch(0.30, 0.95, -0.50, 0.40, spacing))
    return merge(parts, solids, seed=seed)


def box_on_table(
    centre_xy: tuple[float, float], half: tuple[float, float, float], yaw_rad: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    c = np.array([centre_xy[0], centre_xy[1], half[2] + 0.0005])
    return c, yaw(yaw_rad), np.array(half)


# --------------------------------------------------------------------------------------------
# Helpers on candidates
# --------------------------------------------------------------------------------------------
def hand_boxes(hand: HandGeometry, opening: float) -> list[tuple[FloatArray, FloatArray]]:
    """(centre, half) in the TCP frame of both fingers at ``opening`` and of the palm slab."""
    h, fw, L, tip = 0.5 * opening, hand.finger_width_m, hand.finger_length_m, hand.tip_offset_m
    fh = np.array([0.5 * fw, 0.5 * hand.finger_breadth_m, 0.5 * L])
    return [
        (np.array([-h - 0.5 * fw, 0.0, tip - 0.5 * L]), fh),
        (np.array([h + 0.5 * fw, 0.0, tip - 0.5 * L]), fh),
        (np.array([0.0, 0.0, tip - L - 0.03]), np.array([hand.palm_half_width_m, hand.palm_half_breadth_m, 0.03])),
    ]


def points_in_hand(P: FloatArray, p: FloatArray, R: FloatArray, hand: HandGeometry, opening: float) -> int:
    loc = (P - p) @ R
    return int(sum(np.all(np.abs(loc - c) < h, axis=1).sum() for c, h in hand_boxes(hand, opening)))


def lowest_hand_point_z(p: FloatArray, R: FloatArray, hand: HandGeometry) -> float:
    low = math.inf
    for c, h in hand_boxes(hand, hand.max_opening_m):
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
        low = min(low, float(np.min((corners @ R.T + p)[:, 2])))
    return low


def object_of(scene: scenes.Scene, data: mujoco.MjData, p: FloatArray) -> scenes.SceneObject:
    """The object whose geometry is nearest to the point ``p`` (signed box distance)."""
    best, best_d = scene.objects[0], math.inf
    for o in scene.objects:
        for g in o.geom_ids:
            loc = (p - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)
            q = np.abs(loc) - scene.mj_model.geom_size[g]
            d = float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))
            if d < best_d:
                best, best_d = o, d
    return best


# --------------------------------------------------------------------------------------------
# Unit tests on simple shapes
# --------------------------------------------------------------------------------------------
def test_hand_geometry_from_the_scene_gripper() -> None:
    scene = scenes.load()
    hand = HandGeometry.from_scene(scene)
    assert hand.finger_width_m == pytest.approx(0.012)
    assert hand.finger_breadth_m == pytest.approx(0.024)
    assert hand.finger_length_m == pytest.approx(0.07)
    assert hand.tip_offset_m == pytest.approx(0.02)  # fingertips 2 cm beyond the TCP
    assert hand.max_opening_m == pytest.approx(0.10)
    assert hand.palm_half_width_m == pytest.approx(0.06)
    assert hand.palm_half_breadth_m >= 0.035  # palm, camera and wrist


def test_box_gives_antipodal_grasps_across_opposite_faces() -> None:
    c, R, half = box_on_table((0.55, 0.05), (0.025, 0.015, 0.02), math.radians(30))
    P, N = merge([box_surface(c, R, half), table_patch(0.4, 0.7, -0.1, 0.2)], [(c, R, half)])
    raw = detect_grasps(P, N, HAND)
    assert len(raw) >= 5
    assert set(raw.cluster.tolist()) == {0}
    faces = R[:, :2].T  # the box's horizontal face normals (x: 5 cm, y: 3 cm)
    sizes = 2 * half[:2]
    across = np.zeros(2, dtype=int)
    for p, Rg, w in zip(raw.positions, raw.rotations, raw.widths_m, strict=True):
        closing = Rg[:, 0]
        cos = np.abs(faces @ closing)
        k = int(np.argmax(cos))
        angle = math.acos(min(cos[k], 1.0))
        assert angle < math.radians(25), "closing direction along a face normal"
        # the width is the extent along the closing axis: the box size when aligned
        if angle < math.radians(5):
            assert abs(w - sizes[k]) < 0.004, (w, sizes[k])
        else:
            assert sizes[k] - 0.002 < w < sizes[k] / math.cos(angle) + 0.01, (w, sizes[k], angle)
        across[k] += 1
        # the box centre is between the fingers (TCP frame), the fingers over the box, the
        # approach from above
        off = (c - p) @ Rg
        assert abs(off[0]) < (0.006 if angle < math.radians(5) else 0.02), off
        assert abs(off[1]) < half[1 - k] + 0.003, off
        assert Rg[2, 2] < -math.cos(math.radians(46))
        assert lowest_hand_point_z(p, Rg, HAND) >= 0.005
    assert across.min() >= 1, "grasps across both pairs of faces"
    assert np.all(np.diff(raw.scores) <= 0) and np.all((raw.scores >= 0) & (raw.scores <= 1))
    # right-handed frames
    np.testing.assert_allclose(np.linalg.det(raw.rotations), 1.0, atol=1e-9)


def test_sphere_gives_grasps_around_it() -> None:
    centre, r = np.array([0.5, 0.0, 0.2]), 0.03
    P, N = merge([sphere_surface(centre, r)], seed=1)
    raw = detect_grasps(P, N, HAND, GraspParams(detect_table=False, num_samples=100))
    assert len(raw) >= 8
    yaws = []
    for p, Rg, w in zip(raw.positions, raw.rotations, raw.widths_m, strict=True):
        x = Rg[:, 0]
        off = (centre - p) @ Rg  # the centre in the TCP frame
        # between the fingers: centred along the closing axis and the finger breadth, within
        # the finger length along the approach
        assert abs(off[0]) < 0.004 and abs(off[1]) < 0.006, off
        assert HAND.tip_offset_m - HAND.finger_length_m < off[2] < HAND.tip_offset_m
        assert abs(w - 2 * r) < 0.006
        yaws.append(math.atan2(x[1], x[0]) % math.pi)
    # closing directions spread around the sphere (axial angles modulo π)
    hist = np.histogram(yaws, bins=6, range=(0, math.pi))[0]
    assert np.count_nonzero(hist) >= 4


def test_half_grasps_when_one_side_was_not_seen() -> None:
    # 4 cm across x, 12 cm along y (wider than the opening): only x can be grasped, and the
    # scan missed the −x face; GPD's HALF candidates (one antipodal side) are the fallback
    c, R, half = box_on_table((0.55, 0.0), (0.02, 0.06, 0.02), 0.0)
    P, N = box_surface(c, R, half)
    seen = ~((N[:, 0] < -0.9) & (P[:, 0] < c[0] - 0.019))
    P, N = merge([(P[seen], N[seen]), table_patch(0.45, 0.65, -0.1, 0.1)], [(c, R, half)])
    raw = detect_grasps(P, N, HAND, GraspParams(num_samples=100))
    assert len(raw) >= 1
    for Rg, w in zip(raw.rotations, raw.widths_m, strict=True):
        assert abs(Rg[0, 0]) > math.cos(math.radians(20)) and abs(w - 0.04) < 0.006
    assert np.all(raw.scores <= 0.5 + 1e-9)  # HALF scores are halved
    assert len(detect_grasps(P, N, HAND, GraspParams(num_samples=100, half_grasps=False))) == 0


def test_table_plane_removal() -> None:
    c, R, half = box_on_table((0.55, 0.0), (0.02, 0.02, 0.03), 0.3)
    table = table_patch(0.4, 0.7, -0.15, 0.15)
    P, _ = merge([box_surface(c, R, half), table], [(c, R, half)])
    plane = segment_table(P)
    assert plane is not None
    np.testing.assert_allclose(plane.normal, [0, 0, 1], atol=0.01)
    assert abs(plane.offset_m) < 0.001
    height = P @ plane.normal + plane.offset_m
    assert np.all(plane.inliers == (np.abs(height) < GraspParams().table_threshold_m))
    table_like = np.abs(P[:, 2]) < 0.002
    assert plane.inliers[table_like].mean() > 0.99
    assert not np.any(plane.inliers & (P[:, 2] > 0.006))
    # a box alone has no table; a steep plane is no table
    Pb, _ = box_surface(c, R, half)
    assert segment_table(Pb) is None
    tilt = pin.rpy.rpyToMatrix(0.5, 0.0, 0.0)
    assert segment_table(table[0] @ tilt.T) is None
    # the table cloud does not become an object: one cluster, and no grasp touches the table
    raw = detect_grasps(*merge([box_surface(c, R, half), table], [(c, R, half)]), HAND, GraspParams(num_samples=40))
    assert len(raw) > 0 and len(raw.cluster_centroids) == 1


def test_clusters_split_separate_objects() -> None:
    a = box_surface(np.array([0.5, 0.0, 0.02]), np.eye(3), np.array([0.02, 0.02, 0.02]))[0]
    b = box_surface(np.array([0.6, 0.0, 0.02]), np.eye(3), np.array([0.02, 0.02, 0.02]))[0]
    speck = np.array([[0.55, 0.1, 0.02]])
    labels = cluster_objects(np.concatenate([a, b, speck]))
    assert set(labels[: len(a)].tolist()) == {0} or set(labels[: len(a)].tolist()) == {1}
    assert len(set(labels[: len(a)].tolist()) | set(labels[len(a) : len(a) + len(b)].tolist())) == 2
    assert labels[-1] == -1  # noise


def test_hands_that_would_penetrate_the_cloud_are_rejected() -> None:
    # box A with a taller box B 1.5 cm beside it: no finger fits in the gap (1.2 cm + margins)
    ca, Ra, ha = box_on_table((0.55, 0.0), (0.02, 0.02, 0.02), 0.0)
    cb, Rb, hb = box_on_table((0.55 + 0.02 + 0.015 + 0.02, 0.0), (0.02, 0.04, 0.04), 0.0)
    solids = [(ca, Ra, ha), (cb, Rb, hb)]
    P, N = merge([box_surface(ca, Ra, ha), box_surface(cb, Rb, hb), table_patch(0.45, 0.7, -0.12, 0.12)], solids)
    raw = detect_grasps(P, N, HAND, GraspParams(num_samples=120))
    assert len(raw) > 0
    obj = P[P[:, 2] > 0.004]
    on_a = 0
    for p, Rg in zip(raw.positions, raw.rotations, strict=True):
        # no cloud point inside the open fingers or the palm
        assert points_in_hand(obj, p, Rg, HAND, HAND.max_opening_m) == 0
        if np.linalg.norm(p[:2] - ca[:2]) < 0.03:
            on_a += 1
            assert abs(Rg[0, 0]) < math.cos(math.radians(30)), "no grasp of A closing toward B"
    assert on_a >= 1, "A is still grasped, across the other pair of faces"
    # and nothing grasps both boxes at once (the pair spans 9.5 cm < the 10 cm opening)
    for p, Rg, w in zip(raw.positions, raw.rotations, raw.widths_m, strict=True):
        loc = (obj - p) @ Rg
        between = (np.abs(loc[:, 0]) < 0.5 * w + 0.002) & (np.abs(loc[:, 1]) < 0.5 * HAND.finger_breadth_m)
        between &= (loc[:, 2] > HAND.tip_offset_m - HAND.finger_length_m) & (loc[:, 2] < HAND.tip_offset_m)
        near_a = np.linalg.norm(obj[between, :2] - ca[:2], axis=1) < np.linalg.norm(obj[between, :2] - cb[:2], axis=1)
        assert near_a.all() or not near_a.any()


def test_spread_filter_keeps_distinct_candidates() -> None:
    scene = scenes.load()
    rng = np.random.default_rng(5)
    n = 80
    pos = np.array([0.55, 0.0, 0.05]) + rng.uniform(-0.02, 0.02, (n, 3))
    rots = np.array([yaw(a) @ np.diag([-1.0, 1.0, -1.0]) for a in rng.uniform(-math.pi, math.pi, n)])
    # the π-flip of the best candidate, at the same place: the same grasp
    pos = np.vstack([pos, pos[:1]])
    rots = np.concatenate([rots, (rots[0] @ np.diag([-1.0, -1.0, 1.0]))[None]])
    scores = np.concatenate([np.linspace(1.0, 0.6, n), [0.99]])
    clusters = np.concatenate([np.zeros(n // 2, dtype=int), np.ones(n - n // 2, dtype=int), [0]])
    raw = GraspSet(positions=pos, rotations=rots, widths_m=np.full(n + 1, 0.04), scores=scores, cluster=clusters)
    prm = GraspParams(max_candidates=12, max_per_cluster=8, min_relative_score=0.0)
    kept = filter_grasps(raw, scene, prm)
    assert 4 <= len(kept) <= 12
    assert {0, 1} <= set(kept.cluster.tolist())
    assert prm.spread_distance_m == pytest.approx(2 * (0.005 + 0.05 * math.radians(5)))
    for i in range(len(kept)):
        for j in range(i + 1, len(kept)):
            d = grasp_distance(
                kept.positions[i], kept.rotations[i], kept.positions[j], kept.rotations[j], prm.mu_m_per_rad
            )
            assert d >= prm.spread_distance_m
    # the flipped duplicate was not kept next to the original
    assert sum(np.allclose(p, pos[0]) for p in kept.positions) == 1
    # kept candidates come with their IK solutions (grasp and pre-grasp), within the limits
    arm = scene.gripper_arm
    data = arm.model.createData()
    assert kept.q is not None and kept.pregrasp_q is not None
    cparams = constraints.ConstraintParams(
        q_min_rad=tuple(float(x) for x in arm.q_min),  # type: ignore[arg-type]
        q_max_rad=tuple(float(x) for x in arm.q_max),  # type: ignore[arg-type]
    )
    for k in range(len(kept)):
        for q, p in ((kept.q[k], kept.positions[k]), (kept.pregrasp_q[k], kept.pregrasp_positions[k])):
            assert np.all(q >= arm.q_min) and np.all(q <= arm.q_max)
            pin.framesForwardKinematics(arm.model, data, q)
            T = data.oMf[arm.tcp_frame_id]
            assert np.linalg.norm(T.translation - p) < 1e-3
            assert np.linalg.norm(pin.log3(T.rotation.T @ kept.rotations[k])) < 1e-2
            assert (
                constraints.constraint_cost(cparams, arm.model, data, q, arm.tcp_frame_id).H < prm.max_constraint_cost
            )
    # the kept orientation of a flip pair is the one closer to the home TCP (z down, x along −x_W)
    R_home = np.diag([-1.0, 1.0, -1.0])
    for Rg in kept.rotations:
        ang = np.arccos(np.clip((np.trace(R_home.T @ Rg) - 1) / 2, -1, 1))
        ang_f = np.arccos(np.clip((np.trace(R_home.T @ Rg @ np.diag([-1.0, -1.0, 1.0])) - 1) / 2, -1, 1))
        assert ang <= ang_f + 1e-9


def test_unreachable_candidates_are_filtered_out() -> None:
    scene = scenes.load()
    pos = np.array([[0.55, 0.0, 0.05], [1.6, 0.0, 0.05], [0.0, 0.0, -0.3]])  # reachable, too far, in the pedestal
    rots = np.repeat(np.diag([-1.0, 1.0, -1.0])[None], 3, axis=0)
    raw = GraspSet(
        positions=pos,
        rotations=rots,
        widths_m=np.full(3, 0.04),
        scores=np.array([0.5, 0.9, 0.8]),
        cluster=np.array([0, 1, 2]),
    )
    kept = filter_grasps(raw, scene, GraspParams(min_relative_score=0.0))
    assert len(kept) == 1
    np.testing.assert_allclose(kept.positions[0], pos[0])


def test_invalid_input_raises_grasp_error() -> None:
    P, N = box_surface(np.array([0.5, 0.0, 0.02]), np.eye(3), np.array([0.02, 0.02, 0.02]))
    with pytest.raises(GraspError, match=r"\(N, 3\)"):
        detect_grasps(P[:, :2], N, HAND)
    with pytest.raises(GraspError, match="shape of points"):
        detect_grasps(P, N[:-1], HAND)
    bad = P.copy()
    bad[3, 1] = np.nan
    with pytest.raises(GraspError, match="finite"):
        detect_grasps(bad, N, HAND)
    with pytest.raises(GraspError, match="non-zero"):
        detect_grasps(P, np.zeros_like(N), HAND)
    with pytest.raises(GraspError, match="numeric"):
        detect_grasps([["a", "b", "c"]], [[0, 0, 1]], HAND)
    with pytest.raises(GraspError, match="at least"):
        detect_grasps(P[:2], N[:2], HAND)
    with pytest.raises(GraspError, match="HandGeometry"):
        detect_grasps(P, N, "hand")  # type: ignore[arg-type]
    with pytest.raises(GraspError, match="num_samples"):
        GraspParams(num_samples=0)
    with pytest.raises(GraspError, match="max_approach_tilt_rad"):
        GraspParams(max_approach_tilt_rad=2.0)
    with pytest.raises(GraspError, match="finger_width_m"):
        HandGeometry(finger_width_m=-0.01)
    with pytest.raises(GraspError, match="rotations must have shape"):
        GraspSet(
            positions=np.zeros((2, 3)),
            rotations=np.zeros((3, 3, 3)),
            widths_m=np.zeros(2),
            scores=np.zeros(2),
            cluster=np.zeros(2, dtype=int),
        )
    scene = scenes.load()
    with pytest.raises(GraspError, match="GraspSet"):
        filter_grasps("raw", scene)  # type: ignore[arg-type]
    with pytest.raises(GraspError, match=r"\(N, 3\)"):
        grasp_candidates(np.zeros((4, 4)), np.zeros((4, 4)), scene)


def test_empty_results_are_well_formed() -> None:
    table = table_patch(0.4, 0.6, -0.1, 0.1)
    raw = detect_grasps(*table, HAND)  # only a table: nothing to grasp
    assert len(raw) == 0 and raw.positions.shape == (0, 3) and raw.rotations.shape == (0, 3, 3)
    kept = filter_grasps(raw, scenes.load())
    assert len(kept) == 0 and kept.q is not None and kept.q.shape == (0, 6)


# --------------------------------------------------------------------------------------------
# The default scene
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_scene() -> tuple[scenes.Scene, mujoco.MjData, FloatArray, FloatArray, GraspSet, float]:
    scene = scenes.load()
    data = scene.make_data()
    P, N = scene_cloud(scene, data)
    t0 = time.perf_counter()
    grasps = grasp_candidates(P, N, scene)
    return scene, data, P, N, grasps, time.perf_counter() - t0


def test_default_scene_candidates(default_scene) -> None:  # type: ignore[no-untyped-def]
    scene, data, P, N, g, elapsed = default_scene
    assert 20_000 <= len(P) <= 60_000
    assert 4 <= len(g) <= GraspParams().max_candidates
    del elapsed  # a figure of bench/bench_grasps.py (target 5 s on an idle machine), not a test
    objects = [object_of(scene, data, p) for p in g.positions]
    names = {o.name for o in objects}
    assert names == {o.name for o in scene.objects}, "at least one candidate on every object"
    # one object per cluster
    for k in set(g.cluster.tolist()):
        assert len({objects[i].name for i in np.flatnonzero(g.cluster == k)}) == 1
    mj = scene.mj_model
    hand = HandGeometry.from_scene(scene)
    for i, obj in enumerate(objects):
        p, R, w = g.positions[i], g.rotations[i], g.widths_m[i]
        assert R[2, 2] < -0.7, "approach from above"
        assert lowest_hand_point_z(p, R, hand) >= 0.005, "the fingertips stay 5 mm above the table"
        # across one box (the L-shapes: across one plate, not at their centre of mass): the
        # closing axis along a horizontal face normal of a geom, the TCP inside that geom's
        # footprint, and the width that geom's size
        ok = False
        for geom in obj.geom_ids:
            Rg, cg, hg = data.geom_xmat[geom].reshape(3, 3), data.geom_xpos[geom], mj.geom_size[geom]
            loc = (p - cg) @ Rg
            for k in range(2):
                if (
                    abs(Rg[:, k] @ R[:, 0]) > math.cos(math.radians(20))
                    and abs(w - 2 * hg[k]) < 0.006
                    and abs(loc[k]) < 0.006
                    and abs(loc[1 - k]) < hg[1 - k]
                ):
                    ok = True
        assert ok, (obj.name, p, R[:, 0], w)
    # nothing in the cloud inside a hand
    obj_pts = P[P[:, 2] > 0.004]
    for p, R in zip(g.positions, g.rotations, strict=True):
        assert points_in_hand(obj_pts, p, R, hand, hand.max_opening_m) == 0


def test_workspace_crop_removes_the_bin() -> None:
    scene = scenes.load()
    P = np.array([[0.40, -0.58, 0.05], [0.55, 0.0, 0.02], [0.55, 0.0, 0.5], [1.2, 0.0, 0.02], [0.55, 0.0, -0.1]])
    np.testing.assert_array_equal(workspace_crop(P, scene), [False, True, False, False, False])


# --------------------------------------------------------------------------------------------
# Measured grasp success in MuJoCo physics
# --------------------------------------------------------------------------------------------
def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _ik_path(arm: scenes.ArmModel, points: FloatArray, R: FloatArray, q0: FloatArray) -> FloatArray | None:
    data = arm.model.createData()
    out, q = [], q0
    for p in points:
        res = solve_ik(arm.model, data, arm.tcp_frame_id, p, R, q, q_min=arm.q_min, q_max=arm.q_max)
        if not res.success:
            return None
        q = res.q
        out.append(q)
    return np.array(out)


def execute_grasp(sim, g: GraspSet, i: int, lift_m: float = 0.10) -> tuple[str, bool, str]:  # type: ignore[no-untyped-def]
    """Run candidate i on a freshly reset simulation; returns (object, lifted, diagnostics).

    Home → pre-grasp by joint interpolation (1 s), gripper fully open; along the approach axis to
    the grasp by IK waypoints (0.6 s); close (0.6 s, force-limited fingers); lift ``lift_m`` by IK
    waypoints (1 s); hold 0.4 s. Lifted: the object rose ≥ 8 cm and touches both fingers.
    """
    scene = sim.scene
    arm = scene.gripper_arm
    assert g.q is not None and g.pregrasp_q is not None
    sim.reset(0)
    p, R = g.positions[i], g.rotations[i]
    obj = object_of(scene, sim.data, p)
    z0 = float(sim.data.xpos[obj.body_id][2])
    s = np.linspace(0.0, 1.0, 25)[:, None]
    pre = g.pregrasp_positions[i]
    path_in = _ik_path(arm, pre + s * (p - pre), R, g.pregrasp_q[i])
    path_up = _ik_path(arm, p + s * np.array([0.0, 0.0, lift_m]), R, g.q[i])
    if path_in is None or path_up is None:
        return obj.name, False, "IK failed along the path"

    def follow(path: FloatArray, T: float) -> None:
        n = int(T * 1000)
        for k in range(n):
            u = _smooth((k + 1) / n) * (len(path) - 1)
            j = min(int(u), len(path) - 2)
            f = u - j
            sim.set_joint_target((1 - f) * path[j] + f * path[j + 1])
            sim.step()

    def hold(T: float) -> None:
        for _ in range(int(T * 1000)):
            sim.step()

    sim.set_gripper_width(scene.gripper_max_width_m)
    follow(np.array([sim.q, g.pregrasp_q[i]]), 1.0)
    hold(0.2)
    follow(path_in, 0.6)
    hold(0.2)
    sim.set_gripper_width(0.0)
    hold(0.6)
    follow(path_up, 1.0)
    hold(0.4)
    dz = float(sim.data.xpos[obj.body_id][2]) - z0
    touching: set[str] = set()
    geoms = set(obj.geom_ids)
    for c in sim.data.contact[: sim.data.ncon]:
        for f, other in ((int(c.geom1), int(c.geom2)), (int(c.geom2), int(c.geom1))):
            if other in geoms:
                if f in sim.left_finger_geoms:
                    touching.add("L")
                if f in sim.right_finger_geoms:
                    touching.add("R")
    lifted = dz >= 0.08 and touching == {"L", "R"}
    return obj.name, lifted, f"dz={dz:.3f} m, fingers={sorted(touching)}, width={sim.gripper_width_m:.4f} m"


def test_candidates_lift_their_objects_in_physics(default_scene) -> None:  # type: ignore[no-untyped-def]
    from server.sim import Simulation

    scene, _, _, _, g, _ = default_scene
    sim = Simulation(scene)
    per: dict[str, list[bool]] = {}
    notes = []
    for i in range(len(g)):
        name, ok, info = execute_grasp(sim, g, i)
        per.setdefault(name, []).append(ok)
        notes.append(f"{i}: {name} {'lifted' if ok else 'FAILED'} ({info})")
    rates = {k: f"{sum(v)}/{len(v)}" for k, v in sorted(per.items())}
    total = sum(sum(v) for v in per.values()) / len(g)
    print(f"\ngrasp success per object: {rates}, overall {total:.0%}")
    assert set(per) == {o.name for o in scene.objects}
    assert total >= 0.8, (rates, notes)
