"""Median µs per call of the control functions that run every 1 ms tick.

Run: ``python bench/bench_control.py [--calls N]`` (default 10,000 calls per function).
The Viper s850 model is the test model built from the URDF joint-origin table
(``tests/control/viper_model.py``); the functions take (model, data, frame_id) so any model fits.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control import constraints, coupling, dls, master  # noqa: E402
from control.rotations import exp_so3  # noqa: E402
from tests.control.viper_model import Q_REST_DEG, build_viper  # noqa: E402


def _median_us(fn: Callable[[], object], calls: int, batch: int = 100) -> float:
    for _ in range(200):  # warm-up
        fn()
    samples = []
    for _ in range(max(1, calls // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=10_000)
    args = parser.parse_args()

    mp = master.MasterParams()
    state = master.MasterState(p=np.array([0.01, 0.02, -0.01]), R=exp_so3([0.1, 0.2, 0.3]), v=np.full(6, 0.1))
    p_hand, R_hand = np.array([0.05, 0.0, 0.0]), exp_so3([0.0, 0.1, 0.0])
    tau = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    tau_h = master.hand_wrench(mp, state, p_hand, R_hand)

    cp = coupling.CouplingParams()
    anc = coupling.anchor(np.zeros(3), np.eye(3), np.array([0.5, 0.0, 0.4]), exp_so3([3.0, 0.0, 0.0]))
    R_s = exp_so3([2.9, 0.1, 0.0])

    model, _, tcp = build_viper()
    data = model.createData()
    q = np.deg2rad(np.array(Q_REST_DEG))
    q[4] = np.deg2rad(6.0)  # inside the singularity band: every branch is exercised
    q[0] = np.deg2rad(160.0)  # and J1 in its joint-limit band
    kp = constraints.ConstraintParams()
    ev = constraints.constraint_cost(kp, model, data, q, tcp)
    v_s = np.array([0.1, 0.0, -0.05, 0.0, 0.2, 0.0])
    qdot_max = np.array(dls.VIPER_QDOT_MAX_RAD_S)
    q_min, q_max = np.array(kp.q_min_rad), np.array(kp.q_max_rad)

    cases: list[tuple[str, Callable[[], object]]] = [
        ("master.step", lambda: master.step(mp, state, tau, tau_h, 1e-3)),
        ("master.hand_wrench", lambda: master.hand_wrench(mp, state, p_hand, R_hand)),
        ("coupling.slave_twist", lambda: coupling.slave_twist(cp, anc, state.p, state.R, state.v, anc.p_s0, R_s)),
        ("constraints.constraint_cost", lambda: constraints.constraint_cost(kp, model, data, q, tcp)),
        ("constraints.constraint_cue", lambda: constraints.constraint_cue(kp, ev.dH_dq, ev.J)),
        ("constraints.vibration_levels", lambda: constraints.vibration_levels(kp, tau)),
        ("dls.dls_joint_velocity", lambda: dls.dls_joint_velocity(ev.J, v_s)),
        ("dls.limit_joint_velocity", lambda: dls.limit_joint_velocity(q, v_s, q_min, q_max, 1e-3, 0.01, qdot_max)),
    ]
    total = 0.0
    print(f"{'function':32s} {'median µs/call':>15s}   ({args.calls} calls)")
    for name, fn in cases:
        us = _median_us(fn, args.calls)
        total += us
        print(f"{name:32s} {us:15.2f}")
    print(f"{'sum':32s} {total:15.2f}")


if __name__ == "__main__":
    main()
