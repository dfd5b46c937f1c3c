"""Benchmark: the whole DUT and CITR pipelines against a plain pandas parse of the same files.

Baseline: pandas.read_csv of every `*_traj_*_filtered.csv` under the root, nothing else. Pipeline: parse -> tracks
-> 15 Hz -> folds -> standardise -> validated zstd Parquet (`trajkit run dut|citr`). Prints rows/s of both and the
ratio of times (target: pipeline <= 1.5x baseline). Not a timed test.

    python bench/vci_pipeline.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import pandas as pd

from trajkit.core.settings import data_root
from trajkit.datasets.pipeline import run_pipeline


def baseline(files: list[Path]) -> int:
    """Parse every file with pandas; return the row count."""
    return sum(len(pd.read_csv(p)) for p in files)


def best(f, repeat: int) -> float:
    """Best wall time of `repeat` calls of f()."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("no shared data (set TRAJKIT_DATA): nothing to benchmark")
        return
    print(f"{platform.processor() or platform.machine()}, best of {args.repeat}")
    for name in ("dut", "citr"):
        files = sorted((root / name / "trajectories_filtered").rglob("*_traj_*_filtered.csv"))
        if not files:
            print(f"{name}: no files under {root / name}")
            continue
        rows = baseline(files)
        t_base = best(lambda f=files: baseline(f), args.repeat)
        with tempfile.TemporaryDirectory() as tmp:
            run_pipeline(name, root / name, tmp)  # warm-up (imports, caches)
            t_pipe = best(lambda n=name, t=tmp: run_pipeline(n, root / n, t), args.repeat)
        print(f"{name}: {len(files)} files, {rows} source rows | pandas read_csv {t_base * 1e3:.0f} ms "
              f"({rows / t_base / 1e6:.2f} M rows/s) | pipeline {t_pipe * 1e3:.0f} ms "
              f"({rows / t_pipe / 1e6:.2f} M rows/s) | pipeline / baseline = {t_pipe / t_base:.2f}x (target <= 1.5x)")


if __name__ == "__main__":
    main()
