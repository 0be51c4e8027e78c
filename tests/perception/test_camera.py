"""The camera of arm 2 (perception.camera): frames, images of both backends, the tracker."""

from __future__ import annotations

import math
import time
from functools import cache

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import scenes
from control import ibvs
from control.camera_model import CameraIntrinsics
from control.dls import limit_joint_velocity
from control.rotations import quat_to_matrix
from perception import camera as cam
from perception import cameras, tracker
from perception.errors import ParameterError
from scenes import Scene


@cache
def _scene() -> Scene:
    return scenes.load("romans_cell")


def _data_at(scene: Scene, q_cam: np.ndarray | None = None) -> mujoco.MjData:
    data = scene.make_data()
    if q_cam is not None:
        data.qpos[scene.camera_arm.qpos_adr] = q_cam
        mujoco.mj_forward(scene.mj_model, data)
    return data


def _random_q(rng: np.random.Generator) -> np.ndarray:
    arm = _scene().camera_arm
    return np.asarray(arm.q_home) + rng.normal(0.0, 0.3, 6)


# -- frames -------------------------------------------------------------------------------------


def test_tcp_to_camera_is_the_identity() -> None:
    np.testing.assert_allclose(cameras.camera_mount(_scene(), cameras.CAMERA)[1], np.eye(4), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_pinocchio_camera_fk_agrees_with_mujoco(seed: int) -> None:
    scene = _scene()
    arm = scene.camera_arm
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.q_min, arm.q_max) if seed else np.asarray(arm.q_home)
    data = _data_at(scene, q)
    T_mj = cameras.camera_pose(scene, data)
    _, T_fc = cameras.camera_mount(scene, cameras.CAMERA)
    T_pin, _ = ibvs.camera_jacobian(arm.model, arm.model.createData(), arm.tcp_frame_id, q, T_fc)
    np.testing.assert_allclose(T_pin[:3, 3], T_mj[:3, 3], atol=1e-5)  # shared/notes: 1e-5 m between the two
    np.testing.assert_allclose(T_pin[:3, :3], T_mj[:3, :3], atol=1e-5)


def test_camera_pose_is_opencv_and_looks_down_at_home() -> None:
    scene = _scene()
    data = _data_at(scene)
    T = cameras.camera_pose(scene, data)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-4)  # z forward: down
    R_mj = np.asarray(data.cam_xmat[scene.cameras["a2_camera"]]).reshape(3, 3)
    np.testing.assert_allclose(T[:3, :3], R_mj @ np.diag([1.0, -1.0, -1.0]))
    xy, Z = ibvs.project(T[:3, 3] + 0.5 * T[:3, 2], T)
    np.testing.assert_allclose(xy, [[0.0, 0.0]], atol=1e-12)
    assert Z[0] == pytest.approx(0.5)
    K = cameras.camera_intrinsics(scene, 320, 240)
    assert K.fy_px == pytest.approx(120.0 / math.tan(math.radians(30.0)))


# -- images -------------------------------------------------------------------------------------


def _object_pixels(scene: Scene, data: mujoco.MjData, K: CameraIntrinsics) -> dict[int, tuple[int, int]]:
    """Pixel (row, col) of each object geom's centre that lies inside the image."""
    T = cameras.camera_pose(scene, data)
    out = {}
    for obj in scene.objects:
        for g in obj.geom_ids:
            uv = K.to_pixels(ibvs.project(data.geom_xpos[g], T)[0])[0]
            c, r = round(float(uv[0])), round(float(uv[1]))
            if 0 <= r < K.height_px and 0 <= c < K.width_px:
                out[g] = (r, c)
    return out


def test_projected_backend_draws_each_object_where_it_projects() -> None:
    scene = _scene()
    src = cam.CameraImageSource(scene, 320, 240, backend="projected")
    assert src.backend == "projected" and src.fallback_reason is None
    data = _data_at(scene)
    img = src.render(data)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    ids = src.render_segmentation(data)
    pix = _object_pixels(scene, data, src.intrinsics)
    assert len(pix) >= 4  # the home view shows the objects
    for g, (r, c) in pix.items():
        assert ids[r, c] == g
    assert (ids == scene.table_geom_id).mean() > 0.3
    np.testing.assert_array_equal(src.render_qpos(data.qpos), img)


def test_auto_falls_back_to_projected_without_opengl(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_gl(kind: str, width: int, height: int) -> None:
        raise ImportError(f"no {kind} here")

    monkeypatch.setattr(cam, "_make_gl_context", no_gl)
    scene = _scene()
    src = cam.CameraImageSource(scene, 160, 120)
    assert src.backend == "projected"
    assert (
        src.fallback_reason is not None and "mujoco-egl" in src.fallback_reason and "no egl here" in src.fallback_reason
    )
    img = src.render(_data_at(scene))
    assert img.shape == (120, 160, 3) and len(np.unique(img.reshape(-1, 3), axis=0)) > 10
    with pytest.raises(RuntimeError, match="'mujoco-egl' is unavailable"):
        cam.CameraImageSource(scene, 160, 120, backend="mujoco-egl")
    with pytest.raises(ParameterError, match="backend must be one of"):
        cam.CameraImageSource(scene, 160, 120, backend="vulkan")  # type: ignore[arg-type]


@cache
def _gl_source(width: int, height: int) -> cam.CameraImageSource:
    return cam.CameraImageSource(_scene(), width, height)


def test_auto_backend_on_this_machine_and_speed() -> None:
    src = _gl_source(320, 240)
    print(f"camera backend: {src.backend} ({src.fallback_reason})")
    data = _data_at(_scene())
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        src.render(data)
        times.append(time.perf_counter() - t0)
    assert float(np.median(times)) < 0.1  # ≥ 10 Hz


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mujoco_and_projected_images_agree(seed: int) -> None:
    gl = _gl_source(320, 240)
    # The test command installs Mesa's EGL (scripts/setup.sh), so a missing backend is a failure.
    assert gl.backend != "projected", f"no OpenGL backend (run bash scripts/setup.sh --test): {gl.fallback_reason}"
    scene = _scene()
    data = _data_at(scene, _random_q(np.random.default_rng(seed)) if seed else None)
    proj = cam.CameraImageSource(scene, 320, 240, backend="projected")
    seg_gl, seg_proj = gl.render_segmentation(data), proj.render_segmentation(data)
    assert (seg_gl == seg_proj).mean() > 0.99  # same geoms on the same pixels
    for g, (r, c) in _object_pixels(scene, data, gl.intrinsics).items():
        assert seg_gl[r, c] == g


def test_source_validation() -> None:
    with pytest.raises(ParameterError, match="positive ints"):
        cam.CameraImageSource(_scene(), 0, 240, backend="projected")
    with pytest.raises(KeyError, match="cameras"):
        cam.CameraImageSource(_scene(), 32, 24, camera="nope", backend="projected")


# -- tracker ------------------------------------------------------------------------------------


def test_tracker_refreshes_at_30_hz_and_holds_in_between() -> None:
    scene = _scene()
    data = _data_at(scene)
    tr = tracker.Tracker(scene, seed=3)
    first = tr.update(0.0, data)
    assert first["wooden_cube"].visible and first["wooden_cube"].t_meas_s == 0.0
    for t in (0.005, 0.02, 0.033):
        assert tr.update(t, data) is first
    second = tr.update(1.0 / 30.0, data)
    assert second is not first and second["wooden_cube"].t_meas_s == pytest.approx(1.0 / 30.0)
    assert not np.array_equal(second["wooden_cube"].p_w, first["wooden_cube"].p_w)  # fresh noise
    # a late caller resumes on the 30 Hz grid
    tr.update(0.105, data)
    assert tr.update(0.125, data)["wooden_cube"].t_meas_s == pytest.approx(0.105)
    assert tr.update(0.134, data)["wooden_cube"].t_meas_s == pytest.approx(0.134)


def test_tracker_is_seeded() -> None:
    scene = _scene()
    data = _data_at(scene)
    a, b, c = tracker.Tracker(scene, seed=1), tracker.Tracker(scene, seed=1), tracker.Tracker(scene, seed=2)
    for t in np.arange(0.0, 0.3, 0.01):
        ea, eb, ec = a.update(t, data), b.update(t, data), c.update(t, data)
    np.testing.assert_array_equal(ea["wooden_cube"].p_w, eb["wooden_cube"].p_w)
    assert not np.array_equal(ea["wooden_cube"].p_w, ec["wooden_cube"].p_w)


def test_tracker_state_pickles_packed_and_continues_identically() -> None:
    """The state crosses processes and goes into trial records packed (one array for the
    estimates); unpickled, it gives back every estimate exactly and the same continuation."""
    import pickle

    from records import fastpickle

    scene = _scene()
    data = _data_at(scene)
    a = tracker.Tracker(scene, tracker.TrackerParams(dropout_probability=0.3), seed=4)
    for t in np.arange(0.0, 0.2, 0.01):
        a.update(t, data)
    st = a.state()
    assert any(not e.visible for e in st.estimates.values())  # (dropouts: held ones too)
    for blob in (pickle.dumps(st, protocol=pickle.HIGHEST_PROTOCOL), fastpickle.dumps(st)):
        back = pickle.loads(blob)
        assert isinstance(back, tracker.TrackerState)
        assert (back.rng, back.k, back.next_t, back.last_refresh_s) == (st.rng, st.k, st.next_t, st.last_refresh_s)
        assert list(back.estimates) == list(st.estimates)
        for name, e in st.estimates.items():
            f = back.estimates[name]
            assert (f.visible, f.t_meas_s) == (e.visible, e.t_meas_s)
            for x, y in ((f.p_w, e.p_w), (f.quat_wxyz, e.quat_wxyz), (f.xy, e.xy)):
                np.testing.assert_array_equal(x, y)
                assert x.flags.writeable
        b = tracker.Tracker(scene, tracker.TrackerParams(dropout_probability=0.3), seed=99)
        b.restore(back)
        for t in np.arange(0.2, 0.4, 0.01):
            ea, eb = a.update(t, data), b.update(t, data)
        for name in ea:
            np.testing.assert_array_equal(ea[name].p_w, eb[name].p_w)
        a.restore(st)  # (the same start for the second pickle)


def test_tracker_noise_matches_its_model() -> None:
    scene = _scene()
    data = _data_at(scene)
    params = tracker.TrackerParams(pixel_noise_px=1.0, depth_noise_m=0.002, depth_noise_per_m=0.01)
    tr = tracker.Tracker(scene, params, seed=0)
    T = cameras.camera_pose(scene, data)
    R_wc, t_wc = T[:3, :3], T[:3, 3]
    obj = scene.object("wooden_cube")
    p_true = np.array(data.xpos[obj.body_id])
    R_true = quat_to_matrix(data.xquat[obj.body_id])
    errs, rot = [], []
    for k in range(2000):
        e = tr.update(k / 30.0, data)["wooden_cube"]
        assert e.visible
        errs.append((e.p_w - p_true) @ R_wc)  # error in C
        rot.append(pin.log3(R_true.T @ quat_to_matrix(e.quat_wxyz)))
    err = np.asarray(errs)
    centre = p_true + R_true @ np.mean([scene.mj_model.geom_pos[g] for g in obj.geom_ids], axis=0)
    Z = float((centre - t_wc) @ R_wc[:, 2])
    K = tr.K
    sigma_z = 0.002 + 0.01 * Z * Z
    # X = x Z: σ_X² ≈ (Z σ_px/f)² + (x σ_Z)²
    x = float((centre - t_wc) @ R_wc[:, 0]) / Z
    sigma_x = math.hypot(Z / K.fx_px, x * sigma_z)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=3e-4)
    assert err[:, 2].std() == pytest.approx(sigma_z, rel=0.1)
    assert err[:, 0].std() == pytest.approx(sigma_x, rel=0.1)
    assert np.asarray(rot).std(axis=0) == pytest.approx(np.full(3, params.rotation_noise_rad), rel=0.1)


def test_tracker_loses_targets_out_of_view_and_occluded_and_holds_them() -> None:
    scene = _scene()
    data = _data_at(scene)
    exact = tracker.TrackerParams(pixel_noise_px=0.0, depth_noise_m=0.0, depth_noise_per_m=0.0, rotation_noise_rad=0.0)
    tr = tracker.Tracker(scene, exact)
    e0 = tr.update(0.0, data)
    # at home the gripper is beside the camera (Z < the near plane): never seen, NaN
    assert not e0["gripper"].visible and np.all(np.isnan(e0["gripper"].p_w)) and e0["gripper"].t_meas_s == -math.inf
    assert e0["wooden_cube"].visible
    # lift the cardboard container onto the ray from the camera to the cube: the cube is occluded
    cube, box = scene.object("wooden_cube"), scene.object("cardboard_container")
    on_ray = 0.5 * (np.array(data.cam_xpos[scene.cameras["a2_camera"]]) + data.geom_xpos[cube.geom_ids[0]])
    data.qpos[box.qpos_adr : box.qpos_adr + 3] = on_ray - [0.0, 0.0, 0.02]  # body origin: bottom face
    mujoco.mj_forward(scene.mj_model, data)
    e1 = tr.update(0.05, data)
    assert not e1["wooden_cube"].visible and e1["cardboard_container"].visible
    np.testing.assert_array_equal(e1["wooden_cube"].p_w, e0["wooden_cube"].p_w)  # held
    assert e1["wooden_cube"].t_meas_s == 0.0
    # turn the camera away: everything is lost and held
    data = _data_at(scene, np.asarray(scene.camera_arm.q_home) + [0.0, 0.0, 0.0, 0.0, 0.5, 0.0])
    e2 = tr.update(0.1, data)
    assert not any(e.visible for e in e2.values())
    np.testing.assert_array_equal(e2["cardboard_container"].p_w, e1["cardboard_container"].p_w)
    without = tracker.Tracker(scene, tracker.TrackerParams(occlusion=False))
    data = _data_at(scene)
    data.qpos[box.qpos_adr : box.qpos_adr + 3] = on_ray - [0.0, 0.0, 0.02]
    mujoco.mj_forward(scene.mj_model, data)
    assert without.update(0.0, data)["wooden_cube"].visible


def test_tracker_dropouts() -> None:
    scene = _scene()
    data = _data_at(scene)
    tr = tracker.Tracker(scene, tracker.TrackerParams(dropout_probability=0.3), seed=5)
    seen = [tr.update(k / 30.0, data)["wooden_cube"].visible for k in range(1000)]
    assert np.mean(seen) == pytest.approx(0.7, abs=0.05)


def test_tracker_params_validation() -> None:
    with pytest.raises(ParameterError, match="rate_hz"):
        tracker.TrackerParams(rate_hz=0.0)
    with pytest.raises(ParameterError, match="pixel_noise_px"):
        tracker.TrackerParams(pixel_noise_px=-1.0)
    with pytest.raises(ParameterError, match="dropout_probability"):
        tracker.TrackerParams(dropout_probability=1.0)


def test_ibvs_points_from_estimates() -> None:
    scene = _scene()
    data = _data_at(scene)
    exact = tracker.TrackerParams(pixel_noise_px=0.0, depth_noise_m=0.0, depth_noise_per_m=0.0, rotation_noise_rad=0.0)
    tr = tracker.Tracker(scene, exact)
    est = tr.update(0.0, data)
    only_cube = tracker.ibvs_points_w(scene, est, "wooden_cube")
    assert only_cube.shape == (1, 3)
    centre = data.geom_xpos[scene.object("wooden_cube").geom_ids[0]]
    np.testing.assert_allclose(only_cube[0], centre, atol=1e-9)
    tcp = data.site_xpos[scene.gripper_arm.tcp_site_id]
    with_prior = tracker.ibvs_points_w(scene, est, "wooden_cube", gripper_prior_w=tcp)
    assert with_prior.shape == (2, 3)
    with pytest.raises(KeyError, match="objects"):
        tracker.ibvs_points_w(scene, est, "gripper")


def test_camera_arm_finds_gripper_and_cube_through_the_tracker() -> None:
    """End to end, kinematic: arm 2 servoes on the tracker's 30 Hz estimates from home.

    Until the tracker has seen the gripper (at home it is beside the camera) the TCP from arm 1's
    kinematics stands in; afterwards the estimates alone drive the camera. Both end up seen.
    """
    scene = _scene()
    m, data = scene.mj_model, _data_at(scene)
    arm = scene.camera_arm
    pdata = arm.model.createData()
    params = ibvs.IbvsParams()
    tr = tracker.Tracker(scene, seed=0)
    q = np.array(arm.q_home)
    dt = 0.01
    seen_both = []
    for k in range(600):
        est = tr.update(k * dt, data)
        pts = tracker.ibvs_points_w(
            scene, est, "wooden_cube", gripper_prior_w=data.site_xpos[scene.gripper_arm.tcp_site_id]
        )
        cmd = ibvs.camera_arm_qdot(params, arm.model, pdata, arm.tcp_frame_id, q, pts)
        q = pin.integrate(arm.model, q, limit_joint_velocity(q, cmd.qdot, arm.q_min, arm.q_max, dt, 0.01, 6.0) * dt)
        data.qpos[arm.qpos_adr] = q
        mujoco.mj_kinematics(m, data)
        mujoco.mj_camlight(m, data)
        seen_both.append(est["gripper"].visible and est["wooden_cube"].visible)
    assert not seen_both[0]
    assert all(seen_both[-100:])
