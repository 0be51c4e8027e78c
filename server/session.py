"""A session: one simulated cell, its virtual master, its active mode and its clock.

Contract used by the API (``server/app.py``) and the page (``webui/``):

- ``connect() -> client_id`` / ``disconnect(client_id)`` (a disconnect releases control);
- ``handle(client_id, msg)`` with a parsed ``server.protocol`` model: control messages act at
  once, motion commands are queued for the next tick; raises a ``ConsoleError`` subclass
  (``NotController``, ``ControlTaken``, ``UnknownMode``, ``WrongClock``...) and then changes
  nothing;
- ``step(client_id, n) -> Snapshot`` (lockstep only): applies the queued commands, advances n
  ticks and returns the snapshot after the last one;
- ``snapshot() -> Snapshot``: the latest immutable snapshot, never blocks;
- ``start()`` / ``close()``.

Thread safety: every public method may be called from any thread.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

import scenes
from control import dls, master
from control.rotations import matrix_to_quat, quat_to_matrix
from server import camera_arm as camera_arm_mod
from server import protocol as P
from server import tuning as tuning_mod
from server.errors import (
    BadMessage,
    ConsoleError,
    ControlTaken,
    EStopEngaged,
    NotController,
    UnknownMode,
    UnknownObject,
    WrongClock,
)
from server.loop import CLOCKS, DT, HealthMeter, LoopThread
from server.metrics import ObjectMonitor, TickRecord, Trial
from server.modes import MODES, Mode, ModeOutput, TickInput
from server.perceive import PerceptionRunner, PerceptionState
from server.sim import Simulation
from server.snapshot import Pose, Snapshot, TrialStatus, frozen_array

logger = logging.getLogger(__name__)
H_BLOCK = 0.3  # cost above which the slave may not move further up H (block_deeper)
WATCHDOG_S = 0.2  # realtime: controller silence after which the slave holds
PUBLISH_EVERY_S = 0.004  # wall time between two snapshots while the loop runs on its own
# Slave joint velocity limits of the Viper s850 (deg/s, ARTE parameters).
QDOT_MAX = np.radians([250.0, 250.0, 250.0, 375.0, 375.0, 600.0])
JOINT_MARGIN_RAD = float(np.radians(0.5))

MOTION = (
    P.HandPose,
    P.HandWrench,
    P.Clutch,
    P.Gripper,
    P.Mode,
    P.Reset,
    P.SelectObject,
    P.Tune,
    P.Scan,
    P.PlanReset,
    P.TrialStart,
    P.TrialStop,
)
PERCEPTION_CHECK_TICKS = 100  # every 0.1 s: drop the candidates of objects that moved


def default_master_params(p_s: np.ndarray, R_s: np.ndarray) -> master.MasterParams:
    """The virtual master's workspace covers the cell at scale 1 (table, objects and bin)."""
    return master.MasterParams(
        workspace_center_m=(0.55, -0.15, 0.32),
        workspace_half_extents_m=(0.45, 0.62, 0.42),
        rest_orientation_wxyz=tuple(matrix_to_quat(R_s).tolist()),  # type: ignore[arg-type]
        max_tilt_rad=np.radians(150.0),
    )


def block_deeper(qdot: np.ndarray, H: float, dH_dq: np.ndarray | None, H_block: float) -> np.ndarray:
    """Slave-side safety: above ``H_block`` the slave may not move further up the cost H.

    The component of ``q̇`` along ``∂H/∂q`` is removed when it would increase H (``g·q̇ > 0``);
    motion that lowers H or keeps it level is untouched. The operator still feels the cue; this
    only stops a hand that overpowers the device (the hand's 60 N beat the device's 30 N) from
    driving the arm into a joint limit or through a singularity, where the cue direction flips
    and the coupled loop chatters.
    """
    if dH_dq is None or H <= H_block:
        return qdot
    g2 = float(dH_dq @ dH_dq)
    gq = float(dH_dq @ qdot)
    if gq <= 0.0 or g2 <= 0.0 or not np.isfinite(g2):
        return qdot
    return qdot - (gq / g2) * dH_dq


class SlowWorker:
    """Realtime only: runs ``mode.slow_update`` on its own thread with the latest tick input.

    ``offer`` never blocks the tick: if the worker is still busy with the previous input, the new
    one replaces the pending one (the mode hands its latest result to the tick by itself).
    """

    def __init__(self, name: str) -> None:
        self._cv = threading.Condition()
        self._pending: tuple[Mode, TickInput] | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=f"slow-{name}", daemon=True)
        self.runs = 0

    def offer(self, mode: Mode, inp: TickInput) -> None:
        with self._cv:
            if not self._thread.is_alive() and not self._stopped:
                self._thread.start()
            self._pending = (mode, inp)
            self._cv.notify()

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                mode, inp = self._pending  # type: ignore[misc]
                self._pending = None
            mode.slow_update(inp)
            self.runs += 1


class Session:
    """One simulated cell with its master, mode, clock, inbox and published snapshot."""

    def __init__(
        self,
        scene: scenes.Scene,
        *,
        clock: str = "realtime",
        seed: int = 0,
        session_id: str | None = None,
        data_dir: Path | None = None,
        mode: str = "teleop",
        objects: tuple[str, ...] | None = None,
        scan: bool = False,
    ) -> None:
        if clock not in CLOCKS:
            raise BadMessage(f"unknown clock {clock!r}; clocks: {', '.join(CLOCKS)}")
        if mode not in MODES:
            raise UnknownMode(f"unknown mode {mode!r}; modes: {', '.join(MODES)}")
        self.id = session_id or uuid.uuid4().hex[:8]
        self.scene = scene
        self.present = self._check_objects(objects) if objects is not None else tuple(o.name for o in scene.objects)
        self.clock = clock
        self.seed = int(seed)
        self.data_dir = data_dir if data_dir is not None else Path(os.environ.get("TELEOP_CONSOLE_DATA", "runs"))
        self._lock = threading.RLock()  # guards the simulation state (ticks)
        self._ctl_lock = threading.Lock()  # guards control ownership
        self._inbox: deque[P.ClientMessage] = deque()
        self._clients: set[str] = set()
        self._client_ids = itertools.count(1)
        self._controller: str | None = None
        self._last_cmd_wall = time.monotonic()
        self.meter = HealthMeter()
        self.H_block = H_BLOCK
        self._loop: LoopThread | None = None
        self._slow: SlowWorker | None = SlowWorker(self.id) if clock == "realtime" else None
        self._last_publish = 0.0
        self._trial_counter = 0
        self._trial_seq = 0
        self._trial_summary: dict[str, Any] | None = None
        self.trial_summaries: list[dict[str, Any]] = []
        self.sim = Simulation(scene, seed=self.seed, objects=self.present)
        self.monitor = ObjectMonitor(scene)
        self.tuning: tuning_mod.Tuning = tuning_mod.defaults()
        self._tuning_projected = dict(self.tuning)
        self.perception = PerceptionRunner(scene)
        self.camera_arm = camera_arm_mod.CameraArm(scene, seed=self.seed)
        self._scan_wanted = bool(scan)
        self.selected_object: str | None = None
        self._mode_name = mode
        self._plan_cache: tuple[Any, dict[str, Any]] | None = None
        self._reset_state(self.seed)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self.clock in ("realtime", "fast") and self._loop is None:
            self.meter.reset_window(self.sim.t)
            self._loop = LoopThread(self.clock, self._run_ticks, self.meter, self.id)
            self._loop.start()

    def close(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        if self._slow is not None:
            self._slow.stop()
        with self._lock:
            if self.trial is not None:
                self._finish_trial("session_closed")

    # ------------------------------------------------------------------ clients and control
    def connect(self) -> str:
        cid = f"c{next(self._client_ids)}"
        with self._ctl_lock:
            self._clients.add(cid)
        return cid

    def disconnect(self, client_id: str) -> None:
        with self._ctl_lock:
            self._clients.discard(client_id)
            if self._controller == client_id:
                self._controller = None

    @property
    def controller(self) -> str | None:
        return self._controller

    def handle(self, client_id: str, msg: P.ClientMessage) -> None:
        """Apply a control message at once or queue a motion command; raises ConsoleError."""
        with self._ctl_lock:
            if client_id not in self._clients:
                raise NotController(f"client {client_id!r} is not connected to session {self.id!r}")
            if isinstance(msg, P.TakeControl):
                if self._controller not in (None, client_id):
                    raise ControlTaken("another client holds control; it must release it (or disconnect) first")
                self._controller = client_id
                self._last_cmd_wall = time.monotonic()
                return
            if isinstance(msg, P.ReleaseControl):
                if self._controller != client_id:
                    raise NotController("release_control from a client that does not hold control")
                self._controller = None
                return
            if isinstance(msg, P.Ping):
                if self._controller == client_id:
                    self._last_cmd_wall = time.monotonic()
                return
            if isinstance(msg, P.EStop):
                # anyone may engage the emergency stop; only the controller may release it
                if not msg.engaged and self._controller != client_id:
                    raise NotController("only the controlling client may release the emergency stop")
                if self._controller == client_id:
                    self._last_cmd_wall = time.monotonic()
                self._inbox.append(msg)
                return
            if isinstance(msg, (P.Subscribe, P.Step)):
                if isinstance(msg, P.Step) and self.clock != "lockstep":
                    raise WrongClock(f"step is only allowed in a lockstep session; this one is {self.clock!r}")
                return  # transport-level messages: the API layer acts on them
            if not isinstance(msg, MOTION):
                raise BadMessage(f"unsupported message type {getattr(msg, 'type', type(msg).__name__)!r}")
            if self._controller != client_id:
                raise NotController(f"{msg.type}: this client does not hold control (send take_control first)")
            if isinstance(msg, P.Mode) and msg.mode not in MODES:
                raise UnknownMode(f"unknown mode {msg.mode!r}; modes: {', '.join(MODES)}")
            if isinstance(msg, P.Gripper) and self._estop:
                raise EStopEngaged("gripper command rejected: the emergency stop is engaged")
            if isinstance(msg, P.TrialStart) and msg.task not in ("cube", "all"):
                raise BadMessage(f"unknown task {msg.task!r}; tasks: cube, all")
            if isinstance(msg, P.TrialStart) and msg.task == "cube" and "wooden_cube" not in self.present:
                raise BadMessage("task 'cube' needs the wooden_cube on the table (reset with it in objects)")
            if isinstance(msg, P.Reset) and msg.objects is not None:
                self._check_objects(msg.objects)
            if isinstance(msg, P.SelectObject) and msg.object not in self.present:
                raise UnknownObject(f"unknown object {msg.object!r}; objects on the table: {', '.join(self.present)}")
            if isinstance(msg, P.PlanReset) and not hasattr(self.mode, "plan_reset"):
                raise BadMessage(f"plan_reset needs mode integral; the mode is {self._mode_name!r}")
            if isinstance(msg, P.Tune):
                # against the tuning as it will be once the queued tunes are applied
                self._tuning_projected = tuning_mod.validate(self._tuning_projected, dict(msg.params))
            self._last_cmd_wall = time.monotonic()
            self._inbox.append(msg)

    # ------------------------------------------------------------------ stepping
    def step(self, client_id: str | None, n: int) -> Snapshot:
        """Lockstep: apply the queued commands, advance ``n`` ticks, return the last snapshot."""
        if self.clock != "lockstep":
            raise WrongClock(f"step is only allowed in a lockstep session; this one is {self.clock!r}")
        if not isinstance(n, int) or not 1 <= n <= 100_000:
            raise BadMessage("step n must be an integer in 1..100000")
        with self._lock:
            for _ in range(n):
                self._tick()
            self._publish()
            return self._snapshot

    def snapshot(self) -> Snapshot:
        return self._snapshot

    def _run_ticks(self, n: int) -> None:
        with self._lock:
            for _ in range(n):
                self._tick()
            self.meter.window(self.sim.t)
            now = time.perf_counter()
            if now - self._last_publish >= PUBLISH_EVERY_S:
                self._publish()
                self._last_publish = now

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

    def _check_objects(self, names: tuple[str, ...]) -> tuple[str, ...]:
        known = [o.name for o in self.scene.objects]
        bad = [n for n in names if n not in known]
        if bad:
            raise UnknownObject(f"unknown object(s) {', '.join(map(repr, bad))}; objects: {', '.join(known)}")
        if len(set(names)) != len(names):
            raise BadMessage("objects lists a name twice")
        return tuple(n for n in known if n in names)  # scene order

    # ------------------------------------------------------------------ perception
    @property
    def perception_state(self) -> PerceptionState:
        return self.perception.state

    def _needs_perception(self) -> bool:
        return self._scan_wanted or getattr(self.mode, "needs_perception", False)

    def request_scan(self) -> None:
        """Scan now (in realtime on a worker thread; otherwise synchronously)."""
        self._scan_wanted = True
        with self._lock:
            self.perception.run(self.sim.data, self.present, sync=self.clock != "realtime")
            self._publish()

    def _ensure_perception(self) -> None:
        if self.perception.state.status == "none" and self._needs_perception():
            self.perception.run(self.sim.data, self.present, sync=self.clock != "realtime")

    # ------------------------------------------------------------------ state
    def _reset_state(self, seed: int) -> None:
        """Scene reset: home pose, objects laid by ``seed``; the mode, tuning and e-stop are kept."""
        self.sim.reset(seed, self.present)
        self.seed = seed
        self._holding = False  # the gripper holds an object (updated every PERCEPTION_CHECK_TICKS)
        self.perception.clear()
        self.camera_arm.reset(self.sim.data)
        if self.selected_object not in self.present:
            self.selected_object = None
        p_s, R_s = self.sim.tcp_pose()
        self.master_params = default_master_params(p_s, R_s)
        self.master_state = master.MasterState(p=p_s.copy(), R=R_s.copy(), v=np.zeros(6))
        self.hand_p, self.hand_R = p_s.copy(), R_s.copy()
        self.hand_wrench_override: np.ndarray | None = None
        self.tau_h = np.zeros(6)
        self.tau_prev = np.zeros(6)
        self._clutch = False
        self._estop = getattr(self, "_estop", False)
        self.tick = 0
        self.trial: Trial | None = None
        self.mode: Mode = MODES[self._mode_name](self.scene)
        self.mode.tune(self.tuning)
        if self._mode_name in ("fixed", "integral") and self.selected_object is None:
            self.selected_object = self._nearest_object()
        self._ensure_perception()
        self._inp = self._tick_input(decoupled=True)
        self.mode.reset(self._inp)
        self._out: ModeOutput = self.mode.update(self._inp)
        self.tau_prev = self._out.tau
        self._hold = False
        self._publish()

    def _tick_input(self, decoupled: bool) -> TickInput:
        sim = self.sim
        p_s, R_s = sim.tcp_pose()
        ms = self.master_state
        per = self.perception.state
        target = None
        if self.selected_object is not None and self._mode_name == "integral":
            # seed 000 §IV: the planner works with the camera arm's estimates (30 Hz, noisy)
            target = self.camera_arm.estimate(self.selected_object)
        if self.selected_object is not None and target is None:
            target = per.object_centres.get(self.selected_object)
            if target is None:  # not seen by the scan (yet): the object's pose as shown on the page
                o = self.scene.object(self.selected_object)
                target = np.mean(sim.data.geom_xpos[list(o.geom_ids)], axis=0)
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
            R_hand=self.hand_R,
            decoupled=decoupled,
            pin_model=sim.arm.model,
            pin_data=sim.pin_data,
            frame_id=sim.arm.tcp_frame_id,
            grasp_p=per.grasp_p,
            grasp_R=per.grasp_R,
            target_p=target,
            holding=self._holding,
        )

    def _apply(self, msg: P.ClientMessage) -> None:
        if isinstance(msg, P.HandPose):
            self.hand_p = np.array(msg.position, dtype=float)
            self.hand_R = quat_to_matrix(np.asarray(msg.wxyz, dtype=float) / np.linalg.norm(msg.wxyz))
            self.hand_wrench_override = None
        elif isinstance(msg, P.HandWrench):
            self.hand_wrench_override = np.array([*msg.force, *msg.torque], dtype=float)
        elif isinstance(msg, P.Clutch):
            self._clutch = bool(msg.engaged)
        elif isinstance(msg, P.Gripper):
            if not self._estop:
                w = msg.width_m if msg.width_m is not None else (0.0 if msg.command == "close" else 1.0)
                self.sim.set_gripper_width(w)
        elif isinstance(msg, P.EStop):
            self._estop = bool(msg.engaged)
        elif isinstance(msg, P.Mode):
            if msg.mode != self._mode_name:
                self._mode_name = msg.mode
                self.mode = MODES[msg.mode](self.scene)
                self.mode.tune(self.tuning)
                self._ensure_perception()
                if msg.mode in ("fixed", "integral") and self.selected_object is None:
                    self.selected_object = self._nearest_object()
                self.mode.reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.Reset):
            if self.trial is not None:
                self._finish_trial("reset")
            if msg.objects is not None:
                self.present = self._check_objects(msg.objects)
            self._reset_state(self.seed if msg.seed is None else msg.seed)
        elif isinstance(msg, P.SelectObject):
            self.selected_object = msg.object
            self.mode.reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.Tune):
            try:
                self.tuning = tuning_mod.validate(self.tuning, dict(msg.params))
            except ConsoleError:  # checked in handle(); cannot fail unless a bug: keep the old tuning
                logger.exception("tune rejected at apply time")
                return
            self.mode.tune(self.tuning)
        elif isinstance(msg, P.PlanReset):
            plan_reset = getattr(self.mode, "plan_reset", None)
            if plan_reset is not None:
                plan_reset(self._tick_input(decoupled=True))
        elif isinstance(msg, P.Scan):
            self._scan_wanted = True
            self.perception.clear()
            self.perception.run(self.sim.data, self.present, sync=self.clock != "realtime")
        elif isinstance(msg, P.TrialStart):
            if self.trial is not None:
                self._finish_trial("restarted")
            self._start_trial(msg.task)
        elif isinstance(msg, P.TrialStop):
            if self.trial is not None:
                self._finish_trial("stopped")

    def _tick(self) -> None:
        t_start = time.perf_counter()
        while self._inbox:
            self._apply(self._inbox.popleft())
        sim = self.sim
        hold = (
            self.clock == "realtime"
            and self._controller is not None
            and (time.monotonic() - self._last_cmd_wall > WATCHDOG_S)
        )
        self._hold = hold
        decoupled = self._clutch or self._estop or hold or self._controller is None
        # 1) the master: hand → τ_h, integrate with last tick's feedback
        if self.hand_wrench_override is not None:
            tau_h = self.hand_wrench_override
        else:
            tau_h = master.hand_wrench(self.master_params, self.master_state, self.hand_p, self.hand_R)
        self.tau_h = tau_h
        self.master_state = master.step(self.master_params, self.master_state, self.tau_prev, tau_h, DT)
        # 2) the mode: slave twist and next feedback
        inp = self._tick_input(decoupled)
        out = self.mode.update(inp)
        n_slow = self.mode.slow_every_n_ticks
        if n_slow and self.tick % n_slow == 0:
            if self._slow is not None:
                self._slow.offer(self.mode, inp)  # realtime: on its own worker, never waits
            else:
                self.mode.slow_update(inp)  # fast / lockstep: synchronous, deterministic
        self._inp, self._out = inp, out
        self.tau_prev = out.tau
        # 3) slave: twist → joint velocities (damped least squares) → joint servo targets
        if not decoupled:
            qdot = dls.dls_joint_velocity(inp.J, out.v_s)
            qdot = block_deeper(qdot, out.H, out.dH_dq, self.H_block)
            qdot = dls.limit_joint_velocity(
                sim.q_des, qdot, sim.arm.q_min, sim.arm.q_max, DT, JOINT_MARGIN_RAD, QDOT_MAX
            )
            sim.set_joint_target(sim.q_des + qdot * DT)
        sim.step()
        self.tick += 1
        if self.tick % camera_arm_mod.EVERY_N_TICKS == 0:
            target = self.selected_object or self._nearest_object()
            prior = camera_arm_mod.tcp_prior(sim.arm.model, sim.pin_data, sim.arm.tcp_frame_id)
            self.camera_arm.update(sim.t, sim.data, target, prior, DT * camera_arm_mod.EVERY_N_TICKS)
        if self.tick % PERCEPTION_CHECK_TICKS == 0:
            held = self.monitor.observe(sim)[0]
            self._holding = bool(held)
            if self.perception.state.grasp_object:
                self.perception.drop_moved(
                    {n: sim.data.xpos[self.scene.object(n).body_id] for n in self.present}, held=held
                )
        # 4) record
        if self.trial is not None:
            p_s, R_s = sim.tcp_pose()
            grasped, lifted, in_bin = self.monitor.observe(sim)
            rec = TickRecord(
                t=sim.t,
                p_s=p_s,
                R_s=R_s,
                q=sim.q,
                p_m=self.master_state.p,
                f_h=tau_h[:3],
                tau=out.tau,
                H=out.H,
                gripper_width_m=sim.gripper_width_m,
                clutch=self._clutch,
                dt=DT,
            )
            self.trial.update(rec, grasped, lifted, in_bin)
            if self.trial.success:
                self._finish_trial("success")
        self.meter.record(time.perf_counter() - t_start)

    # ------------------------------------------------------------------ trials
    def _start_trial(self, task: str) -> None:
        self._trial_counter += 1
        p_s, R_s = self.sim.tcp_pose()
        first = TickRecord(
            t=self.sim.t,
            p_s=p_s,
            R_s=R_s,
            q=self.sim.q,
            p_m=self.master_state.p,
            f_h=self.tau_h[:3],
            tau=self.tau_prev,
            H=self._out.H,
            gripper_width_m=self.sim.gripper_width_m,
            clutch=self._clutch,
            dt=DT,
        )
        out_dir = self.data_dir / f"session_{self.id}" / f"trial_{self._trial_counter:03d}"
        self.trial = Trial(self.scene, task, self._trial_counter, out_dir, first, present=self.present)

    def _finish_trial(self, reason: str) -> None:
        assert self.trial is not None
        summary = self.trial.finish(self.sim.t, reason)
        summary["session"] = self.id
        summary["mode"] = self._mode_name
        summary["seed"] = self.seed
        self.trial = None
        self.trial_summaries.append(summary)
        self._trial_summary = summary
        self._trial_seq += 1

    # ------------------------------------------------------------------ snapshots
    def _publish(self) -> None:
        sim = self.sim
        p_s, R_s = sim.tcp_pose()
        out = self._out
        ms = self.master_state
        geom_xpos, geom_wxyz = sim.geom_poses()
        objects = {}
        for o in self.scene.objects:
            if o.name not in self.present:
                continue
            pos, quat = sim.object_pose(o.body_id)
            objects[o.name] = Pose(frozen_array(pos), frozen_array(quat))
        trial = self.trial
        if trial is not None:
            status = TrialStatus(
                active=True,
                task=trial.task,
                elapsed_s=trial.elapsed(sim.t),
                started=trial.t_motion is not None,
                grasped=tuple(sorted(trial.grasped)),
                in_bin=tuple(sorted(trial.in_bin)),
            )
        else:
            status = TrialStatus()
        self._snapshot = Snapshot(
            tick=self.tick,
            t=sim.t,
            clock=self.clock,
            mode=self._mode_name,
            q=frozen_array(sim.q),
            slave=Pose(frozen_array(p_s), frozen_array(matrix_to_quat(R_s))),
            master=Pose(frozen_array(ms.p), frozen_array(matrix_to_quat(ms.R))),
            hand=Pose(frozen_array(self.hand_p), frozen_array(matrix_to_quat(self.hand_R))),
            H=float(out.H),
            H_terms=dict(out.H_terms),
            tau_c=frozen_array(out.tau_c),
            tau=frozen_array(
                master.saturate_wrench(out.tau, self.master_params.max_force_N, self.master_params.max_torque_Nm)
            ),
            vibration=frozen_array(out.vibration),
            gripper_width_m=sim.gripper_width_m,
            clutch=self._clutch,
            estop=self._estop,
            controller=self._controller,
            watchdog_hold=self._hold,
            trial=status,
            health=self.meter.health(),
            geom_xpos=frozen_array(geom_xpos),
            geom_wxyz=frozen_array(geom_wxyz),
            objects=objects,
            extras={
                "tau_h": self.tau_h.tolist(),
                "overruns": self.meter.overruns,
                "camera": self.camera_arm.status(),
                "mode": self._out.extras,
            },
            qpos=frozen_array(sim.data.qpos),
            plan=self._plan_message(),
            trial_seq=self._trial_seq,
            trial_summary=self._trial_summary,
            tau_g=frozen_array(out.tau_g if out.tau_g is not None else np.zeros(6)),
            guide_index=out.guide_index,
            selected_object=self.selected_object,
            perception=self.perception.state,
        )

    def _plan_message(self) -> dict[str, Any] | None:
        """Mode integral's ``plan`` message, rebuilt only when the plan or its correction changed."""
        ex = self._out.extras
        if "plan_id" not in ex or not hasattr(self.mode, "plan_message"):
            self._plan_cache = None
            return None
        key = (ex["plan_id"], ex.get("plan_seq"))
        if self._plan_cache is None or self._plan_cache[0] != key:
            msg = self.mode.plan_message()
            msg["key"] = f"{key[0]}:{key[1]}"
            self._plan_cache = (key, msg)
        return self._plan_cache[1]

    def summary(self) -> dict[str, Any]:
        snap = self._snapshot
        return {
            "id": self.id,
            "scene": self.scene.name,
            "clock": self.clock,
            "seed": self.seed,
            "mode": snap.mode,
            "tick": snap.tick,
            "t": snap.t,
            "clients": len(self._clients),
            "controlled": self._controller is not None,
            "health": snap.health.to_wire(),
            "loop_alive": self._loop.alive if self._loop is not None else None,
            "trials": len(self.trial_summaries),
            "objects": list(self.present),
            "perception": self.perception.state.wire_status(),
        }
