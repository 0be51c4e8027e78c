"""Mode coaching's slow work (seed 004): fitting the SS-DMP of a taught path and tabulating its cycle,
and learning a cycle (eq. 19-22, 28, the refit and the new table), at T = 2,000 samples.

    python bench/bench_coaching.py            # medians and p95 of 20 runs each (target: < 50 ms each)

Prints the median and p95 wall time of ``server.modes.coaching.fit_job`` (a 3 s taught path of
400 samples) and ``learn_job`` (a cycle of 3,000 tick samples with a coached stretch), and of the
compiled DMP rollout alone, with the numpy reference's rollout of 200 samples for scale.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control import coaching as C  # noqa: E402
from control import ssdmp  # noqa: E402
from control.rotations import quat_to_matrix  # noqa: E402
from server.modes.coaching import TABLE_T, Samples, fit_job, learn_job  # noqa: E402


def _path(n: int = 400, dur: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, dur, n)
    u = t / dur
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    P = np.stack([0.3 * mj, 0.1 * np.sin(np.pi * mj), -0.08 * mj], 1) + np.array([0.45, 0.0, 0.6])
    Q = np.tile([0.0, 0.0, 1.0, 0.0], (n, 1))
    return t, P, Q


def _times(fn, runs: int = 20) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    fn()  # warm (compiles or loads the kernels)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return statistics.median(ts), ts[int(0.95 * (len(ts) - 1))]


def main() -> None:
    prm = C.CoachingParams()
    path = _path()
    first = fit_job(1, "v", [path], prm)
    tab = first.table
    n = 3000
    tp = np.linspace(0.0, tab.duration, n)
    p_m = np.stack([np.interp(tp, tab.t, tab.p[:, j]) for j in range(3)], 1)
    p_m[1200:1800, 2] += 0.04 * np.sin(np.linspace(0.0, np.pi, 600))
    R = np.broadcast_to(quat_to_matrix([0.0, 0.0, 1.0, 0.0]), (n, 3, 3)).copy()
    zeta = np.where((tp > tab.duration * 0.4) & (tp < tab.duration * 0.6), 0.8, 0.4)
    samples = Samples(t=tp, p_m=p_m, R_m=R, nu=np.ones(n), zeta=zeta)
    for name, fn in (
        ("fit_job (taught path → table)", lambda: fit_job(1, "v", [path], prm)),
        ("learn_job (a cycle → next table)", lambda: learn_job(2, "v", 0, tab, samples, True, prm)),
        (f"rollout_compiled (T = {TABLE_T})", lambda: ssdmp.rollout_compiled(tab.dmp, TABLE_T)),
        ("rollout reference (T = 200)", lambda: ssdmp.rollout(tab.dmp, 200)),
    ):
        med, p95 = _times(fn, 20 if "reference" not in name else 3)
        print(f"{name}: median {med * 1e3:.1f} ms, p95 {p95 * 1e3:.1f} ms")
    print(f"target: fit_job and learn_job each < 50 ms at T = {TABLE_T}")


if __name__ == "__main__":
    main()
