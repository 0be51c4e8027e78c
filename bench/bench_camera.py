"""Camera of arm 2: ms per image of each render backend, µs per IBVS step and tracker refresh.

Run: ``python bench/bench_camera.py [--frames N] [--calls N]`` (defaults 40 frames per case,
5,000 calls per function). Images are rendered at the cell's home pose and at a pose where the
camera looks across the table at arm 1's wrist (more geoms in view). The GL rows say which
OpenGL backend ``auto`` picked on this machine; a backend that cannot start is reported, not run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scenes  # noqa: E402
from control import ibvs  # noqa: E402
from perception.camera import CameraImageSource  # noqa: E402
from perception.tracker import Tracker  # noqa: E402

#: Arm 2 looking across the table at arm 1's wrist (reached by the IBVS from home).
Q_SIDE_VIEW = np.array([0.06, -2.37, 4.11, -0.18, 0.23, 0.22])


def _ms(fn: Callable[[], object], frames: int) -> tuple[float, float]:
    fn()  # warm-up (shader compilation on the first GL frame)
    samples = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    samples.sort()
    return statistics.median(samples), samples[min(len(samples) - 1, int(0.95 * len(samples)))]


def _median_us(fn: Callable[[], object], calls: int, batch: int = 100) -> float:
    for _ in range(100):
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
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--calls", type=int, default=5_000)
    args = parser.parse_args()

    scene = scenes.load("romans_cell")
    home = scene.make_data()
    side = scene.make_data()
    side.qpos[scene.camera_arm.qpos_adr] = Q_SIDE_VIEW
    mujoco.mj_forward(scene.mj_model, side)

    print("render (ms per image: median / p95)")
    for width, height in ((320, 240), (160, 120)):
        for backend, shadows in (("auto", False), ("auto", True), ("projected", False)):
            t0 = time.perf_counter()
            src = CameraImageSource(scene, width, height, backend=backend, shadows=shadows)  # type: ignore[arg-type]
            init_s = time.perf_counter() - t0
            if shadows and src.backend == "projected":
                continue  # shadows are a GL option
            label = f"{src.backend}{' +shadows' if shadows else ''}"
            cells = []
            for name, data in (("home", home), ("side", side)):
                med, p95 = _ms(partial(src.render, data), args.frames)
                cells.append(f"{name} {med:6.1f} / {p95:6.1f}")
            note = f"  (fallback: {src.fallback_reason})" if src.fallback_reason else ""
            print(f"  {width}x{height}  {label:<22} init {init_s:5.2f} s   {'   '.join(cells)}{note}")
            src.close()

    arm = scene.camera_arm
    pdata = arm.model.createData()
    params = ibvs.IbvsParams()
    twist_params = ibvs.IbvsParams(arm_solver="twist")
    pts_w = np.array([[0.55, 0.15, 0.25], [0.50, 0.20, 0.02]])
    pts_c = pts_w - [0.82, 0.0, 0.625]
    q = np.asarray(arm.q_home)
    tracker = Tracker(scene, seed=0)
    t = [0.0]

    def tracker_refresh() -> None:
        t[0] += 1.0 / 30.0
        tracker.update(t[0], home)

    print("IBVS and tracker (median µs per call)")
    for name, fn in (
        ("visibility_task (2 points)", lambda: ibvs.visibility_task(params, pts_c)),
        ("ibvs_camera_twist (2 points)", lambda: ibvs.ibvs_camera_twist(params, pts_c)),
        (
            "camera_arm_qdot, joint solver",
            lambda: ibvs.camera_arm_qdot(params, arm.model, pdata, arm.tcp_frame_id, q, pts_w),
        ),
        (
            "camera_arm_qdot, twist solver",
            lambda: ibvs.camera_arm_qdot(twist_params, arm.model, pdata, arm.tcp_frame_id, q, pts_w),
        ),
        ("Tracker.update (a 30 Hz refresh)", tracker_refresh),
        ("Tracker.update (held)", lambda: tracker.update(t[0], home)),
    ):
        print(f"  {name:<34} {_median_us(fn, args.calls):8.1f}")


if __name__ == "__main__":
    main()
