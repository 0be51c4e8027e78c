"""The cell: the tick pipeline of one session (simulation, master, mode, camera arm, trials).

The cell takes validated commands and turns them, one 1 ms tick at a time, into snapshots and
events. It never sees a client, a socket or a wall clock (``server/cell_host.py`` runs it in its
own process and paces it; ``server/session.py`` is the client-facing side). Tests may drive one
in-process.

Inputs (``submit``), applied in order at the start of the next tick:

- the motion and scene messages of ``server.protocol`` (``hand_pose``, ``hand_wrench``,
  ``clutch``, ``gripper``, ``estop``, ``mode``, ``reset``, ``select_object``, ``scan``,
  ``plan_reset``, ``trial_start``, ``trial_stop``), already validated by the session;
- :class:`SetControlled` (someone holds control), :class:`SetWatchdog` (the controller went
  silent: hold the slave) and :class:`SetTuning` (a whole validated tuning), which the session
  derives from its clients.

Every input is one the tick consumes, so a seed and a sequence of inputs give the same states.
Slow work goes through the cell's :class:`server.jobs.JobRunner` (synchronous in ``fast`` and
``lockstep``).

Outputs: :meth:`pack` writes the snapshot of now into a fixed block (``server.snapshot_frame``),
:meth:`publish` also returns it as an immutable :class:`server.snapshot.Snapshot`; ``events`` lists
what changed rarely and is too large for every snapshot (a new perception state, a new plan
message, a finished trial), for the host to forward.

One tick (``shared/DESIGN.md``): apply the inbox; hand model → τ_h; integrate the master with the
last tick's feedback; the mode turns master state into a slave twist and the next feedback; DLS →
joint targets; MuJoCo step; slow-work jobs due at this tick; record.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pickle
from collections import deque
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import scenes
from control import assistance, dls, master
from control import params as tunables
from control.lazy import kernels
from control.rotations import matrix_to_quat, quat_to_matrix
from records.store import default_data_dir, new_trial_id
from server import camera_arm as camera_arm_mod
from server import protocol as P
from server import reexecute
from server import tuning as tuning_mod
from server.demonstrations import DemonstrationSet
from server.jobs import JobRunner, Later, register_scene
from server.loop import DT, HealthMeter
from server.metrics import ObjectMonitor, ObjectStates, TickRecord, Trial
from server.modes import MODES, Mode, ModeOutput, TickInput
from server.perceive import PerceptionRunner
from server.recording import StartState, TrialRecording, command_event, trial_meta
from server.sim import Simulation
from server.snapshot import RecordingStatus, Snapshot
from server.snapshot_frame import Layout, Packer, Unpacker

logger = logging.getLogger(__name__)
H_BLOCK = 0.3  # cost above which the slave may not move further up H (control.dls.block_deeper)
JOINT_MARGIN_RAD = float(np.radians(0.5))
PERCEPTION_CHECK_TICKS = 100  # every 0.1 s: drop the candidates of objects that moved
TASK_OBJECTS = {"cube": ("wooden_cube",), "all": None}


@dataclass(frozen=True)
class SetControlled:
    """Someone holds control (False: nobody; the master is decoupled)."""

    controlled: bool


@dataclass(frozen=True)
class SetWatchdog:
    """The controller has been silent past the watchdog (realtime): hold the slave."""

    hold: bool


@dataclass(frozen=True)
class SetTuning:
    """The session's whole validated tuning (``server.tuning``)."""

    tuning: dict[str, Any]


@dataclass(frozen=True)
class SetDemonstrations:
    """The demonstrations a mode with ``needs_demonstrations`` runs on (``server.demonstrations``),
    loaded from the store by the session; sent before the ``mode`` message that needs them."""

    demos: DemonstrationSet


KEPT_BLOB = "kept"  # the record's blob of an applied SetKept (its pickled bytes)


@dataclass(frozen=True)
class SetKept:
    """What an earlier cell's mode ``mode`` kept (``Mode.kept``, pickled), from the store: taken
    over when the mode is entered (``Mode.restore``; an instance that has learned further keeps
    its own). Sent after the demonstrations it belongs to."""

    mode: str
    blob: bytes


@dataclass(frozen=True)
class StartExercise:
    """Start a trial of an exercise (``server.exercises``; the session has set its mode, tuning and
    seed by the commands before this one): ``start`` with its task, ended ``time_limit`` after
    ``time_limit_s`` of simulated time."""

    start: P.TrialStart
    exercise: str
    time_limit_s: float


CellCommand = (
    P.HandPose
    | P.HandWrench
    | P.Clutch
    | P.Gripper
    | P.EStop
    | P.Mode
    | P.Reset
    | P.SelectObject
    | P.Scan
    | P.PlanReset
    | P.ModeSubstate
    | P.TrialStart
    | P.TrialStop
    | SetControlled
    | SetWatchdog
    | SetTuning
    | SetDemonstrations
    | SetKept
    | StartExercise
)


@dataclass(frozen=True)
class CellSpec:
    """Everything a cell is built from (picklable: it crosses into the cell process)."""

    scene: str
    clock: str = "realtime"
    seed: int = 0
    session_id: str = "cell"
    data_dir: Path | None = None
    mode: str = "teleop"
    objects: tuple[str, ...] | None = None
    scan: bool = False
    tuning: dict[str, Any] = field(default_factory=dict)
    estop: bool = False
    first_trial_index: int = 0  # trials already recorded by this session (a restarted cell goes on counting)
    owner_pid: int | None = None  # the console process whose store indexes this cell's records


def default_master_params(p_s: np.ndarray, R_s: np.ndarray) -> master.MasterParams:
    """The virtual master's workspace covers the cell at scale 1 (table, objects and bin)."""
    return master.MasterParams(
        workspace_center_m=(0.55, -0.15, 0.32),
        workspace_half_extents_m=(0.45, 0.62, 0.42),
        rest_orientation_wxyz=tuple(matrix_to_quat(R_s).tolist()),  # type: ignore[arg-type]
        max_tilt_rad=np.radians(150.0),
    )


def scene_regions(
    scene: scenes.Scene, bin_offset_m: tuple[float, float] = (0.0, 0.0)
) -> dict[str, dict[str, list[float]]]:
    """The wire ``regions`` of a scene (``hello`` and the session summary, ``docs/protocol.md``): boxes in W, m.

    ``bin``: the scene's bin region (its site ``SceneSpec.bin_site``, what counts as in the bin);
    ``workspace``: the virtual master's workspace (:func:`default_master_params`), felt as walls.
    Each is ``{"center_m": [x, y, z], "half_m": [hx, hy, hz]}``.
    """
    data = scene.make_data()
    s = scene.bin_site_id
    R = np.asarray(data.site_xmat[s], dtype=float).reshape(3, 3)
    bin_half = np.abs(R) @ np.asarray(scene.mj_model.site_size[s], dtype=float)
    centre = np.asarray(data.site_xpos[s], dtype=float) + (*bin_offset_m, 0.0)
    mp = default_master_params(np.zeros(3), np.eye(3))
    return {
        "bin": {"center_m": [float(x) for x in centre], "half_m": [float(x) for x in bin_half]},
        "workspace": {
            "center_m": [float(x) for x in mp.workspace_center_m],
            "half_m": [float(x) for x in mp.workspace_half_extents_m],
        },
    }


class Cell:
    """One simulated cell with its master, mode, camera arm, perception and trials (single-threaded)."""

    def __init__(self, scene: scenes.Scene, spec: CellSpec, jobs: JobRunner | None = None) -> None:
        register_scene(scene)
        self.scene = scene
        self.spec = spec
        self.id = spec.session_id
        self.clock = spec.clock
        self.seed = int(spec.seed)
        self.present = spec.objects if spec.objects is not None else tuple(o.name for o in scene.objects)
        self.data_dir = Path(spec.data_dir) if spec.data_dir is not None else default_data_dir()
        self.dt = DT
        self.owner_pid = spec.owner_pid if spec.owner_pid is not None else os.getpid()
        self.recording: TrialRecording | None = None
        #: every trial is recorded; ``bench/bench_recording.py`` turns this off for its baseline only
        self.records_trials = True
        self._recording_status = RecordingStatus()
        self._failure_reported: str | None = None
        self.jobs = jobs if jobs is not None else JobRunner()
        self.jobs.on_applied = self.on_job_applied
        self._inbox: deque[Any] = deque()
        self.meter = HealthMeter()
        arm = scene.gripper_arm
        # the slave's command bounds: the arm's joint limits, the Viper s850's speed limits (control.dls)
        self.slave_limits = dls.SlaveLimits(
            q_min_rad=tuple(arm.q_min.tolist()),
            q_max_rad=tuple(arm.q_max.tolist()),
            margin_rad=JOINT_MARGIN_RAD,
            dt_s=DT,
            H_block=H_BLOCK,
        )
        self.events: list[tuple[str, Any]] = []
        self._trial_counter = spec.first_trial_index
        self._trial_seq = 0
        self._trial_summary: dict[str, Any] | None = None
        self.trial_summaries: list[dict[str, Any]] = []
        self.sim = Simulation(scene, seed=self.seed, objects=self.present)
        self.monitor = ObjectMonitor(scene)
        self.tuning: tuning_mod.Tuning = dict(spec.tuning) if spec.tuning else tuning_mod.defaults()
        self.perception = PerceptionRunner(scene, self.jobs)
        self.camera_arm = camera_arm_mod.CameraArm(scene, self.jobs, seed=self.seed)
        self._scan_wanted = bool(spec.scan)
        self.demonstrations: DemonstrationSet | None = None  # for modes with needs_demonstrations
        self._substates: dict[str, str] = {}  # mode -> its sub-state (mode_substate), kept across resets
        #: mode -> what an earlier cell's instance kept (SetKept, from the store), restored on entry
        self._stored_kept: dict[str, Any] = {}
        self._kept: dict[str, Any] = {}  # mode -> what its last instance kept (Mode.kept), for the next
        self.selected_object: str | None = None
        self._mode_name = spec.mode
        self._controlled = False
        self._hold = False
        self._estop = bool(spec.estop)
        self._perception_seq = -1
        self._plan_key: str | None = None
        self._plan_msg: dict[str, Any] | Later | None = None
        self.assistance = tunables.apply(assistance.AssistanceParams(), self.tuning)
        model = self.sim.model
        self._object_bodies = tuple((o.name, int(o.body_id)) for o in scene.objects)
        self._object_body_ids = np.array([b for _, b in self._object_bodies], dtype=np.int64)
        self._packer = Packer(Layout(int(model.ngeom), int(model.nq), tuple(o.name for o in scene.objects)))
        self._unpacker = Unpacker()
        self._packs = 0
        self._snap_cached: tuple[int, Snapshot] | None = None
        self._plan_sent: dict[str, Any] | Later | None = None
        self._reset_state(self.seed)

    # ------------------------------------------------------------------ inputs
    def submit(self, cmd: Any) -> None:
        """Queue a validated command for the next tick."""
        self._inbox.append(cmd)

    def run(self, n: int) -> Snapshot:
        """Advance ``n`` ticks and return the snapshot after the last (in-process use and lockstep)."""
        for _ in range(n):
            self.tick()
        return self.publish()

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def mode_name(self) -> str:
        return self._mode_name

    def close(self, reason: str = "session_closed") -> None:
        if self.trial is not None:
            self._finish_trial(reason, wait=True)

    @property
    def mode_output(self) -> ModeOutput:
        """The last tick's mode output."""
        return self._out

    @property
    def clutch(self) -> bool:
        return self._clutch

    @property
    def estop(self) -> bool:
        return self._estop

    @property
    def hold(self) -> bool:
        return self._hold

    @property
    def controlled(self) -> bool:
        """Someone holds control (else the master is decoupled)."""
        return self._controlled

    def _nearest_object(self) -> str | None:
        """The object on the table nearest to the gripper (horizontally), or None."""
        p_s, _ = self.sim.tcp_pose()
        best, best_d = None, np.inf
        for n in self.present:
            o = self.scene.object(n)
            d = float(np.linalg.norm(self.sim.data.xpos[o.body_id][:2] - p_s[:2]))
            if d < best_d:
                best, best_d = n, d
        return best

    # ------------------------------------------------------------------ perception
    def _needs_perception(self) -> bool:
        return self._scan_wanted or self._mode.needs_perception

    def _ensure_perception(self) -> None:
        if self.perception.state.status == "none" and self._needs_perception():
            self.perception.run(self.sim.data, self.present)

    # ------------------------------------------------------------------ state
    def _new_mode(self, name: str) -> None:
        old = getattr(self, "_mode", None)
        if old is not None:
            self._kept[old.name] = old.kept()
        self._mode_name = name
        self._mode = MODES[name](self.scene)
        self._mode.tune(self.tuning)
        if self._mode.needs_demonstrations:
            self._mode.set_demonstrations(self.demonstrations)
        for kept in (self._stored_kept.get(name), self._kept.get(name)):  # the newer stays (restore)
            if kept is not None:
                self._mode.restore(kept)
        sub = self._substates.get(name)
        if sub is not None:
            self._mode.set_substate(sub)
        self._ensure_perception()
        if self._mode.selects_object and self.selected_object is None:
            self.selected_object = self._nearest_object()

    def _reset_state(
        self, seed: int, fixture: str | None = None, bin_offset_m: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        """Scene reset: home pose, objects laid by ``seed`` (and a ``fixture``, ``server.sim.FIXTURES``;
        the bin moved by ``bin_offset_m``); the mode, tuning and e-stop are kept."""
        self.sim.reset(seed, self.present, fixture, bin_offset_m)
        self.seed = seed
        self.fixture = fixture
        self.bin_offset_m = (float(bin_offset_m[0]), float(bin_offset_m[1]))
        self._holding = False  # the gripper holds an object (updated every PERCEPTION_CHECK_TICKS)
        self.perception.clear()
        self.camera_arm.reset(self.sim.data)
        if self.selected_object not in self.present:
            self.selected_object = None
        p_s, R_s = self.sim.tcp_pose()
        self.master_params = default_master_params(p_s, R_s)
        self.master_state = master.MasterState(p=p_s.copy(), R=R_s.copy(), v=np.zeros(6))
        self.p_hand, self.R_hand = p_s.copy(), R_s.copy()
        self.hand_wrench_override: np.ndarray | None = None
        self.tau_h = np.zeros(6)
        self.tau_prev = np.zeros(6)
        self._clutch = False
        self.tick_count = 0
        self.trial: Trial | None = None
        self._trial_deadline: float | None = None  # an exercise's time limit (simulated s)
        self._trial_exercise: str | None = None
        self._new_mode(self._mode_name)
        self._inp = self._tick_input(decoupled=True)
        self._mode.reset(self._inp)
        self._out: ModeOutput = self._mode.update(self._inp)
        self.tau_prev = self._out.tau
        self.publish()

    def _target(self) -> np.ndarray | None:
        """The selected object's centre, from where the mode takes it (``Mode.target_source``)."""
        name = self.selected_object
        source = self._mode.current_target_source()
        if name is None or source == "none":
            return None
        if source == "truth":  # the simulation's body position (a demonstration's context)
            return self.sim.data.xpos[self.scene.object(name).body_id].copy()
        if source == "camera":  # seed 000 §IV: the planner works with the camera arm's estimates (30 Hz, noisy)
            est = self.camera_arm.estimate(name)
            if est is not None:
                return est
        target = self.perception.state.object_centres.get(name)
        if target is None:  # not seen by the scan (yet): the object's pose as shown on the page
            o = self.scene.object(name)
            target = np.mean(self.sim.data.geom_xpos[list(o.geom_ids)], axis=0)
        return target

    def _tick_input(self, decoupled: bool) -> TickInput:
        sim = self.sim
        p_s, R_s = sim.tcp_pose()
        ms = self.master_state
        per = self.perception.state
        return TickInput(
            t=sim.t,
            dt=DT,
            q=sim.q,
            p_s=p_s,
            R_s=R_s,
            J=sim.tcp_jacobian(),
            p_m=ms.p,
            R_m=ms.R,
            v_m=ms.v,
            R_hand=self.R_hand,
            decoupled=decoupled,
            pin_model=sim.arm.model,
            pin_data=sim.pin_data,
            frame_id=sim.arm.tcp_frame_id,
            grasp_p=per.grasp_p,
            grasp_R=per.grasp_R,
            target_p=self._target(),
            holding=self._holding,
            gripper_target_m=sim.gripper_target_m,
            scene_name=self.scene.name,
        )

    def _apply(self, msg: Any) -> None:
        rec = self.recording
        if rec is not None:
            rec.event(self.tick_count, "command", command_event(msg))
            if isinstance(msg, SetKept):  # its bytes beside the event, for re-execution
                rec.blob(self.tick_count, KEPT_BLOB, {"mode": msg.mode}, None, msg.blob)
        if isinstance(msg, P.HandPose):
            self.p_hand = np.array(msg.position, dtype=float)
            self.R_hand = quat_to_matrix(np.asarray(msg.wxyz, dtype=float) / np.linalg.norm(msg.wxyz))
            self.hand_wrench_override = None
        elif isinstance(msg, P.HandWrench):
            self.hand_wrench_override = np.array([*msg.force, *msg.torque], dtype=float)
        elif isinstance(msg, SetControlled):
            self._controlled = bool(msg.controlled)
        elif isinstance(msg, SetWatchdog):
            self._hold = bool(msg.hold)
        elif isinstance(msg, SetTuning):
            self.tuning = dict(msg.tuning)
            self._mode.tune(self.tuning)
            self.assistance = tunables.apply(self.assistance, self.tuning)
        elif isinstance(msg, SetDemonstrations):
            self.demonstrations = msg.demos
            if self._mode.needs_demonstrations:
                self._mode.set_demonstrations(msg.demos)
        elif isinstance(msg, SetKept):
            try:
                kept = pickle.loads(msg.blob)
            except Exception as exc:  # a store written by another version: learn afresh
                logger.warning("cell %s: ignoring what mode %s kept in the store (%s)", self.id, msg.mode, exc)
            else:
                self._stored_kept[msg.mode] = kept
                if msg.mode == self._mode_name:
                    self._mode.restore(kept)
        elif isinstance(msg, P.Clutch):
            self._clutch = bool(msg.engaged)
        elif isinstance(msg, P.Gripper):
            if not self._estop:
                w = msg.width_m if msg.width_m is not None else (0.0 if msg.command == "close" else 1.0)
                self.sim.set_gripper_width(w)
        elif isinstance(msg, P.EStop):
            self._estop = bool(msg.engaged)
        elif isinstance(msg, P.Mode):
            if msg.mode != self._mode_name and msg.mode in MODES:
                self._new_mode(msg.mode)
                self._mode.reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.Reset):
            if self.trial is not None:
                self._finish_trial("reset")
            if msg.objects is not None:
                self.present = tuple(o.name for o in self.scene.objects if o.name in msg.objects)
            offset = (0.0, 0.0) if msg.bin_offset_m is None else msg.bin_offset_m
            self._reset_state(self.seed if msg.seed is None else msg.seed, msg.fixture, offset)
        elif isinstance(msg, P.SelectObject):
            if msg.object in self.present:
                self.selected_object = msg.object
                self._mode.reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.ModeSubstate):
            if msg.substate in self._mode.substates:
                self._substates[self._mode_name] = msg.substate  # kept across resets
                self._mode.set_substate(msg.substate)
        elif isinstance(msg, P.PlanReset):
            if self._mode.has_plan:
                self._mode.plan_reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.Scan):
            self._scan_wanted = True
            self.perception.clear()
            self.perception.run(self.sim.data, self.present)
        elif isinstance(msg, P.TrialStart):
            if self.trial is not None:
                self._finish_trial("restarted")
            self._start_trial(msg)
        elif isinstance(msg, StartExercise):
            if self.trial is not None:
                self._finish_trial("restarted")
            self._start_trial(msg.start, exercise=msg.exercise, time_limit_s=msg.time_limit_s)
        elif isinstance(msg, P.TrialStop):
            if self.trial is not None:
                self._finish_trial("stopped")
        else:
            logger.error("cell %s: unknown command %r ignored", self.id, type(msg).__name__)

    def tick(self) -> None:
        """One 1 ms tick (module docstring)."""
        self.jobs.poll()
        while self._inbox:
            self._apply(self._inbox.popleft())
        sim = self.sim
        decoupled = self._clutch or self._estop or self._hold or not self._controlled
        # 1) the master: hand → τ_h, integrate with last tick's feedback
        if self.hand_wrench_override is not None:
            tau_h = self.hand_wrench_override
        else:
            tau_h = master.hand_wrench(self.master_params, self.master_state, self.p_hand, self.R_hand)
        self.tau_h = tau_h
        self.master_state = master.step(self.master_params, self.master_state, self.tau_prev, tau_h, DT)
        # 2) the mode: slave twist and next feedback
        inp = self._tick_input(decoupled)
        mode = self._mode
        out = mode.update(inp)
        if not self.assistance.full:  # the assistance switch (control.assistance)
            tau, tau_c, tau_g, vib = assistance.assisted_feedback(
                self.assistance, out.tau, out.tau_c, out.tau_g, out.vibration
            )
            out = dataclasses.replace(out, tau=tau, tau_c=tau_c, tau_g=tau_g, vibration=vib)
        n_slow = mode.slow_every_n_ticks
        if n_slow and self.tick_count % n_slow == 0:
            job = mode.slow_job(inp)
            if job is not None:
                self.jobs.submit(job, mode.apply_job)
        self._inp, self._out = inp, out
        self.tau_prev = out.tau
        # 3) slave: twist → joint velocities (damped least squares) → joint servo targets
        if not decoupled:
            qdot = dls.slave_joint_velocity(self.slave_limits, inp.J, out.v_s, out.H, out.dH_dq, sim.q_des)
            sim.set_joint_target(sim.q_des + qdot * DT)
        sim.step()
        self.tick_count += 1
        if self.tick_count % camera_arm_mod.EVERY_N_TICKS == 0:
            target = self.selected_object or self._nearest_object()
            prior = camera_arm_mod.tcp_prior(sim.arm.model, sim.pin_data, sim.arm.tcp_frame_id)
            self.camera_arm.update(sim.t, sim.data, target, prior, DT * camera_arm_mod.EVERY_N_TICKS)
        observed: ObjectStates | None = None
        if self.tick_count % PERCEPTION_CHECK_TICKS == 0:
            observed = self.monitor.observe(sim, self.trial.targets if self.trial is not None else None)
            held = observed[0]
            self._holding = bool(held)
            if self.perception.state.grasp_object:
                self.perception.check_moved(
                    {n: sim.data.xpos[self.scene.object(n).body_id] for n in self.present}, held=held
                )
        # 4) record
        if self.trial is not None:
            p_s, R_s = sim.tcp_pose()
            trial = self.trial
            # one look at the contacts a tick: the object states and the collision together
            states = observed if observed is not None else self.monitor.observe(sim, trial.targets)
            collision = self.monitor.collision
            before = trial.update(TickRecord(sim.data.time, p_s, R_s, tau_h[:3], self._clutch, DT, collision), states)
            recording = self.recording
            if recording is not None:
                recording.row(self, out, tau_h, decoupled, p_s, R_s, collision)
                if before is not None:
                    self._object_events(recording, before, trial)
            if trial.success:
                self._finish_trial("completed")
            elif self._trial_deadline is not None and sim.t >= self._trial_deadline - 1e-9:
                self._finish_trial("time_limit")

    # ------------------------------------------------------------------ trials
    def _object_events(self, rec: TrialRecording, before: tuple[AbstractSet[str], ...], trial: Trial) -> None:
        """grasp / release / lift / in_bin events of the objects whose state changed this tick."""
        g0, l0, b0 = before
        tick = self.tick_count
        for name in sorted(trial.grasped - g0):
            rec.event(tick, "grasp", {"object": name})
        for name in sorted(g0 - trial.grasped):
            rec.event(tick, "release", {"object": name, "in_bin": name in trial.in_bin})
        for name in sorted(trial.lifted - l0):
            rec.event(tick, "lift", {"object": name})
        for name in sorted(trial.in_bin - b0):
            rec.event(tick, "in_bin", {"object": name})

    def on_job_applied(self, kind: str, result: Any, pickled: bytes | None) -> None:
        """Every slow-work result the tick applies goes into the record (exact re-execution)."""
        rec = self.recording
        if rec is not None:
            rec.blob(self.tick_count, "job", {"job": kind, "type": type(result).__name__}, result, pickled)

    def _start_trial(
        self, msg: P.TrialStart, *, exercise: str | None = None, time_limit_s: float | None = None
    ) -> None:
        task = msg.task
        if task is None or (task == "cube" and "wooden_cube" not in self.present):
            logger.error("cell %s: trial %r ignored (no task, or no cube for 'cube')", self.id, task)
            return
        self._trial_counter += 1
        self._trial_deadline = None if time_limit_s is None else self.sim.t + time_limit_s
        self._trial_exercise = exercise
        p_s, R_s = self.sim.tcp_pose()
        first = TickRecord(t=self.sim.t, p_s=p_s, R_s=R_s, f_h=self.tau_h[:3], clutch=self._clutch, dt=DT)
        self.trial = Trial(self.scene, task, self._trial_counter, first, present=self.present)
        if not self.records_trials:
            return
        trial_id = new_trial_id()
        path = self.data_dir / "records" / f"{trial_id}.tcr"
        extra = {
            "index": self._trial_counter,
            "operator": msg.operator,
            "tags": list(msg.tags),
            "assistance": self._assistance_json(),
            "exercise": exercise,
            "fixture": self.fixture,
            "bin_offset_m": list(self.bin_offset_m),
            "time_limit_s": time_limit_s,
        }
        meta = trial_meta(self, trial_id, task, path, extra)
        self.recording = TrialRecording(self, trial_id, path, meta, self._out)
        self._recording_status = RecordingStatus(state="recording", trial_id=trial_id)
        self._failure_reported = None
        self.recording.event(self.tick_count, "trial_start", {"task": task, "exercise": exercise})
        start = StartState.of(self)
        self.recording.blob(self.tick_count, "start_state", {"tick": start.tick, "t": start.t}, start)
        # the whole state, pickled now (the cell goes on changing): re-execution starts from it
        self.recording.blob(
            self.tick_count, reexecute.CELL_STATE, {"tick": self.tick_count}, None, reexecute.capture(self)
        )
        self.events.append(("trial_begun", meta))

    def _assistance_json(self) -> dict[str, bool]:
        a = self.assistance
        return {"constraints": a.constraints, "guidance": a.guidance, "mode_cue": a.mode_cue}

    def _finish_trial(self, reason: str, *, wait: bool = False) -> None:
        assert self.trial is not None
        summary = self.trial.finish(self.sim.t, reason)
        summary["session"] = self.id
        summary["mode"] = self._mode_name
        summary["exercise"] = self._trial_exercise
        summary["seed"] = self.seed
        info = self._mode.trial_info()
        if info:
            summary["mode_info"] = info
        rec = self.recording
        if rec is not None:
            failed = rec.failed
            summary["id"] = rec.trial_id
            summary["record"] = str(rec.path)
            summary["status"] = "incomplete" if failed else "complete"
            if failed:
                summary["recording_error"] = failed
                summary["incomplete"] = True
            rec.event(self.tick_count, "trial_end", {"reason": reason})
            rec.close(summary, wait=wait or self.clock != "realtime")
            self._recording_status = RecordingStatus(
                state="failed" if failed else "off", trial_id=rec.trial_id, message=failed or ""
            )
        self.recording = None
        self.trial = None
        self.trial_summaries.append(summary)
        self._trial_summary = summary
        self._trial_seq += 1
        self.events.append(("trial", summary))

    # ------------------------------------------------------------------ snapshots
    def publish(self) -> Snapshot:
        """Pack the snapshot of now (:meth:`pack`) and return it (in-process use and lockstep)."""
        self.pack()
        return self.snapshot

    @property
    def snapshot(self) -> Snapshot:
        """The last packed snapshot, with this process's perception and plan (unpacked once per pack)."""
        cached = self._snap_cached
        if cached is not None and cached[0] == self._packs:
            return cached[1]
        plan = self._plan_sent
        if isinstance(plan, Later):
            plan = self._plan_sent = self._plan_msg = plan()
        snap = self._unpacker.unpack(self._packer.frame(), perception=self.perception.state, plan=plan)
        self._snap_cached = (self._packs, snap)
        return snap

    def pack(self) -> Packer:
        """Write the snapshot of now into the packer's block and queue events for what changed.

        The tick thread's side of a publish (``server.snapshot_frame``): no dataclass, no array copy
        beyond the block; the host copies :meth:`Packer.parts` into the shared slot.
        """
        sim = self.sim
        pk = self._packer
        v = pk.view
        out = self._out
        ms = self.master_state
        p_s, R_s = sim.tcp_pose()
        hold = self._hold
        trial = self.trial
        v["tick"][0] = self.tick_count
        v["t"][0] = sim.t
        v["H"][0] = out.H
        v["gripper_width_m"][0] = sim.gripper_width_m
        v["clutch"][0] = self._clutch
        v["estop"][0] = self._estop
        v["watchdog_hold"][0] = hold
        v["trial_seq"][0] = self._trial_seq
        v["guide_index"][0] = -1 if out.guide_index is None else out.guide_index
        v["overruns"][0] = self.meter.overruns
        v["q"][:] = sim.q
        kernels().pose_rows(pk.poses, p_s, R_s, ms.p, ms.R, self.p_hand, self.R_hand)
        v["tau_c"][:] = out.tau_c
        mp = self.master_params
        v["tau"][:] = master.saturate_wrench(out.tau, mp.max_force_N, mp.max_torque_Nm)
        v["vibration"][:] = out.vibration
        if out.tau_g is not None:
            v["tau_g"][:] = out.tau_g
        else:
            v["tau_g"][:] = 0.0
        v["tau_h"][:] = self.tau_h
        if trial is not None:
            v["trial_active"][0] = 1.0
            v["trial_elapsed_s"][0] = trial.elapsed(sim.t)
            v["trial_started"][0] = trial.t_motion is not None
            v["trial_path_m"][0] = trial.path_m
            v["trial_collisions"][0] = trial.collisions
            v["trial_peak_force_N"][0] = trial.force_peak
            task, grasped, in_bin = trial.task, tuple(sorted(trial.grasped)), tuple(sorted(trial.in_bin))
        else:
            v["trial_active"][0] = 0.0
            task, grasped, in_bin = None, (), ()
        data = sim.data
        objs = pk.objects
        objs[:, 0] = [n in self.present for n, _ in self._object_bodies]  # [present, position, wxyz] rows
        objs[:, 1:4] = data.xpos[self._object_body_ids]
        objs[:, 4:] = data.xquat[self._object_body_ids]  # (an absent object's row: read as absent)
        pk.geom_xpos[:] = data.geom_xpos
        pk.geom_wxyz[:] = sim.geom_quats()
        v["qpos"][:] = data.qpos
        rec = self.recording
        if rec is not None and rec.failed is not None and self._failure_reported != rec.trial_id:
            self._failure_reported = rec.trial_id
            self._recording_status = RecordingStatus(state="failed", trial_id=rec.trial_id, message=rec.failed)
            self.events.append(("recording_failed", {"trial_id": rec.trial_id, "message": rec.failed}))
        per = self.perception.state
        if per.seq != self._perception_seq:
            self._perception_seq = per.seq
            self.events.append(("perception", per))
        self._plan_sent = self._plan_message()
        pk.set_meta(
            (
                self._mode_name,
                self.clock,
                out.H_terms,
                task,
                grasped,
                in_bin,
                self.camera_arm.status(),
                out.extras,
                self.selected_object,
            ),
            (self.meter.health(), self._recording_status, self._trial_summary, self.bin_offset_m),
        )
        self._packs += 1
        return pk

    def _plan_message(self) -> dict[str, Any] | Later | None:
        """The mode's ``plan`` message, rebuilt (and queued as an event) only when its key changed."""
        key = self._mode.plan_key(self._out)
        if key is None:
            self._plan_key, self._plan_msg = None, None
            return None
        if key != self._plan_key or self._plan_msg is None:
            later = self._mode.plan_message_later() if self.clock == "realtime" else None
            msg: dict[str, Any] | Later | None
            if later is not None:  # built by the host's sender thread, off the tick
                msg = Later(later, {"key": key})
            else:
                msg = self._mode.plan_message()
                if msg is None:
                    return None
                msg["key"] = key
            self._plan_key, self._plan_msg = key, msg
            self.events.append(("plan", msg))
            kept_key = self._mode.kept_key()
            if kept_key is not None:  # what the mode learned outlives the cell (the session stores it)
                self.events.append(("kept", (self._mode_name, kept_key, self._mode.kept())))
        return self._plan_msg

    def take_events(self) -> list[tuple[str, Any]]:
        ev, self.events = self.events, []
        return ev
