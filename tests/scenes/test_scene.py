"""The cell: loads, MuJoCo and Pinocchio agree, steps without NaN, objects rest and grasp holds."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import scenes
from scenes.romans_cell import make_arms
from server.sim import Simulation


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def test_unknown_scene_lists_the_scenes() -> None:
    with pytest.raises(scenes.UnknownSceneError, match="romans_cell"):
        scenes.load("no_such_cell")


def test_arm_files_are_generated_from_the_template() -> None:
    for name, text in make_arms.render().items():
        assert (make_arms.HERE / name).read_text() == text, (
            f"{name} is stale: run python -m scenes.romans_cell.make_arms"
        )


def test_objects_have_the_papers_sizes_and_masses(scene: scenes.Scene) -> None:
    masses = {o.name: o.mass_kg for o in scene.objects}
    assert masses == pytest.approx(
        {"cardboard_container": 0.080, "wooden_cube": 0.020, "l_shape_small": 0.125, "l_shape_large": 0.280}, abs=1e-9
    )
    m = scene.mj_model
    cube = scene.object("wooden_cube")
    assert 2 * m.geom_size[cube.geom_ids[0]] == pytest.approx([0.04, 0.04, 0.04])
    box = scene.object("cardboard_container")
    assert sorted(2 * m.geom_size[box.geom_ids[0]]) == pytest.approx([0.04, 0.04, 0.14])


@pytest.mark.parametrize("arm_index", [0, 1])
def test_mujoco_and_pinocchio_forward_kinematics_agree(scene: scenes.Scene, arm_index: int) -> None:
    arm = scene.arms[arm_index]
    assert arm.model.nq == 6
    m = scene.mj_model
    d = mujoco.MjData(m)
    pd = arm.model.createData()
    rng = np.random.default_rng(arm_index)
    for _ in range(100):
        q = rng.uniform(arm.q_min, arm.q_max)
        d.qpos[arm.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        pin.framesForwardKinematics(arm.model, pd, q)
        oMf = pd.oMf[arm.tcp_frame_id]
        np.testing.assert_allclose(oMf.translation, d.site_xpos[arm.tcp_site_id], atol=1e-9)
        np.testing.assert_allclose(oMf.rotation.ravel(), d.site_xmat[arm.tcp_site_id], atol=1e-9)


def test_viper_rest_pose_matches_visp(scene: scenes.Scene) -> None:
    """ViSP: q = (0, -90, 180, 0, 90, 0) deg puts the flange at (0.48, 0, 0.71) m pointing down."""
    arm = scene.gripper_arm
    pd = arm.model.createData()
    pin.framesForwardKinematics(arm.model, pd, np.radians([0, -90, 180, 0, 90, 0]))
    flange = pd.oMf[arm.model.getFrameId("a1_gripper")]
    np.testing.assert_allclose(flange.translation, [0.48, 0.0, 0.71], atol=1e-12)
    np.testing.assert_allclose(flange.rotation[:, 2], [0, 0, -1], atol=1e-12)


def test_software_joint_limits(scene: scenes.Scene) -> None:
    deg = np.degrees
    arm = scene.gripper_arm
    np.testing.assert_allclose(deg(arm.q_min), [-170, -190, -29, -190, -120, -360])
    np.testing.assert_allclose(deg(arm.q_max), [170, 45, 256, 190, 120, 360])


@pytest.mark.parametrize("name", scenes.names())
def test_every_scene_steps_1000_ticks_without_nan(name: str) -> None:
    sim = Simulation(scenes.load(name), seed=3)
    for _ in range(1000):
        sim.step()
    assert np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))


def test_seed_relays_objects_without_overlap(scene: scenes.Scene) -> None:
    for seed in (1, 2, 3, 59):  # 59: the first draw of this seed dead-ends, the layout re-draws
        sim = Simulation(scene, seed=seed)
        sim2 = Simulation(scene, seed=seed)
        centres = np.array([sim.data.xipos[o.body_id][:2] for o in scene.objects])
        np.testing.assert_array_equal(centres, [sim2.data.xipos[o.body_id][:2] for o in scene.objects])
        for i in range(len(centres)):
            for j in range(i):
                assert np.linalg.norm(centres[i] - centres[j]) > 0.05
        for _ in range(300):
            sim.step()
        # after settling nothing touches anything but the table
        assert all(sim.data.xpos[o.body_id][2] < 0.01 for o in scene.objects)
    assert not np.allclose(
        Simulation(scene, seed=1).data.xipos[scene.objects[0].body_id],
        Simulation(scene, seed=2).data.xipos[scene.objects[0].body_id],
    )


def test_every_seed_gives_a_layout(scene: scenes.Scene) -> None:
    data = scene.make_data()
    for seed in range(1, 400):
        scenes.relayout(scene, data, seed)  # raises if a layout cannot be drawn


def test_objects_rest_without_drift_for_60_s(scene: scenes.Scene) -> None:
    sim = Simulation(scene)
    for _ in range(200):
        sim.step()
    p0 = {o.name: sim.data.xpos[o.body_id].copy() for o in scene.objects}
    for _ in range(60_000):
        sim.step()
    for o in scene.objects:
        assert np.linalg.norm(sim.data.xpos[o.body_id] - p0[o.name]) < 1e-4, o.name


def test_geom_poses_match_mujoco_geom_xmat() -> None:
    """The batched xquat ⊗ geom_quat equals MuJoCo's own geom_xmat (as a quaternion, w ≥ 0)."""
    import mujoco

    sc = scenes.load("romans_cell")
    sim = Simulation(sc, seed=3)
    sim.set_joint_target(sim.q_des + 0.3)
    for _ in range(300):
        sim.step()
    pos, quat = sim.geom_poses()
    ref = np.zeros_like(quat)
    for g in range(sc.mj_model.ngeom):
        mujoco.mju_mat2Quat(ref[g], sim.data.geom_xmat[g])
    sign = np.where(np.sum(quat * ref, axis=1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(quat, sign * ref, atol=1e-12)
    np.testing.assert_array_equal(pos, sim.data.geom_xpos)
