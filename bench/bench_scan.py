"""Median timings and registration errors of the virtual RGB-D scan (seed 001 §3.1).

Run: ``python bench/bench_scan.py [--runs N] [--views V]`` (default 3 runs of 18 views). Each
run is a full :func:`perception.scan.scan` of the default scene with ``use_cache=False``; then
a scan is written to a temporary cache directory and read back to time a cache hit. Wall and
CPU (all threads) times are both printed, because the machine may be shared.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scenes  # noqa: E402
from perception import scan as scan_mod  # noqa: E402
from perception.scan_params import ScanParams  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--views", type=int, default=18)
    args = parser.parse_args()

    scene = scenes.load("romans_cell")
    params = ScanParams(n_views=args.views)
    walls, cpus, results = [], [], []
    for k in range(args.runs):
        t0, c0 = time.perf_counter(), time.process_time()
        res = scan_mod.scan(scene, None, params, use_cache=False)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        results.append(res)
        print(f"run {k + 1}/{args.runs}: {walls[-1]:.2f} s wall, {cpus[-1]:.2f} s CPU", file=sys.stderr)

    def med(key: str) -> float:
        return statistics.median(r.timings_s.get(key, float("nan")) for r in results)

    n_views = len(results[0].views)
    print(f"scan of {n_views} views, {params.width_px}x{params.height_px} px, voxel {params.voxel_m * 1e3:.1f} mm")
    print(
        f"  total                {statistics.median(walls):7.2f} s wall (median of {args.runs}), "
        f"{statistics.median(cpus):.2f} s CPU"
    )
    print(f"  plan viewpoints (IK) {med('plan'):7.3f} s")
    print(f"  render per view      {med('render') / n_views * 1e3:7.1f} ms ({med('render'):.2f} s)")
    print(f"  preprocess           {med('preprocess'):7.3f} s (voxel, normals)")
    print(f"  ICP                  {med('icp'):7.3f} s ({results[0].registration_error['n_edges_tried']:.0f} edges)")
    print(f"  pose graph           {med('pose_graph'):7.3f} s")
    print(f"  merge                {med('merge'):7.3f} s")
    print(f"  evaluate (truth)     {med('evaluate'):7.3f} s")
    print(f"  points               {statistics.median(len(r.points) for r in results):7.0f}")
    e = results[0].registration_error
    print("registration (run 1; deterministic in the seed):")
    for name in ("surface", "surface_before", "surface_true_pose"):
        print(
            f"  {name:18s} mean {e[name + '_mean_m'] * 1e3:5.2f} mm, median {e[name + '_median_m'] * 1e3:5.2f} mm, "
            f"p95 {e[name + '_p95_m'] * 1e3:5.2f} mm"
        )
    print(
        f"  pose before (injected)  mean {e['pose_before_mean_m'] * 1e3:5.2f} mm / {e['pose_before_mean_deg']:.3f}°, "
        f"max {e['pose_before_max_m'] * 1e3:5.2f} mm / {e['pose_before_max_deg']:.3f}°"
    )
    print(
        f"  pose after              mean {e['pose_after_mean_m'] * 1e3:5.2f} mm / {e['pose_after_mean_deg']:.3f}°, "
        f"max {e['pose_after_max_m'] * 1e3:5.2f} mm / {e['pose_after_max_deg']:.3f}°"
    )
    print(
        f"  pose after, gauge-free  mean {e['pose_relative_mean_m'] * 1e3:5.2f} mm / {e['pose_relative_mean_deg']:.3f}°"
    )
    print(f"  depth noise σ (mean)    {e['noise_sigma_mean_m'] * 1e3:5.2f} mm")

    with tempfile.TemporaryDirectory() as tmp:
        scan_mod.scan(scene, None, params, cache_dir=Path(tmp))
        hits = []
        for _ in range(5):
            t0 = time.perf_counter()
            res = scan_mod.scan(scene, None, params, cache_dir=Path(tmp))
            hits.append(time.perf_counter() - t0)
            assert res.from_cache
    print(
        f"cache hit             {statistics.median(hits) * 1e3:7.1f} ms (median of 5, includes make_data and the key)"
    )


if __name__ == "__main__":
    main()
