"""Seed 003's slow work (control/learned.py): a refit of the trajectory distribution and the
information gain of a new execution, N = 25 demonstrations of T = 200 steps (the learned-mode
issue's target: each < 100 ms as slow work). Prints medians and p95 over the runs; asserts nothing.

    python bench/bench_learned.py [--n 25] [--t 200] [--runs 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from control import learned as L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=25)
    ap.add_argument("--t", type=int, default=200)
    ap.add_argument("--runs", type=int, default=30)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    S = rng.normal(size=(args.n, 3)) * 0.05 + [0.5, 0.0, 0.05]
    X = np.cumsum(rng.normal(size=(args.n, args.t, 6)) * 1e-3, axis=1)
    s_new, x_new = S[:1] + 0.01, X[:1] + 0.002

    def refit() -> None:
        w = L.locality_weights(S, s_new[0], h=0.01)
        fit = L.lwr_fit(S, X, w, ridge=1e-6)
        K = L.stiffness(fit.cov[:, :3, :3], 500.0, 5e3)
        L.damping(K, 0.5)
        K_phi = L.stiffness(fit.cov[:, 3:, 3:], 5.0, 100.0)
        L.damping(K_phi, 0.5)

    def gain() -> None:
        L.information_gain(S, X, s_new, x_new)

    jobs = (("refit (LWR, eq. 8-10, K and B for every t, eq. 12-14)", refit), ("information gain (eq. 15-16)", gain))
    for name, fn in jobs:
        fn()
        ts = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        a = np.array(ts) * 1e3
        p50, p95 = np.median(a), np.percentile(a, 95)
        print(f"{name:58s} N={args.n} T={args.t}: median {p50:7.2f} ms  p95 {p95:7.2f} ms  (target < 100 ms)")


if __name__ == "__main__":
    main()
