"""Timing of the seed-000 corrector (``control.corrector.corrector_step``) and of mode ``integral``'s tick.

Run: ``python bench/bench_corrector.py [--runs N] [--samples 10,50,200,1000] [--no-mode]``.

For each number of samples S it prints the median and 99th percentile (ms) of one corrector update
in the steady state of the 100 Hz loop: the trajectory moved by 10 ms of correction since the
previous run (so the warm-started IK does one Newton step), on a plan that passes through the
Viper's J5 limit (H > 0 along the future trajectory: the full path, design matrices and cue
included), and on a plan with H = 0 everywhere (no correction to compute). Also the first run of
a new plan (IK by continuation). Targets: S = 50 under 5 ms (stretch 1 ms). Then the per-tick
cost of ``IntegralMode.update`` on the console's scene (target < 100 µs typical).
The Viper s850 is the test model of ``tests/control/viper_model.py``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control import arm_kinematics, corrector, plan_cost, trajectory  # noqa: E402
from tests.control.viper_model import Q_REST_DEG, build_viper  # noqa: E402


def _stats_ms(samples: list[float]) -> tuple[float, float]:
    ordered = sorted(samples)
    p99 = ordered[min(len(ordered) - 1, int(round(0.99 * (len(ordered) - 1))))]
    return statistics.median(ordered) * 1e3, p99 * 1e3


def _plan(
    kin: arm_kinematics.ArmKinematics, params: trajectory.IntegralParams, q0: np.ndarray, dq_deg: list[float]
) -> trajectory.Trajectory:
    k = arm_kinematics.forward_kinematics(kin, np.stack([q0, q0 + np.deg2rad(dq_deg)]))
    return trajectory.initial_plan(params, k.p[0], k.R[0], k.p[1], k.R[1], plan_id=1)


def bench_corrector(S: int, runs: int) -> dict[str, tuple[float, float]]:
    model, _, tcp = build_viper()
    kin = arm_kinematics.ArmKinematics.from_model(model, tcp)
    params = trajectory.IntegralParams(n_samples=S)
    cost = plan_cost.IntegralCostParams()
    q0 = np.deg2rad(np.array(Q_REST_DEG))
    O = np.zeros(3)
    out: dict[str, tuple[float, float]] = {}
    cases = {
        "H>0 (J5 limit)": [25.0, 15.0, -20.0, 10.0, 35.0, 20.0],
        "H=0": [15.0, 10.0, -10.0, 5.0, -10.0, 20.0],
    }
    first_times = []
    for name, dq in cases.items():
        traj = _plan(kin, params, q0, dq)
        t0 = time.perf_counter()
        res = corrector.corrector_step(params, cost, kin, traj, O, q0, seq=0)
        first_times.append(time.perf_counter() - t0)
        z = np.zeros((params.n_control_points, 3))
        times = []
        for i in range(runs):
            traj = trajectory.merge_step(traj, res.first_free, z, z, res.xdot_A, res.omega_A, 0.01)
            t0 = time.perf_counter()
            res = corrector.corrector_step(params, cost, kin, traj, O, q0, warm=res, seq=i + 1)
            times.append(time.perf_counter() - t0)
        out[name] = _stats_ms(times)
    out["first run (continuation)"] = (statistics.median(first_times) * 1e3, max(first_times) * 1e3)
    return out


def bench_mode(ticks: int) -> tuple[float, float]:
    """µs per ``IntegralMode.update`` with the operator reshaping the plan and the corrector active."""
    import pinocchio as pin

    import scenes
    from server.modes.base import TickInput
    from server.modes.integral import IntegralMode

    scene = scenes.load("romans_cell")
    arm = scene.gripper_arm
    data = arm.model.createData()
    q = arm.q_home.copy()
    pin.computeJointJacobians(arm.model, data, q)
    oMf = pin.updateFramePlacement(arm.model, data, arm.tcp_frame_id)
    p_s, R_s = oMf.translation.copy(), oMf.rotation.copy()
    J = pin.getFrameJacobian(arm.model, data, arm.tcp_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    mode = IntegralMode(scene)

    def inp(p_m: np.ndarray) -> TickInput:
        return TickInput(
            t=0.0,
            dt=1e-3,
            q=q,
            p_s=p_s,
            R_s=R_s,
            J=J,
            p_m=p_m,
            R_m=R_s,
            v_m=np.zeros(6),
            R_hand=np.eye(3),
            decoupled=False,
            pin_model=arm.model,
            pin_data=data,
            frame_id=arm.tcp_frame_id,
            target_p=np.array([0.55, -0.10, 0.05]),
        )

    mode.reset(inp(p_s))
    times = []
    push = inp(p_s + np.array([0.08, 0.0, 0.0]))
    for k in range(ticks):
        t0 = time.perf_counter()
        mode.update(push)
        times.append(time.perf_counter() - t0)
        if k % mode.slow_every_n_ticks == 0:  # the cell's synchronous slow work: the job, then its result
            job = mode.slow_job(push)
            if job is not None:
                mode.apply_job(job.fn(*job.args))
    med, p99 = _stats_ms(times)
    return med * 1e3, p99 * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="corrector updates per case")
    parser.add_argument("--samples", default="10,50,200,1000", help="comma-separated S")
    parser.add_argument("--ticks", type=int, default=3000, help="mode ticks")
    parser.add_argument("--no-mode", action="store_true", help="skip the mode's tick timing (needs the scene)")
    args = parser.parse_args()
    print("corrector_step (seed 000, eq. 9-12, 16), Viper s850, n = 8 control points")
    print(f"{'S':>6}  {'case':<26} {'median ms':>10} {'p99 ms':>10}")
    for S in (int(s) for s in args.samples.split(",")):
        runs = max(10, args.runs if S <= 200 else args.runs // 4)
        for name, (med, p99) in bench_corrector(S, runs).items():
            label = "median, max" if name.startswith("first") else ""
            print(f"{S:>6}  {name:<26} {med:>10.3f} {p99:>10.3f}  {label}")
    if not args.no_mode:
        med, p99 = bench_mode(args.ticks)
        print(
            "IntegralMode.update (romans_cell, operator pushing, corrector at 100 Hz): "
            f"median {med:.1f} µs, p99 {p99:.1f} µs"
        )


if __name__ == "__main__":
    main()
