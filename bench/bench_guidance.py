"""Median and p99 µs per call of the grasp guidance (seed 001, eq. 13-18) vs the number of candidates.

Run: ``python bench/bench_guidance.py [--calls N]``. Targets (one 1 ms tick on a 2-core machine):
10 candidates < 50 µs, 1,000 candidates < 1 ms. The candidates are spread around the gripper
(2 cm, 0.5 rad) so that every branch of eq. 13-14 and the eq. 18 fade are exercised. Also times
the condition-SF twist (seed 001, eq. 25) that runs in the same tick in mode ``fixed``.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control.guidance import GuidanceParams, guidance_wrench  # noqa: E402
from control.rotations import exp_so3  # noqa: E402
from control.shared_fixed import SFParams, master_to_lambda, sf_twist  # noqa: E402

TARGETS_US = {10: 50.0, 1000: 1000.0}


def _stats_us(fn: Callable[[], object], calls: int) -> tuple[float, float]:
    for _ in range(min(200, calls)):  # warm-up
        fn()
    samples = np.empty(calls)
    gc.disable()
    try:
        for k in range(calls):
            t0 = time.perf_counter_ns()
            fn()
            samples[k] = time.perf_counter_ns() - t0
    finally:
        gc.enable()
    return statistics.median(samples.tolist()) / 1e3, float(np.percentile(samples, 99)) / 1e3


def _candidates(rng: np.random.Generator, n: int, p_s: np.ndarray, R_s: np.ndarray):
    P = p_s + rng.normal(scale=0.02, size=(n, 3))
    R = np.matmul(np.array([exp_so3(v) for v in rng.normal(scale=0.5, size=(n, 3))]), R_s)
    return P, R


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000, help="calls per case (fewer for large N)")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    p_s, R_s = np.array([0.4, 0.0, 0.2]), exp_so3([3.0, 0.1, 0.0])
    print(f"{'case':42s} {'median µs':>10s} {'p99 µs':>10s} {'µs/cand':>8s}  target")
    ok = True
    for variant in ("paper", "continuous"):
        params = GuidanceParams(variant=variant)
        for n in (1, 10, 100, 1000, 10000):
            P, R = _candidates(rng, n, p_s, R_s)
            calls = max(50, min(args.calls, args.calls * 100 // n))

            def call(g: GuidanceParams = params, P: np.ndarray = P, R: np.ndarray = R) -> object:
                return guidance_wrench(g, p_s, R_s, P, R)

            med, p99 = _stats_us(call, calls)
            target = TARGETS_US.get(n)
            verdict = ""
            if target is not None:
                verdict = f"< {target:g} µs: {'ok' if med < target else 'MISSED'}"
                ok &= med < target
            print(f"{'guidance_wrench ' + variant + f' N={n}':42s} {med:10.1f} {p99:10.1f} {med / n:8.2f}  {verdict}")
    sp = SFParams()
    v_m = np.array([0.01, 0.02, -0.01, 0.0, 0.0, 0.1])
    p_o = p_s + R_s @ np.array([0.02, -0.01, 0.3])
    lam = master_to_lambda(sp, R_s, v_m).lam
    for name, fn in (
        ("shared_fixed.master_to_lambda", lambda: master_to_lambda(sp, R_s, v_m)),
        ("shared_fixed.sf_twist", lambda: sf_twist(sp, p_s, R_s, p_o, lam)),
    ):
        med, p99 = _stats_us(fn, args.calls)
        print(f"{name:42s} {med:10.1f} {p99:10.1f}")
    print("targets met" if ok else "TARGETS MISSED")


if __name__ == "__main__":
    main()
