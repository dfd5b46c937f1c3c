"""Benchmark: scans per second of the whole ARATH pipeline (`trajkit fuse-lidar`: bag read, perception,
tracking, shared stages, Parquet write) on the default simulated bag, and each stage's share of the time.

Baselines named: real time of the 10 Hz LiDAR (10 scans/s; the issue's target is >= 10x, floor 5x), and the
open3d variant of the same pipeline (RANSAC plane ground + voxel + DBSCAN) on the same scans.

    python bench/fuse_lidar.py [--bag out/arath-bags/herd.bag] [--variant-scans 300]

Without --bag it simulates the default scenario (40 cows, 16 beams, 120 s) first (not timed).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import open3d  # noqa: F401  (imported up front so its import time is not charged to the open3d variant)

from trajkit.robot.fusion import STAGE_NAMES, fuse_bag, load_spec, write_outputs
from trajkit.sim.herd import HerdConfig, simulate_herd

LIDAR_HZ = 10.0


def run(bag: Path, spec, max_scans: int | None = None) -> tuple[float, object, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    res = fuse_bag(bag, spec, max_scans=max_scans)
    with tempfile.TemporaryDirectory() as d:
        write_outputs(res, d, spec.stages)
    return time.perf_counter() - t0, res, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=None)
    ap.add_argument("--variant-scans", type=int, default=300, help="scans for the open3d variant")
    a = ap.parse_args()
    bag = a.bag
    if bag is None:
        bag = Path("out/arath-bags/herd.bag")
        if not bag.exists():
            print(f"simulating the default scenario into {bag} (not timed) ...", flush=True)
            simulate_herd(HerdConfig(), bag)
    print(f"machine: {os.cpu_count()} CPU cores, load average {os.getloadavg()[0]:.1f} at start; "
          f"bag {bag} ({bag.stat().st_size / 1e6:.0f} MB)")
    spec = load_spec()
    el, res, cpu = run(bag, spec)
    sps = res.n_scans / el
    print(f"\ndefault pipeline (grid ground, grid clustering): {res.n_scans} scans, "
          f"{res.n_points / res.n_scans:.0f} finite points/scan (of 28800 rays), {el:.2f} s")
    print(f"  end to end: {sps:.1f} scans/s = {sps / LIDAR_HZ:.1f}x real time of a {LIDAR_HZ:g} Hz LiDAR "
          f"(target 10x, floor 5x)")
    print(f"  CPU time of this process: {cpu:.2f} s = {res.n_scans / cpu:.1f} scans per CPU-second "
          f"(wall time is higher when other jobs share the cores)")
    per_scan = sum(res.timings.values())
    other = el - per_scan
    print("\n| stage | ms/scan | share |\n|---|---|---|")
    for name in STAGE_NAMES:
        print(f"| {name} | {res.timings[name] / res.n_scans * 1e3:.3f} | {res.timings[name] / el:.1%} |")
    print(f"| other (first pass: tf, odometry, detections; stages + Parquet) | {other / res.n_scans * 1e3:.3f} | "
          f"{other / el:.1%} |")

    spec2 = load_spec()
    spec2.perception.ground_method = "plane"
    spec2.perception.cluster_method = "dbscan"
    n = a.variant_scans
    el_d, res_d, _ = run(bag, spec, max_scans=n)
    el_v, res_v, _ = run(bag, spec2, max_scans=n)
    print(f"\nfirst {n} scans, end to end: default {res_d.n_scans / el_d:.1f} scans/s; open3d variant (plane RANSAC + "
          f"voxel {spec2.perception.voxel_m} m + DBSCAN) {res_v.n_scans / el_v:.1f} scans/s; "
          f"ratio default / open3d = {el_v / el_d:.2f}x")
    for name in ("ground", "cluster"):
        print(f"  {name}: default {res_d.timings[name] / res_d.n_scans * 1e3:.2f} ms/scan, "
              f"open3d {res_v.timings[name] / res_v.n_scans * 1e3:.2f} ms/scan")


if __name__ == "__main__":
    main()
