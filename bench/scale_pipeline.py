"""Benchmark: `trajkit run` with the local executor against a local process pool and Ray tasks, with 1 and 2
workers each, on the shared SDD, DUT, CITR and ETH/UCY data (a dataset that is absent is skipped); and what each
executor costs per task.

Each configuration runs the whole pipeline (read, shared stages, validated zstd Parquet) in this process through
`run_pipeline`, `--repeat` times; the best wall time is kept, and the tables of every executor are checked to be
byte-identical. A process run includes starting its pool (the forkserver itself starts once per benchmark, at the
first process run, which is a warm-up run not timed). Ray runs on one local Ray of 2 CPUs started once here (as a
running cluster would be; its start and shutdown are timed separately), `x1` and `x2` being at most 1 or 2 tasks in
flight. The overhead per task is that of no-op tasks (`executors.noop_task`): (time of 1 + N tasks - time of 1
task) / N, the pool's or Ray's start excluded. Prints the times, the speed-ups over local, the machine and its load
average before and after (the figures of a loaded machine are not those of an idle one). `--generated N` adds N
generated SDD-format videos (trajkit.datasets.samples; 60 agents, 6,000 frames each: heavier units than the shared
clips). `--no-ray` leaves Ray out. Not a timed test.

The bag pipeline (`trajkit fuse-lidar` over several bags, trajkit.robot.fuse_bags): `--bags N` generated herd bags
(`--bag-cows` cows, `--bag-duration` seconds, seeds 0..N-1; simulated once into `--bag-cache`, not timed) fused
with the same five configurations, `--bag-repeat` times each (best kept), every bag's files checked to be
byte-identical to local's. `--only bags` (or `datasets`) runs one part alone.

    python bench/scale_pipeline.py [--root DIR] [--repeat 3] [--generated 0] [--noop 200] [--no-ray]
        [--only all|datasets|bags] [--bags 4] [--bag-cows 40] [--bag-duration 30] [--bag-repeat 1]
        [--bag-cache out/scale-bags]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from trajkit.core.executors import noop_task, run_tasks
from trajkit.core.provenance import source_commit
from trajkit.core.settings import data_root
from trajkit.datasets.pipeline import run_pipeline
from trajkit.datasets.samples import write_synthetic_sdd
from trajkit.robot.fuse_bags import fuse_bags  # imported before any pool: its forkserver preloads the bag pipeline
from trajkit.sim.herd import HerdConfig, simulate_herd

DATASETS = {"sdd": "H_SDD.txt", "dut": "trajectories_filtered", "citr": "trajectories_filtered", "eth_ucy": "ucy"}
"""Packaged spec name -> a file or folder that marks its data under `<root>/<name>/`."""
CONFIGS = (("local", None), ("process", 1), ("process", 2), ("ray", 1), ("ray", 2))


def run_once(name: str, root: Path, out: Path, executor: str, workers: int | None) -> tuple[float, bytes]:
    """Wall time of one pipeline run and the bytes of the table it wrote (`name` "generated": every SDD video
    under `root`)."""
    spec, scenes = ("sdd", ["all"]) if name == "generated" else (name, None)
    t0 = time.perf_counter()
    path = run_pipeline(spec, root, out, scenes=scenes, executor=executor, workers=workers)
    return time.perf_counter() - t0, path.read_bytes()


def noop_overhead(executor: str, workers: int, n: int) -> float:
    """Seconds per no-op task of `executor` with `workers`: (1 + n tasks - 1 task) / n, start-up excluded."""
    def run(k: int) -> float:
        t0 = time.perf_counter()
        for _ in run_tasks(executor, noop_task, [(i, ()) for i in range(k)], workers):
            pass
        return time.perf_counter() - t0

    run(1)  # warm (Ray's workers, the forkserver)
    return (min(run(1 + n) for _ in range(2)) - min(run(1) for _ in range(2))) / n


def herd_bags(cache: Path, n: int, cows: int, duration: float) -> list[Path]:
    """`n` generated herd bags (seeds 0..n-1) under `cache`, simulated only when absent (each written atomically)."""
    cache.mkdir(parents=True, exist_ok=True)
    paths = [cache / f"herd_c{cows}_d{duration:g}_s{seed}.bag" for seed in range(n)]
    for seed, path in enumerate(paths):
        if not path.exists():
            t0 = time.perf_counter()
            simulate_herd(HerdConfig(n_cows=cows, duration_s=duration, seed=seed), path)
            print(f"simulated {path} in {time.perf_counter() - t0:.1f} s (not timed)")
    return paths


def files_of(root: Path) -> dict[str, bytes]:
    """Every file under `root` by relative path, with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def bench_bags(args: argparse.Namespace, configs: list[tuple[str, int | None]], bags: list[Path],
               tmp: Path) -> None:
    """The bag pipeline with each configuration: wall seconds (best of `--bag-repeat`), speed-up over local."""
    for _ in run_tasks("process", noop_task, [(0, ())], 1):  # the forkserver starts here, not in a timed run
        pass
    load0 = os.getloadavg()
    best: dict[str, float] = {}
    task_s: dict[str, float] = {}
    ref = None
    for executor, workers in configs:
        label = executor if workers is None else f"{executor} x{workers}"
        for r in range(args.bag_repeat):
            out = tmp / f"bags-{label}-{r}".replace(" ", "")
            t0 = time.perf_counter()
            done = fuse_bags(bags, out, executor=executor, workers=workers)
            dt = time.perf_counter() - t0
            if dt < best.get(label, float("inf")):
                best[label], task_s[label] = dt, sum(d.seconds for d in done)
            data = files_of(out)
            if ref is None:
                ref = data
            elif data != ref:
                raise SystemExit(f"bags: {label} wrote other bytes than local")
    load1 = os.getloadavg()
    scans = sum(d.result.n_scans for d in done)
    print(f"\nbag pipeline: {len(bags)} generated herd bags of {args.bag_cows} cows x {args.bag_duration:g} s "
          f"({scans} scans in all), best of {args.bag_repeat} wall seconds; files byte-identical across executors")
    print(f"{'config':<12}{'wall s':>10}{'vs local':>10}{'task s':>10}")
    for label, dt in best.items():
        print(f"{label:<12}{dt:>10.2f}{best['local'] / dt:>9.2f}x{task_s[label]:>10.2f}")
    print(f"(task s: the bags' own fuse + stages seconds, summed over the workers)\n"
          f"load average before the bag part {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")


def start_ray() -> float:
    """Start the benchmark's local Ray (2 CPUs, quiet); return the seconds it took."""
    import logging

    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    return time.perf_counter() - t0


def find_datasets(root: Path | None) -> dict[str, Path]:
    """The shared datasets present under `root` (default: the data root), saying which are skipped."""
    base = root or data_root()
    if base is None:
        raise SystemExit("no data: set TRAJKIT_DATA or pass --root (or --only bags)")
    present = {n: base / n for n, marker in DATASETS.items() if (base / n / marker).exists()}
    for n in DATASETS:
        if n not in present:
            print(f"skipped {n}: no {base / n / DATASETS[n]}")
    if not present:
        raise SystemExit(f"none of {', '.join(DATASETS)} under {base}")
    return present


def bench_datasets(args: argparse.Namespace, configs: list[tuple[str, int | None]], present: dict[str, Path],
                   tmp: Path) -> None:
    """`trajkit run` on each dataset with each configuration, then the overhead per no-op task."""
    best: dict[tuple[str, str], float] = {}
    if args.generated > 0:
        present["generated"] = write_synthetic_sdd(tmp / "generated", {
            f"synth_{i}": 0.035 for i in range(args.generated)}, n_agents=60, n_frames=6000)
    run_once(next(iter(present)), next(iter(present.values())), tmp / "warm", "process", 1)  # forkserver
    for name, root in present.items():
        ref = None
        for executor, workers in configs:
            label = executor if workers is None else f"{executor} x{workers}"
            times = []
            for r in range(args.repeat):
                dt, data = run_once(name, root, tmp / f"{name}-{label}-{r}".replace(" ", ""), executor, workers)
                times.append(dt)
                if ref is None:
                    ref = data
                elif data != ref:
                    raise SystemExit(f"{name}: {label} wrote other bytes than local")
            best[name, label] = min(times)
    overhead = {(e, w): noop_overhead(e, w, args.noop) for e, w in configs if w is not None and args.noop > 0}
    labels = [e if w is None else f"{e} x{w}" for e, w in configs]
    print(f"\nbest of {args.repeat} wall seconds (whole pipeline; tables byte-identical across executors)")
    print(f"{'dataset':<10}" + "".join(f"{lb:>12}" for lb in labels) + "".join(f"{'vs ' + lb:>14}"
                                                                             for lb in labels[1:]))
    for name in [*present, "total"]:
        t = {lb: (sum(best[n, lb] for n in present) if name == "total" else best[name, lb]) for lb in labels}
        print(f"{name:<10}" + "".join(f"{t[lb]:>12.3f}" for lb in labels)
              + "".join(f"{t['local'] / t[lb]:>13.2f}x" for lb in labels[1:]))
    if overhead:
        print(f"\noverhead per no-op task ({args.noop} tasks, start-up excluded): "
              + ", ".join(f"{e} x{w} {1e3 * dt:.2f} ms" for (e, w), dt in overhead.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=None, help="folder holding sdd/, dut/, citr/, eth_ucy/ "
                    "(default: $TRAJKIT_DATA or ../shared/data)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--generated", type=int, default=0, help="also N generated SDD videos (0: none)")
    ap.add_argument("--noop", type=int, default=200, help="no-op tasks for the overhead per task (0: skip)")
    ap.add_argument("--no-ray", action="store_true", help="leave the ray executor out")
    ap.add_argument("--only", choices=("all", "datasets", "bags"), default="all", help="run one part alone")
    ap.add_argument("--bags", type=int, default=4, help="generated herd bags for the bag pipeline (0: none)")
    ap.add_argument("--bag-cows", type=int, default=40)
    ap.add_argument("--bag-duration", type=float, default=30.0, help="seconds per bag")
    ap.add_argument("--bag-repeat", type=int, default=1)
    ap.add_argument("--bag-cache", type=Path, default=Path("out/scale-bags"), help="where the bags are kept")
    args = ap.parse_args()
    configs = [c for c in CONFIGS if not (args.no_ray and c[0] == "ray")]
    present = find_datasets(args.root) if args.only != "bags" else {}
    bags = herd_bags(args.bag_cache, args.bags, args.bag_cows, args.bag_duration) \
        if args.only != "datasets" and args.bags > 0 else []
    load0 = os.getloadavg()
    print(f"commit {source_commit()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, load average before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    ray_start = start_ray() if not args.no_ray else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if present:
                bench_datasets(args, configs, present, Path(tmp))
            if bags:
                bench_bags(args, configs, bags, Path(tmp))
    finally:
        ray_stop = None
        if ray_start is not None:
            import ray

            t0 = time.perf_counter()
            ray.shutdown()
            ray_stop = time.perf_counter() - t0
    if ray_start is not None:
        print(f"\nlocal Ray of 2 CPUs: start {ray_start:.2f} s, shutdown {ray_stop:.2f} s (once per run when trajkit "
              "starts its own Ray)")
    load1 = os.getloadavg()
    print(f"\nload average after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")


if __name__ == "__main__":
    main()
