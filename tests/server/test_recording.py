"""A trial's record from a real cell: every tick's row, the mode's segments, the commands, the events."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenes
from control.rotations import quat_to_matrix
from records import columns as rc
from records.reader import read_record
from server import protocol as P
from server.cell import Cell, CellSpec, SetControlled, SetTuning

DOWN = [0.0, 1.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _cell(scene: scenes.Scene, tmp_path: Path) -> Cell:
    cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=tmp_path))
    cell.submit(SetControlled(True))
    return cell


def test_every_tick_is_recorded_with_its_values(scene: scenes.Scene, tmp_path: Path) -> None:
    cell = _cell(scene, tmp_path)
    cell.submit(P.TrialStart(type="trial_start", task="cube", operator="ada", tags=("demonstration",)))
    cell.submit(P.HandPose(type="hand_pose", position=[0.5, 0.05, 0.5], wxyz=DOWN))
    snaps = []
    for _ in range(300):
        cell.tick()
        snaps.append(cell.publish())
    cell.submit(P.Mode(type="mode", mode="fixed"))  # a mode switch mid-trial: a new segment
    cell.run(200)
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.run(1)
    begun = [p for k, p in cell.take_events() if k == "trial_begun"]
    assert len(begun) == 1 and begun[0]["operator"] == "ada" and begun[0]["tags"] == ["demonstration"]
    summary = cell.trial_summaries[-1]
    assert summary["status"] == "complete" and summary["id"] == begun[0]["id"]
    rec = read_record(Path(summary["record"]))
    assert rec.summary is not None and rec.summary["reason"] == "stopped"
    a, b = rec.segments
    assert (a.mode, b.mode) == ("teleop", "fixed")
    assert b.columns[-2:] == ["mode_alignment_rad", "mode_distance_m"]
    assert a.columns[: len(rc.base_columns())] == rc.base_columns()
    assert len(a.ticks) == 300 and len(b.ticks) == 200 and b.ticks[0] == a.ticks[-1] + 1
    assert rec.rows == summary["ticks"]
    # the row of tick k holds the snapshot of tick k (float32)
    k = 150
    s = snaps[k]
    i = int(np.searchsorted(a.ticks, s.tick))
    assert a.ticks[i] == s.tick

    def col(name: str) -> float:
        return float(a.column(name)[i])

    assert np.allclose([col(f"q{j}") for j in range(1, 7)], s.q, atol=1e-6)
    assert np.allclose([col(c) for c in rc.pose("slave")[:3]], s.slave.position, atol=1e-6)
    q_rec = np.array([col(c) for c in rc.pose("master")[3:]])
    assert np.allclose(quat_to_matrix(q_rec), quat_to_matrix(np.asarray(s.master.wxyz)), atol=1e-5)
    assert np.allclose([col(c) for c in rc.wrench("tau_c")], s.tau_c, atol=1e-5)
    assert col("H") == pytest.approx(s.H, rel=1e-5, abs=1e-7)
    cube = s.objects["wooden_cube"]
    assert np.allclose([col(c) for c in rc.pose("obj_wooden_cube")[:3]], cube.position, atol=1e-6)
    # the applied commands and the trial's own events, each at its tick
    kinds = [(e[1], e[2].get("type")) for e in rec.events]
    assert ("command", "hand_pose") in kinds and ("command", "mode") in kinds and ("command", "trial_stop") in kinds
    assert kinds[0] == ("command", "trial_start") or ("trial_start", None) in kinds
    assert rec.meta["scene"] == "romans_cell" and rec.meta["layout"]["objects"]


def test_a_failed_recording_keeps_the_loop_running_and_says_so(scene: scenes.Scene, tmp_path: Path) -> None:
    blocker = tmp_path / "data"
    blocker.write_text("a file where the data directory should be")
    cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=blocker))
    cell.submit(SetControlled(True))
    cell.submit(P.TrialStart(type="trial_start", task="cube"))
    snap = cell.run(100)
    assert snap.tick == 100 and snap.recording.state == "failed" and snap.recording.message
    events = dict(cell.take_events())
    assert "recording_failed" in events
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.run(1)
    assert cell.trial_summaries[-1]["status"] == "incomplete"


def test_assistance_off_gives_tau_zero_and_is_recorded(scene: scenes.Scene, tmp_path: Path) -> None:
    from server import tuning

    cell = _cell(scene, tmp_path)
    off = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
    cell.submit(SetTuning(tuning.validate(cell.tuning, off)))
    cell.submit(P.TrialStart(type="trial_start", task="cube", tags=("demonstration",)))
    cell.submit(P.HandPose(type="hand_pose", position=[0.5, 0.3, 0.6], wxyz=DOWN))  # far: damping and cues act
    for _ in range(200):
        cell.tick()
        s = cell.publish()
        assert np.array_equal(s.tau, np.zeros(6)) and np.array_equal(s.vibration, np.zeros(4))
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.run(1)
    rec = read_record(Path(cell.trial_summaries[-1]["record"]))
    assert rec.meta["assistance"] == {"constraints": False, "guidance": False, "mode_cue": False}
    assert np.all(rec.segments[0].values[:, rec.segments[0].columns.index("tau_fx")] == 0)


@pytest.mark.parametrize("mode", ["teleop", "guided", "fixed", "integral"])
def test_recorded_rows_equal_the_tick_by_tick_reference_in_every_mode(
    scene: scenes.Scene, tmp_path: Path, mode: str
) -> None:
    """The writer builds rows from references to the tick's arrays, a flush later: a mode that
    changed an output array after its tick would show here as a row unlike its tick's reference."""
    cell = _cell(scene, tmp_path)
    cell.submit(P.Mode(type="mode", mode=mode))
    cell.run(1)
    cell.submit(P.TrialStart(type="trial_start", task="all"))
    want = []
    for k in range(300):
        if k % 10 == 0:
            cell.submit(P.HandPose(type="hand_pose", position=[0.5, 0.05 + 1e-3 * k, 0.5 - 5e-4 * k], wxyz=DOWN))
        if k == 150:
            cell.submit(P.Clutch(type="clutch", engaged=True))
        if k == 170:
            cell.submit(P.Clutch(type="clutch", engaged=False))
        cell.tick()
        rec = cell.recording
        assert rec is not None
        decoupled = cell.clutch or cell.estop or cell.hold or not cell._controlled
        want.append(rec.reference_row(cell, cell._out, cell.tau_h, decoupled))
        assert cell.monitor.observe(cell.sim) == cell.monitor._observe_reference(cell.sim)
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.tick()
    segs = read_record(Path(cell.trial_summaries[-1]["record"])).segments
    got = np.concatenate([sg.values for sg in segs])[-300:]
    assert segs[-1].mode == mode and got.shape == (300, len(segs[-1].columns))
    # float32 of the float64 reference; quaternions by scipy's extraction (1e-7 of matrix_to_quat's)
    np.testing.assert_allclose(got, np.array(want).astype(np.float32), rtol=1e-6, atol=1e-6)
    assert got[:, segs[-1].columns.index("clutch")].sum() == 20


def test_object_states_agree_with_their_reference_in_the_bin(scene: scenes.Scene, tmp_path: Path) -> None:
    import mujoco

    cell = _cell(scene, tmp_path)
    # an object dropped inside the bin: in_bin by both
    sim = cell.sim
    o = scene.object("wooden_cube")
    sim.data.qpos[o.qpos_adr : o.qpos_adr + 3] = sim.data.site_xpos[scene.bin_site_id]
    mujoco.mj_forward(scene.mj_model, sim.data)
    got_states = cell.monitor.observe(sim)
    assert got_states == cell.monitor._observe_reference(sim) and "wooden_cube" in got_states[2]


def test_pushing_the_gripper_into_the_table_is_a_recorded_collision(scene: scenes.Scene, tmp_path: Path) -> None:
    cell = _cell(scene, tmp_path)
    cell.submit(P.TrialStart(type="trial_start", task="cube"))
    cell.run(300)
    assert cell.trial is not None and cell.trial.collisions == 0  # at home: no contact counts
    cell.submit(P.HandPose(type="hand_pose", position=[0.45, 0.25, -0.08], wxyz=DOWN))  # below the table top
    for _ in range(6000):
        cell.tick()
        if cell.trial.collisions:
            break
    cell.run(200)
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.run(1)
    summary = cell.trial_summaries[-1]
    assert summary["collisions"] >= 1 and summary["collision_s"] > 0
    (seg,) = read_record(Path(summary["record"])).segments
    flags = seg.column("collision")
    assert flags[:300].sum() == 0 and flags.sum() > 0
    assert flags.sum() * 1e-3 == pytest.approx(summary["collision_s"], abs=2e-3)


def test_the_builders_tick_layout_is_the_kernels() -> None:
    from control import kernels
    from server import recording

    assert recording._TICK_NUMBERS == kernels.RECORD_TICK_NUMBERS


def test_the_builder_copies_a_non_contiguous_array_the_slow_way_and_checks_the_count() -> None:
    """``bytes.join`` refuses a strided view (TypeError): the builder then copies value by value,
    with the same rows; a capture of the wrong size is a ServerFault, not a shifted row."""
    import types

    from server import recording
    from server.errors import ServerFault

    nq = 20
    rec = types.SimpleNamespace(_qadr=np.arange(14, dtype=np.int64), _obj_adr=(13,), _nq=nq)
    b = recording._RowBuilder(rec, None, ("joint_limits",), recording._N_BASE + 1 + 7)  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))

    def capture(tau: np.ndarray) -> list[object]:
        qpos = rng.normal(size=nq)
        p = rng.normal(size=3)
        return [qpos.tobytes(), p, R, p, R, p, R, tau, tau, tau, tau, rng.normal(size=4)]

    tau = rng.normal(size=12)
    arrays = capture(tau[::2].copy()) + capture(tau[1::2].copy())
    strided = arrays[:7] + [tau[::2]] + arrays[8:]  # the same values, one array a strided view
    with pytest.raises(TypeError):
        b"".join([tau[::2]])
    scalars = [(0.5, True, False, False, False, False, 0.1)] * 2
    fast = b(arrays, scalars, [])
    slow = b(strided, scalars, [])
    np.testing.assert_array_equal(fast, slow)
    with pytest.raises(ServerFault):
        b(arrays[:-1], scalars, [])


def test_the_record_holds_the_trials_start_state_and_it_restores_the_physics(
    scene: scenes.Scene, tmp_path: Path
) -> None:
    """The ``start_state`` blob: the cell before the trial's first tick steps. MuJoCo's part, set
    into a fresh ``MjData``, is the state exactly (positions, velocities, time)."""
    import pickle

    import mujoco

    from records.reader import read_blobs
    from server.recording import StartState

    cell = _cell(scene, tmp_path)
    cell.submit(P.HandPose(type="hand_pose", position=[0.52, 0.04, 0.48], wxyz=DOWN))
    cell.run(200)  # moving: velocities and warm starts are not zero
    d = cell.sim.data
    before = (d.qpos.copy(), d.qvel.copy(), float(d.time), cell.master_state.p.copy(), cell.tick_count)
    cell.submit(P.TrialStart(type="trial_start", task="cube"))
    cell.run(50)
    cell.submit(P.TrialStop(type="trial_stop"))
    cell.run(1)
    path = Path(cell.trial_summaries[-1]["record"])
    (head, data), *_ = [(h, b) for h, b in read_blobs(path) if h["kind"] == "start_state"]
    start = pickle.loads(data)
    assert isinstance(start, StartState) and head["tick"] == start.tick == before[4]
    assert start.t == before[2] and start.mode == "teleop" and start.controlled and not start.clutch
    np.testing.assert_array_equal(start.master_p, before[3])
    fresh = mujoco.MjData(scene.mj_model)
    start.restore_physics(scene.mj_model, fresh)
    np.testing.assert_array_equal(fresh.qpos, before[0])
    np.testing.assert_array_equal(fresh.qvel, before[1])
    assert fresh.time == before[2]
    rec = read_record(path)
    assert rec.segments[0].ticks[0] == start.tick + 1  # the first row: the next tick, after its step
