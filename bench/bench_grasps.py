"""Median time of grasp detection and filtering on a merged cloud of the default scene.

Run: ``python bench/bench_grasps.py [--runs N] [--voxel M] [--seed S] [--scan [--no-cache]]``.
The cloud is built from the true MuJoCo geometry of the objects on a table patch at the given
spacing (``tests/perception/test_grasps.py::scene_cloud``), or, with ``--scan``, taken from
``perception.scan.scan`` (virtual RGB-D scan merged by ICP; cached). Prints the median wall and
CPU time of :func:`perception.grasp_detection.detect_grasps` (GPD, ten Pas et al. 2017) and of
:func:`perception.grasps.filter_grasps` (seed 001 §3.1: IK, constraint cost, spread), the
number of raw and kept candidates, and the kept candidates per object. Target: detect + filter
under 5 s on the 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scenes  # noqa: E402
from perception.grasp_detection import detect_grasps  # noqa: E402
from perception.grasp_params import GraspParams, HandGeometry  # noqa: E402
from perception.grasps import filter_grasps  # noqa: E402
from perception.segmentation import workspace_crop  # noqa: E402
from tests.perception import test_grasps as helpers  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--voxel", type=float, default=helpers.SPACING_M, help="cloud spacing (m)")
    parser.add_argument("--seed", type=int, default=0, help="object layout (0: the authored one)")
    parser.add_argument("--scan", action="store_true", help="use perception.scan instead of the true geometry")
    parser.add_argument("--no-cache", action="store_true", help="with --scan: neither read nor write the scan cache")
    args = parser.parse_args()

    scene = scenes.load()
    data = scene.make_data()
    if args.seed:
        scenes.relayout(scene, data, args.seed)
        import mujoco

        mujoco.mj_forward(scene.mj_model, data)
    if args.scan:
        from perception import scan

        res = scan.scan(scene, data, use_cache=not args.no_cache)
        P, N = res.points, res.normals
        source = f"perception.scan ({'cache' if res.from_cache else 'fresh'})"
    else:
        P, N = helpers.scene_cloud(scene, data, spacing=args.voxel)
        source = f"true geometry at {args.voxel * 1e3:.1f} mm"
    hand = HandGeometry.from_scene(scene)
    params = GraspParams()
    mask = workspace_crop(P, scene)
    Pw, Nw = P[mask], N[mask]

    t_det, t_fil, c_det, c_fil = [], [], [], []
    raw = kept = None
    for _ in range(args.runs):
        w0, c0 = time.perf_counter(), time.process_time()
        raw = detect_grasps(Pw, Nw, hand, params)
        w1, c1 = time.perf_counter(), time.process_time()
        kept = filter_grasps(raw, scene, params)
        w2, c2 = time.perf_counter(), time.process_time()
        t_det.append(w1 - w0)
        t_fil.append(w2 - w1)
        c_det.append(c1 - c0)
        c_fil.append(c2 - c1)
    assert raw is not None and kept is not None

    per_object: dict[str, int] = {o.name: 0 for o in scene.objects}
    for p in kept.positions:
        per_object[helpers.object_of(scene, data, p).name] += 1
    med = statistics.median
    print(f"cloud: {len(P)} points ({len(Pw)} in the workspace), {source}; {args.runs} runs")
    print(f"detect : median {med(t_det):.3f} s wall, {med(c_det):.3f} s CPU")
    print(f"filter : median {med(t_fil):.3f} s wall, {med(c_fil):.3f} s CPU (IK and H(q) at grasp and pre-grasp)")
    total = [a + b for a, b in zip(t_det, t_fil, strict=True)]
    print(f"total  : median {med(total):.3f} s wall (target < 5 s)")
    print(f"raw candidates: {len(raw)} on {len(raw.cluster_centroids)} clusters; kept: {len(kept)}")
    print("kept per object: " + ", ".join(f"{k} {v}" for k, v in per_object.items()))
    np.set_printoptions(precision=3, suppress=True)
    for i in range(len(kept)):
        print(
            f"  {i:2d} cluster {kept.cluster[i]} p={kept.positions[i]} closing={kept.rotations[i][:, 0]} "
            f"approach={kept.rotations[i][:, 2]} width={kept.widths_m[i] * 1e3:.1f} mm score={kept.scores[i]:.3f}"
        )


if __name__ == "__main__":
    main()
