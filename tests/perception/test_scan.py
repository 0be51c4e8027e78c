"""Virtual RGB-D scan (seed 001 §3.1): camera model, ray-cast depth, registration, full scan, cache.

The true geometry (MuJoCo box geoms) is used here to check the scan, never by the scan itself.
One full scan of the default scene (about 5 s) is shared by the tests that need it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

import scenes
from control.camera_model import CameraIntrinsics
from control.rotations import exp_so3
from perception import cameras, registration, scan_cache, scoring, workspace
from perception import depth as dp
from perception import scan as S
from perception import viewpoints as vp
from perception.errors import ParameterError, ScanError
from perception.scan_params import ScanParams
from perception.scan_result import ScanResult


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("scans")


@pytest.fixture(scope="module")
def full_scan(scene: scenes.Scene, cache_dir: Path) -> tuple[ScanResult, list[tuple[int, int, str]], np.ndarray]:
    data = scene.make_data()
    qpos_before = data.qpos.copy()
    calls: list[tuple[int, int, str]] = []
    res = S.scan(scene, data, cache_dir=cache_dir, progress=lambda i, n, msg: calls.append((i, n, msg)))
    assert np.array_equal(data.qpos, qpos_before), "scan must not modify the caller's data"
    return res, calls, qpos_before


def _box_distance(scene: scenes.Scene, data: mujoco.MjData, g: int, points: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) of points (N, 3) to the surface of box geom ``g`` (exact SDF)."""
    R = data.geom_xmat[g].reshape(3, 3)
    p = (points - data.geom_xpos[g]) @ R
    q = np.abs(p) - scene.mj_model.geom_size[g]
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


# --- parameters ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_views": 1}, "n_views"),
        ({"n_views": 18.0}, "n_views"),
        ({"voxel_m": -0.004}, "voxel_m"),
        ({"max_incidence_rad": 2.0}, "max_incidence_rad"),
        ({"min_range_m": 2.0}, "min_range_m"),
        ({"dropout_prob": 1.0}, "dropout_prob"),
        ({"noise_k_per_m": float("nan")}, "noise_k_per_m"),
        ({"icp_fine_m": 0.5}, "icp_fine_m"),
        ({"view_elevations_rad": ()}, "view_elevations_rad"),
        ({"crop_box_m": (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)}, "crop_box_m"),
    ],
)
def test_bad_params_raise_a_clear_error(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ScanError, match=field) as info:
        ScanParams(**kwargs)  # type: ignore[arg-type]
    assert isinstance(info.value, ValueError)


def test_bad_inputs_raise(scene: scenes.Scene) -> None:
    with pytest.raises(ParameterError, match="q must be"):
        cameras.arm_camera_pose(scene, np.zeros(5), cameras.wrist_camera(scene))
    with pytest.raises(ScanError, match="MjData"):
        S.scan(scene, data="not data", use_cache=False)  # type: ignore[arg-type]
    with pytest.raises(ScanError, match="poses"):
        registration.register_views([np.zeros((10, 3))] * 2, np.eye(4)[None], ScanParams())


# --- camera model -------------------------------------------------------------------------------
def test_backprojection_inverts_projection() -> None:
    cam = CameraIntrinsics.from_fovy(fovy_rad=math.radians(55.0), width_px=32, height_px=24)
    assert cam.fy_px == pytest.approx(12.0 / math.tan(math.radians(27.5)))
    depth = np.random.default_rng(0).uniform(0.2, 1.5, (24, 32))
    pts = cam.backproject(depth)
    assert pts.shape == (24, 32, 3)
    np.testing.assert_allclose(pts[..., 2], depth, rtol=0, atol=1e-15)
    uv, z = cam.project(pts.reshape(-1, 3))
    v, u = np.mgrid[0:24, 0:32]
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], axis=1), atol=1e-9)
    np.testing.assert_allclose(z, depth.ravel(), atol=1e-15)


def test_camera_pose_matches_mujoco(scene: scenes.Scene) -> None:
    m, arm = scene.mj_model, scene.gripper_arm
    d = mujoco.MjData(m)
    cam = scene.cameras["a1_wrist_rgbd"]
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(arm.q_min, arm.q_max)
        d.qpos[arm.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        T = cameras.arm_camera_pose(scene, q, cameras.wrist_camera(scene))
        np.testing.assert_allclose(T[:3, 3], d.cam_xpos[cam], atol=1e-9)
        np.testing.assert_allclose(T[:3, :3], d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0]), atol=1e-9)


# --- depth rendering ----------------------------------------------------------------------------
def _pixel_depth_on_plane(cam: CameraIntrinsics, T: np.ndarray, u: int, v: int, height: float) -> float:
    """Analytic z-depth of pixel (u, v) on the horizontal plane z = height: z = (h − c_z)/(R r)_z."""
    r = np.array([(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, 1.0])
    return float((height - T[2, 3]) / (T[:3, :3] @ r)[2])


@pytest.mark.parametrize("view", ["home", "tilted"])
def test_depth_of_the_table_and_the_cube_top_is_analytic(scene: scenes.Scene, view: str) -> None:
    data = scene.make_data()
    params = ScanParams()
    q = np.array(scene.gripper_arm.q_home) if view == "home" else vp.viewpoints(scene, params)[3]
    T = cameras.arm_camera_pose(scene, q, cameras.wrist_camera(scene))
    cam = dp.scan_camera(scene, params)
    depth = dp.render_depth(scene, data, q, params, rng=None)
    assert depth.shape == (240, 320)
    cube = scene.object("wooden_cube")
    top = float(data.geom_xpos[cube.geom_ids[0]][2] + scene.mj_model.geom_size[cube.geom_ids[0]][2])
    targets = {"table": (np.array([0.35, -0.15, 0.0]), 0.0), "cube top": (data.geom_xpos[cube.geom_ids[0]].copy(), top)}
    for name, (p_w, h) in targets.items():
        p_w = p_w.copy()
        p_w[2] = h
        p_c = np.linalg.solve(T, np.append(p_w, 1.0))[:3]
        (uv,), _ = cam.project(p_c[None])
        u0, v0 = np.round(uv).astype(int)
        assert 3 <= u0 < 317 and 3 <= v0 < 237, f"{name} is out of view"
        for du in (-2, 0, 2):
            for dv in (-2, 0, 2):
                u, v = u0 + du, v0 + dv
                assert depth[v, u] == pytest.approx(_pixel_depth_on_plane(cam, T, u, v, h), abs=1e-9), name
    if view == "home":  # looking straight down: the table's depth is the camera height
        assert T[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-4)


def test_sensor_model_noise_dropouts_and_grazing_angles(scene: scenes.Scene) -> None:
    data = scene.make_data()
    q = np.array(scene.gripper_arm.q_home)
    params = ScanParams(noise_k_per_m=5e-3, dropout_prob=0.05)
    exact = dp.render_depth(scene, data, q, params, rng=None)
    noisy = dp.render_depth(scene, data, q, params, rng=np.random.default_rng(3))
    again = dp.render_depth(scene, data, q, params, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(noisy, again)  # seeded: reproducible
    both = np.isfinite(exact) & np.isfinite(noisy)
    dropped = np.isfinite(exact) & ~np.isfinite(noisy)
    assert dropped.mean() / np.isfinite(exact).mean() == pytest.approx(0.05, abs=0.01)
    err = (noisy - exact)[both] / (params.noise_k_per_m * exact[both] ** 2)
    assert err.mean() == pytest.approx(0.0, abs=0.02)
    assert err.std() == pytest.approx(1.0, rel=0.03)  # σ_z = k z²
    # a tilted view of the table: incidence about 45°, so a 30° cutoff removes the table
    qt = vp.viewpoints(scene, ScanParams())[3]
    wide = dp.render_depth(scene, data, qt, ScanParams(), rng=None)
    narrow = dp.render_depth(scene, data, qt, ScanParams(max_incidence_rad=math.radians(30.0)), rng=None)
    assert np.isfinite(wide).mean() > 0.8
    assert np.isfinite(narrow).mean() < 0.5 * np.isfinite(wide).mean()


def test_viewpoints_are_reachable_and_look_at_the_table(scene: scenes.Scene) -> None:
    params = ScanParams()
    views, notes = vp.plan_viewpoints(scene, params)
    assert len(views) == 18
    x0, x1, y0, y1 = scene.spec.layout_region
    look_at = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    arm = scene.gripper_arm
    for v in views:
        assert np.all(v.q >= arm.q_min) and np.all(v.q <= arm.q_max)
        T = cameras.arm_camera_pose(scene, v.q, cameras.wrist_camera(scene))
        np.testing.assert_allclose(T[:3, 3], v.position_m, atol=2e-4)
        axis = (look_at - T[:3, 3]) / np.linalg.norm(look_at - T[:3, 3])
        assert float(T[:3, 2] @ axis) > math.cos(2e-3)
        assert np.linalg.norm(look_at - T[:3, 3]) == pytest.approx(v.distance_m, abs=2e-4)
    assert all("replaced" in n or "skipped" in n for n in notes)
    assert sum(bool(v.note) for v in views) == sum("replaced" in n for n in notes)


# --- registration -------------------------------------------------------------------------------
def _synthetic_surface(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points (n, 3) on a ground plane and three boxes of different orientations (non-degenerate)."""
    boxes = [
        (np.array([0.0, 0.0, 0.04]), np.array([0.04, 0.04, 0.04]), 0.3),
        (np.array([0.15, 0.08, 0.05]), np.array([0.07, 0.02, 0.05]), -0.5),
        (np.array([-0.12, 0.1, 0.03]), np.array([0.03, 0.06, 0.03]), 1.1),
    ]
    pts = [np.column_stack([rng.uniform(-0.3, 0.3, n // 2), rng.uniform(-0.3, 0.3, n // 2), np.zeros(n // 2)])]
    for centre, half, yaw in boxes:
        m = n // 6
        face = rng.integers(0, 5, m)  # the four sides and the top
        p = rng.uniform(-1, 1, (m, 3)) * half
        axis = np.array([0, 0, 1, 1, 2])[face]
        sign = np.array([1, -1, 1, -1, 1])[face]
        p[np.arange(m), axis] = sign * half[axis]
        pts.append(p @ exp_so3([0.0, 0.0, yaw]).T + centre)
    return np.concatenate(pts)


def _look_at_pose(c: np.ndarray, a: np.ndarray) -> np.ndarray:
    z = (a - c) / np.linalg.norm(a - c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = c
    return T


def test_registration_recovers_a_perturbed_pose() -> None:
    rng = np.random.default_rng(7)
    poses = np.stack([_look_at_pose(np.array([-0.35, y, 0.35]), np.zeros(3)) for y in (-0.15, 0.15)])
    views = []
    for T in poses:  # independent samples of the same surfaces, 0.3 mm noise, camera frame
        p = _synthetic_surface(rng, 60_000) + rng.normal(0.0, 3e-4, (60_000, 3))
        views.append((p - T[:3, 3]) @ T[:3, :3])
    delta = np.eye(4)
    delta[:3, :3] = exp_so3(np.radians(2.0) * np.array([0.6, -0.8, 0.0]))
    delta[:3, 3] = [0.006, -0.008, 0.0]  # 1 cm
    believed = poses.copy()
    believed[1] = poses[1] @ delta
    before = scoring.pose_error(believed[1], poses[1])
    assert before[0] == pytest.approx(0.01) and before[1] == pytest.approx(2.0)
    params = ScanParams(icp_coarse_m=0.05, loop_neighbours=0)
    reg = registration.register_views(views, believed, params, reference=0)
    dt, dr = scoring.pose_error(reg.poses[1], poses[1])
    assert dt < 0.002 and dr < 0.3, (dt, dr)
    np.testing.assert_allclose(reg.poses[0], poses[0], atol=1e-9)  # the reference stays put
    assert reg.edges.tolist() == [[0, 1]]
    assert reg.fitness[1] > 0.5
    assert len(reg.points) > 1000 and np.allclose(np.linalg.norm(reg.normals, axis=1), 1.0)


# --- the full scan ------------------------------------------------------------------------------
def test_scan_has_points_on_every_object(scene: scenes.Scene, full_scan: tuple) -> None:
    res, _, qpos = full_scan
    data = scene.make_data()
    data.qpos[:] = qpos
    mujoco.mj_kinematics(scene.mj_model, data)
    assert res.points.shape == res.normals.shape and res.points.shape[1] == 3
    assert len(res.points) > 20_000
    for obj in scene.objects:
        d = np.min([_box_distance(scene, data, g, res.points) for g in obj.geom_ids], axis=0)
        assert np.count_nonzero(d < 0.005) >= 150, obj.name
    box = workspace.default_crop_box(scene)
    assert np.all(workspace.in_box(res.points, box))


def test_scan_normals_are_unit_and_outward(scene: scenes.Scene, full_scan: tuple) -> None:
    res, _, _ = full_scan
    np.testing.assert_allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-9)
    data = scene.make_data()
    near_object = np.zeros(len(res.points), dtype=bool)
    for obj in scene.objects:
        for g in obj.geom_ids:
            near_object |= _box_distance(scene, data, g, res.points) < 0.02
    table = (np.abs(res.points[:, 2]) < 0.002) & ~near_object
    assert table.sum() > 10_000
    assert np.mean(res.normals[table, 2] > 0.9) > 0.98  # the table top faces up
    cube = scene.object("wooden_cube").geom_ids[0]
    R, c = data.geom_xmat[cube].reshape(3, 3), data.geom_xpos[cube]
    on_cube = _box_distance(scene, data, cube, res.points) < 0.002
    outward = np.einsum("ij,ij->i", res.normals[on_cube], res.points[on_cube] - c)
    assert np.mean(outward > 0) > 0.95, "normals point away from the cube's centre"
    del R


def test_scan_registration_beats_the_calibration_error(full_scan: tuple) -> None:
    res, _, _ = full_scan
    e = res.registration_error
    assert len(res.views) == 18 and res.camera_poses.shape == (18, 4, 4)
    assert e["pose_after_mean_m"] < 0.5 * e["pose_before_mean_m"]
    assert e["pose_after_mean_deg"] < 0.5 * e["pose_before_mean_deg"]
    assert e["pose_relative_mean_m"] < 0.001
    assert e["surface_mean_m"] < 0.5 * e["surface_before_mean_m"]
    assert e["surface_mean_m"] < 0.0015 and e["surface_p95_m"] < 0.003
    for v in res.views:
        assert 0.3 < v.fitness <= 1.0 and 0.0 < v.inlier_rmse_m < 0.006
        assert 0.0 < v.plane_rmse_m < 0.0015  # about the depth noise, well below the voxel
        assert v.n_points > 10_000
        assert v.pose_error_after_m < 0.004


def test_scan_reports_progress(full_scan: tuple) -> None:
    _, calls, _ = full_scan
    assert [c[0] for c in calls] == list(range(1, len(calls) + 1))
    assert all(n == calls[0][1] for _, n, _ in calls) and calls[-1][0] == calls[-1][1]
    assert any("view 18/18" in msg for _, _, msg in calls)


def test_second_scan_loads_from_cache(scene: scenes.Scene, full_scan: tuple, cache_dir: Path) -> None:
    res, _, _ = full_scan
    assert not res.from_cache
    assert (cache_dir / f"{res.cache_key}.npz").exists()
    calls: list[tuple[int, int, str]] = []
    hit = S.scan(scene, scene.make_data(), cache_dir=cache_dir, progress=lambda i, n, m: calls.append((i, n, m)))
    assert hit.from_cache and hit.cache_key == res.cache_key
    np.testing.assert_array_equal(hit.points, res.points)
    np.testing.assert_array_equal(hit.normals, res.normals)
    np.testing.assert_array_equal(hit.camera_poses, res.camera_poses)
    assert hit.registration_error == res.registration_error
    assert [v.q.tolist() for v in hit.views] == [v.q.tolist() for v in res.views]
    assert [(v.fitness, v.plane_rmse_m, v.note) for v in hit.views] == [
        (v.fitness, v.plane_rmse_m, v.note) for v in res.views
    ]
    assert hit.notes == res.notes and calls and "cache" in calls[-1][2]


def test_cache_key_follows_layout_and_params(scene: scenes.Scene) -> None:
    data = scene.make_data()
    key = scan_cache.cache_key(scene, data, ScanParams())
    assert key == scan_cache.cache_key(scene, scene.make_data(), ScanParams())
    moved = scene.make_data()
    arm = scene.gripper_arm
    moved.qpos[arm.qpos_adr] += 0.1  # the scan sets the arm itself: same key
    assert scan_cache.cache_key(scene, moved, ScanParams()) == key
    scenes.relayout(scene, moved, 5)
    assert scan_cache.cache_key(scene, moved, ScanParams()) != key
    assert scan_cache.cache_key(scene, data, ScanParams(seed=1)) != key


def test_default_cache_dir_honours_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TELEOP_CONSOLE_CACHE", str(tmp_path))
    assert scan_cache.default_cache_dir() == tmp_path / "scans"
    monkeypatch.delenv("TELEOP_CONSOLE_CACHE")
    assert scan_cache.default_cache_dir() == Path.home() / ".cache" / "teleop-console" / "scans"


def test_cli_prints_the_report(capsys: pytest.CaptureFixture[str], full_scan: tuple, cache_dir: Path) -> None:
    assert S.main(["--cache-dir", str(cache_dir)]) == 0  # the full scan's cache entry
    out = capsys.readouterr()
    assert "(from cache)" in out.out and "surface" in out.out and "pose before" in out.out
    assert "loaded from cache" in out.err
    assert S.main(["--views", "1"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("layout_seed", [1, 2])
def test_scan_of_relaid_objects(scene: scenes.Scene, layout_seed: int) -> None:
    data = scene.make_data()
    scenes.relayout(scene, data, layout_seed)
    mujoco.mj_forward(scene.mj_model, data)
    res = S.scan(scene, data, use_cache=False)
    for obj in scene.objects:
        d = np.min([_box_distance(scene, data, g, res.points) for g in obj.geom_ids], axis=0)
        assert np.count_nonzero(d < 0.005) >= 150, obj.name
    e = res.registration_error
    assert e["pose_after_mean_m"] < 0.5 * e["pose_before_mean_m"]
    assert e["surface_mean_m"] < 0.0015


def test_cache_keeps_the_newest_entries(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scan_cache, "CACHE_MAX_ENTRIES", 3)
    for k in range(5):
        (tmp_path / f"old{k}.npz").write_bytes(b"x")
        t = 1_000_000 + k
        os.utime(tmp_path / f"old{k}.npz", (t, t))
    scan_cache._evict(tmp_path, keep=tmp_path / "old0.npz")
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == ["old0.npz", "old2.npz", "old3.npz", "old4.npz"]
