"""Mode ``learned`` in an in-process cell (seed 003 eq. 8-14 on the tick): the handle drawn toward
the demonstrations' mean, the fade, the tank, the dataset's version in the state; the session's
refusal with no demonstrations (``mode_unavailable``, the mode is not entered)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenes
from control.learned import pose_features
from control.rotations import quat_to_matrix
from records.store import Store
from server import protocol as P
from server.cell import SetDemonstrations
from server.demonstrations import R_REST, Demonstration, DemonstrationSet
from server.errors import ConsoleError, ModeUnavailable, OutOfRange
from server.modes.learned import FADE_S, TANK_J
from server.session import Session
from tests.server.cellrig import LocalCell

OFFSET = np.array([0.0, 0.05, 0.0])  # the demonstrations start 5 cm along +y of the home handle


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _demos(p0: np.ndarray, s: np.ndarray, n: int = 4, spread_m: float = 0.0, T: int = 50) -> DemonstrationSet:
    """``n`` straight approaches from ``p0 + OFFSET`` down toward ``s`` (gripper pointing down), the
    k-th shifted by ``k · spread_m`` along x; 2 s each."""
    out = []
    for k in range(n):
        a = p0 + OFFSET + [k * spread_m, 0.0, 0.0]
        b = s + [k * spread_m, 0.0, 0.15]
        u = np.linspace(0.0, 1.0, T)[:, None]
        X = np.hstack([a + u * (b - a), np.zeros((T, 3))])
        out.append(Demonstration(f"d{k}", "wooden_cube", s.copy(), X, 2.0, float(np.linalg.norm(b - a))))
    return DemonstrationSet.of(out)


def _cell(scene: scenes.Scene, tmp_path: Path, **kw: float) -> tuple[LocalCell, np.ndarray, DemonstrationSet]:
    c = LocalCell(scene, tmp_path)
    snap = c.step("c", 5)
    p0 = np.array(snap.master.position)
    s = c.sim.data.xpos[scene.object("wooden_cube").body_id].copy()
    demos = _demos(p0, s, **kw)  # type: ignore[arg-type]
    c.handle("c", SetDemonstrations(demos))
    c.handle("c", P.Mode(type="mode", mode="learned"))
    return c, p0, demos


def test_the_handle_is_drawn_toward_the_demonstrations_mean(scene: scenes.Scene, tmp_path: Path) -> None:
    c, p0, demos = _cell(scene, tmp_path)
    hand = c.snapshot().hand
    snap = c.step("c", 100)
    ms = snap.state_message()["mode_state"]
    assert snap.mode == "learned" and ms["n_demos"] == 4 and ms["dataset_version"] == demos.version
    assert 0.0 < ms["fade"] < 1.0  # fading in over FADE_S
    rows = []
    for _ in range(15):  # 1.5 s, the hand held where it was
        c.handle("c", P.HandPose(type="hand_pose", position=list(hand.position), wxyz=list(hand.wxyz)))
        snap = c.step("c", 100)
        rows.append(snap.state_message())
    last = rows[-1]["mode_state"]
    assert last["fade"] == 1.0 and 0.0 <= last["tank_J"] <= TANK_J
    # first pulled along +y toward the mean's start (5 cm off) against the 300 N/m hand spring
    dy = [r["master"]["position"][1] - p0[1] for r in rows[:5]]
    assert 0.012 < max(dy) < OFFSET[1], dy
    assert max(r["mode_state"]["tau_learn"][1] for r in rows[:3]) > 1.0
    # then drawn down along the mean as the phase advances: the gripper follows the handle
    assert last["phase"] > 0.5 and last["step"] > 0
    assert rows[-1]["master"]["position"][2] - p0[2] < -0.05
    assert rows[-1]["slave"]["position"][2] - p0[2] < -0.05
    assert rows[-1]["mode_state"]["tau_learn"][2] < 0.0


def test_the_cue_fades_out_while_decoupled_and_the_stiffness_follows_the_spread(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    c, _, _ = _cell(scene, tmp_path)
    snap = c.step("c", int(FADE_S * 1000) + 50)
    stiff = snap.state_message()["mode_state"]["stiffness_N_per_m"]
    assert stiff == pytest.approx(500.0, rel=0.02)  # identical demonstrations: Σ = δI, K ≈ K_p0
    phase = snap.state_message()["mode_state"]["phase"]
    assert phase > 0.0
    c.handle("c", P.Clutch(type="clutch", engaged=True))
    snap = c.step("c", int(FADE_S * 1000) + 10)
    ms = snap.state_message()["mode_state"]
    assert ms["fade"] == 0.0 and max(abs(v) for v in ms["tau_learn"]) < 1e-9
    assert ms["phase"] == phase  # the phase's clock holds while decoupled
    c.handle("c", P.Clutch(type="clutch", engaged=False))
    ms = c.step("c", 100).state_message()["mode_state"]
    assert 0.0 < ms["fade"] < 1.0 and ms["phase"] > phase and ms["tank_J"] <= TANK_J  # re-engaged, tank refilled
    # spread demonstrations (±6 cm along x): softer along x, the eigenvalue mean lower
    c2, _, _ = _cell(scene, tmp_path / "b", spread_m=0.04)
    ms2 = c2.step("c", int(FADE_S * 1000) + 50).state_message()["mode_state"]
    assert ms2["stiffness_N_per_m"] < 0.8 * stiff


def test_a_new_dataset_refits_and_the_version_shows(scene: scenes.Scene, tmp_path: Path) -> None:
    c, p0, demos = _cell(scene, tmp_path)
    c.step("c", 60)
    s = c.sim.data.xpos[scene.object("wooden_cube").body_id].copy()
    more = _demos(p0, s, n=6)
    assert more.version != demos.version
    c.handle("c", SetDemonstrations(more))
    ms = c.step("c", 60).state_message()["mode_state"]
    assert ms["n_demos"] == 6 and ms["dataset_version"] == more.version
    assert c.mode._table is not None and c.mode._table.key[0] == more.version


def test_recorded_demonstration_features_match_the_mode_rest(scene: scenes.Scene) -> None:
    # the mode and the demonstrations share the rest orientation: the home handle has zero rotation
    R_home = quat_to_matrix((0.0, 0.0, 1.0, 0.0))
    np.testing.assert_allclose(pose_features(np.zeros(3), R_home, R_REST)[3:], 0.0, atol=1e-12)


def test_entering_learned_without_demonstrations_is_refused_and_changes_nothing(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    store = Store(tmp_path)
    with pytest.raises(ModeUnavailable, match="needs demonstrations.*there are none"):
        Session(scene, clock="lockstep", store=store, mode="learned")
    sess = Session(scene, clock="lockstep", store=store)
    try:
        cid = sess.connect()
        sess.handle(cid, P.TakeControl(type="take_control"))
        with pytest.raises(ModeUnavailable) as err:
            sess.handle(cid, P.Mode(type="mode", mode="learned"))
        assert err.value.code == "mode_unavailable"
        assert sess.step(cid, 5).mode == "teleop"
        # the built-in learned exercise likewise: refused whole, no trial, no reset
        with pytest.raises(ModeUnavailable):
            sess.handle(cid, P.TrialStart(type="trial_start", exercise="seed-learned-cube"))
        snap = sess.step(cid, 5)
        assert snap.mode == "teleop" and not snap.trial.active and snap.t > 0.005
    finally:
        sess.close()


def test_an_execution_ends_at_the_gripper_closing_with_its_information_gain(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    c, _, demos = _cell(scene, tmp_path, spread_m=0.01)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    hand = c.snapshot().hand
    for _ in range(12):  # 1.2 s drawn along the mean
        c.handle("c", P.HandPose(type="hand_pose", position=list(hand.position), wxyz=list(hand.wxyz)))
        ms = c.step("c", 100).state_message()["mode_state"]
    assert ms["executing"] is True and ms["information_gain"] is None
    c.handle("c", P.Gripper(type="gripper", command="close"))
    ms = c.step("c", 60).state_message()["mode_state"]  # the gain job is due within 50 ticks
    assert ms["executing"] is False and ms["fade"] < 1.0  # fading out
    gain = ms["information_gain"]
    assert gain is not None and gain > 0.0
    assert ms["aggregate"] is (gain > 5.0)
    # the gain is eq. 16 of the handle's path against the dataset
    c.handle("c", P.Tune(type="tune", params={"learned_aggregate": "always"}))
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    info = c.cell.trial_summaries[-1]["mode_info"]
    assert info["dataset_version"] == demos.version and info["n_demos"] == 4
    assert info["information_gain"] == gain and info["aggregate"] is True and info["policy"] == "always"


def test_an_execution_shorter_than_a_demonstration_has_no_gain(scene: scenes.Scene, tmp_path: Path) -> None:
    c, _, _ = _cell(scene, tmp_path)
    hand = c.snapshot().hand
    c.handle("c", P.HandPose(type="hand_pose", position=list(hand.position), wxyz=list(hand.wxyz)))
    c.step("c", 300)
    c.handle("c", P.Gripper(type="gripper", command="close"))
    ms = c.step("c", 200).state_message()["mode_state"]
    assert ms["executing"] is False and ms["information_gain"] is None


def test_the_box_fixture_stands_the_cube_16_cm_up_until_a_plain_reset(scene: scenes.Scene, tmp_path: Path) -> None:
    c = LocalCell(scene, tmp_path)
    z0 = c.step("c", 5).objects["wooden_cube"].position[2]
    c.handle("c", P.Reset(type="reset", fixture="box"))
    snap = c.step("c", 500)  # it settles on the box and stays
    cube = snap.objects["wooden_cube"].position
    assert cube[2] - z0 == pytest.approx(0.16, abs=0.003)
    at = int(scene.mj_model.body("box_fixture").mocapid[0])
    box = c.sim.data.mocap_pos[at]
    assert np.linalg.norm(np.asarray(cube[:2]) - box[:2]) < 0.01  # on top, centred
    c.handle("c", P.Reset(type="reset"))
    snap = c.step("c", 200)
    assert snap.objects["wooden_cube"].position[2] == pytest.approx(z0, abs=0.003) and c.sim.data.mocap_pos[at][2] < -2


def test_the_demonstrate_substate_makes_the_master_fully_compliant(scene: scenes.Scene, tmp_path: Path) -> None:
    c, _, _ = _cell(scene, tmp_path)
    st = c.step("c", 300).state_message()
    assert st["mode_state"]["substate"] == "execute" and np.abs(st["tau"]).max() > 0.5
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="demonstrate"))
    st = c.step("c", 5).state_message()
    assert st["mode_state"]["substate"] == "demonstrate" and np.abs(st["tau"]).max() == 0.0
    c.handle("c", P.Reset(type="reset"))  # kept across resets
    assert c.step("c", 5).state_message()["mode_state"]["substate"] == "demonstrate"
    c.handle("c", P.ModeSubstate(type="mode_substate", substate="execute"))
    ms = c.step("c", 300).state_message()["mode_state"]
    assert ms["substate"] == "execute" and 0.0 < ms["fade"] <= 1.0  # a new execution fades in


def test_a_substate_the_mode_lacks_is_a_bad_message(scene: scenes.Scene, tmp_path: Path) -> None:
    from server.errors import BadMessage

    sess = Session(scene, clock="lockstep", store=Store(tmp_path))
    try:
        cid = sess.connect()
        sess.handle(cid, P.TakeControl(type="take_control"))
        with pytest.raises(BadMessage, match="mode 'teleop' has no sub-state 'demonstrate'; it has none") as err:
            sess.handle(cid, P.ModeSubstate(type="mode_substate", substate="demonstrate"))
        assert err.value.code == "bad_message" and sess.step(cid, 2).mode == "teleop"
    finally:
        sess.close()


def test_by_projection_the_phase_waits_for_an_operator_who_holds_back(scene: scenes.Scene, tmp_path: Path) -> None:
    phases = {}
    for how in ("time", "projection"):
        c, _, _ = _cell(scene, tmp_path / how)
        c.handle("c", P.Tune(type="tune", params={"learned_phase": how, "assist_mode_cue": False}))  # no pull
        hand = c.snapshot().hand
        held = (np.asarray(hand.position) + [0.0, 0.03, 0.0]).tolist()  # a first motion, then still
        for _ in range(25):  # 2.5 s, longer than the demonstrations
            c.handle("c", P.HandPose(type="hand_pose", position=held, wxyz=list(hand.wxyz)))
            c.step("c", 100)
        phases[how] = c.mode._step
    assert phases["time"] == 49  # time ran the phase to the end
    assert phases["projection"] <= 5  # the handle is still near the path's start


def test_the_perceived_context_is_the_camera_arms_estimate(scene: scenes.Scene, tmp_path: Path) -> None:
    c, _, _ = _cell(scene, tmp_path)
    c.handle("c", P.Tune(type="tune", params={"learned_context": "perceived"}))
    c.step("c", 400)
    est = c.cell.camera_arm.estimate("wooden_cube")
    true = c.sim.data.xpos[scene.object("wooden_cube").body_id]
    assert c.mode.current_target_source() == "camera" and c.mode._table is not None
    fitted_at = np.asarray(c.mode._table.key[2]) * 0.005
    if est is not None:  # the tracker has it: the context is its estimate, on the 5 mm grid
        np.testing.assert_allclose(fitted_at, np.round(np.asarray(est) / 0.005) * 0.005, atol=1e-9)
    assert np.linalg.norm(fitted_at - true) < 0.05


_OFF = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}


def _demonstrate(sess: Session, cid: str, goal: np.ndarray, operator: str) -> str:
    """One demonstration by ``operator`` from the home pose to ``goal`` (1.2 s), the gripper closed; its id."""
    sess.handle(cid, P.Reset(type="reset", seed=0))
    n = len(sess.trial_summaries)
    sess.handle(cid, P.TrialStart(type="trial_start", task="cube", tags=("demonstration",), operator=operator))
    hand = sess.step(cid, 30).state_message()["hand"]
    start = np.array(hand["position"])
    for k in range(1, 121):
        sess.handle(cid, P.HandPose(type="hand_pose", position=(start + (goal - start) * k / 120).tolist(),
                                    wxyz=hand["wxyz"]))  # fmt: skip
        sess.step(cid, 10)
    sess.handle(cid, P.Gripper(type="gripper", command="close"))
    sess.step(cid, 100)
    sess.handle(cid, P.TrialStop(type="trial_stop"))
    for _ in range(100):
        if len(sess.trial_summaries) > n:
            break
        sess.step(cid, 10)
    return str(sess.trial_summaries[-1]["id"])


def test_a_store_dataset_and_a_live_T_choose_the_demonstrations_and_the_state_names_them(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    store = Store(tmp_path)
    sess = Session(scene, clock="lockstep", store=store)
    try:
        cid = sess.connect()
        sess.handle(cid, P.TakeControl(type="take_control"))
        sess.handle(cid, P.Tune(type="tune", params=_OFF))
        cube = np.array(sess.step(cid, 5).state_message()["objects"]["wooden_cube"]["position"])
        ana = _demonstrate(sess, cid, cube + [0.0, -0.02, 0.12], "ana")
        _demonstrate(sess, cid, cube + [0.0, 0.02, 0.12], "ben")
        store.define_dataset("by-ana", {"operator": "ana"})
        # bad input first: an unknown dataset (or version), a dataset for a mode that has none,
        # a version without a dataset: refused, the mode not entered
        for bad, code in (
            ({"mode": "learned", "dataset": "nope"}, "unknown_dataset"),
            ({"mode": "learned", "dataset": "by-ana", "dataset_version": 2}, "unknown_dataset"),
            ({"mode": "teleop", "dataset": "by-ana"}, "bad_message"),
        ):
            with pytest.raises(ConsoleError) as err:
                sess.handle(cid, P.Mode(type="mode", **bad))  # type: ignore[arg-type]
            assert err.value.code == code, bad
        with pytest.raises(ValueError, match="dataset_version needs dataset"):
            P.Mode(type="mode", mode="learned", dataset_version=1)
        assert sess.step(cid, 5).mode == "teleop"
        # every tagged demonstration of the scene by default; the dataset's alone when chosen
        sess.handle(cid, P.Mode(type="mode", mode="learned"))
        ms = sess.step(cid, 5).state_message()["mode_state"]
        assert ms["n_demos"] == 2 and ms["dataset"] is None
        sess.handle(cid, P.Mode(type="mode", mode="learned", dataset="by-ana"))
        ms = sess.step(cid, 5).state_message()["mode_state"]
        assert ms["n_demos"] == 1 and ms["dataset"] == {"name": "by-ana", "version": 1}
        assert sess._demos is not None and sess._demos.trial_ids == (ana,)
        # a dataset whose trials hold no demonstration: mode_unavailable, naming the dataset
        store.define_dataset("by-carl", {"operator": "carl"})
        with pytest.raises(ModeUnavailable, match=r"the trials of dataset 'by-carl' \(version 1\)"):
            sess.handle(cid, P.Mode(type="mode", mode="learned", dataset="by-carl"))
        assert sess.step(cid, 5).state_message()["mode_state"]["dataset"] == {"name": "by-ana", "version": 1}
        # an execution's summary names the dataset it ran on
        sess.handle(cid, P.TrialStart(type="trial_start", task="cube"))
        sess.step(cid, 50)
        sess.handle(cid, P.TrialStop(type="trial_stop"))
        for _ in range(100):
            if sess.trial_summaries[-1].get("mode_info"):
                break
            sess.step(cid, 10)
        assert sess.trial_summaries[-1]["mode_info"]["dataset"] == {"name": "by-ana", "version": 1}
        # T is live: the dataset's demonstrations resampled to 50 steps, a new version, a new fit
        v = sess.step(cid, 5).state_message()["mode_state"]["dataset_version"]
        with pytest.raises(OutOfRange, match="whole number"):
            sess.handle(cid, P.Tune(type="tune", params={"learned_T": 50.5}))
        assert sess._demos.X.shape[1] == 200 and sess.tuning["learned_T"] == 200
        sess.handle(cid, P.Tune(type="tune", params={"learned_T": 50}))
        ms = sess.step(cid, 120).state_message()["mode_state"]
        assert ms["dataset_version"] != v and ms["n_demos"] == 1
        assert sess._demos.X.shape[1] == 50 and sess._demos.trial_ids == (ana,)
        assert sess._plan is not None and len(sess._plan["mean"]) == 50
        # an exercise may name its dataset: back to every demonstration, then the exercise's
        sess.handle(cid, P.Mode(type="mode", mode="learned"))
        assert sess.step(cid, 5).state_message()["mode_state"]["dataset"] is None
        store.put_exercise(
            "ana-led", {"name": "ana-led", "task": "cube", "mode": "learned", "dataset": "by-ana"}, create=True
        )
        sess.handle(cid, P.TrialStart(type="trial_start", exercise="ana-led"))
        ms = sess.step(cid, 5).state_message()["mode_state"]
        assert ms["dataset"] == {"name": "by-ana", "version": 1} and ms["n_demos"] == 1
    finally:
        sess.close()
