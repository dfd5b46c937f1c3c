"""Benchmark: the whole SDD pipeline against a plain pandas parse-and-scale baseline on the same files.

Baseline: pandas.read_csv(sep=" ") + box centre x metres-per-pixel, nothing else. Pipeline: parse -> world ->
type filter -> 15 Hz -> folds -> standardise -> validated zstd Parquet (trajkit.datasets.pipeline.run_pipeline).
Prints rows/s of both and the ratio of times (target: pipeline <= 1.5x baseline). Not a timed test.

    python bench/sdd_pipeline.py [--sdd-root DIR] [--repeat 3]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from trajkit.core import resources
from trajkit.core.settings import data_root
from trajkit.datasets.geometry import from_landmark_distances, read_landmark_table
from trajkit.datasets.pipeline import run_pipeline
from trajkit.datasets.registry import get_reader
from trajkit.datasets.sdd import SDD_COLUMNS, sdd_video_path

SPEC = resources.packaged("pipelines", "sdd")


def baseline(paths: dict[str, Path], scales: dict[str, float]) -> int:
    """Parse with pandas and scale box centres to metres; return the row count."""
    n = 0
    for video, p in paths.items():
        df = pd.read_csv(p, sep=" ", header=None, names=list(SDD_COLUMNS))
        s = scales[video]
        x = (df["xmin"] + df["xmax"]) * 0.5 * s
        y = (df["ymin"] + df["ymax"]) * 0.5 * -s
        n += len(x) + 0 * len(y)
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sdd-root", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    root = args.sdd_root or (data_root() / "sdd" if data_root() else None)
    if root is None or not (root / "H_SDD.txt").is_file():
        print("no SDD data (set TRAJKIT_DATA or --sdd-root): nothing to benchmark")
        return 0
    videos = get_reader("sdd").scenes(root)
    paths = {v: sdd_video_path(root, v) for v in videos}
    lm = read_landmark_table(root / "H_SDD.txt")
    videos = [v for v in videos if v in lm]
    paths = {v: paths[v] for v in videos}
    scales = {v: from_landmark_distances(v, lm[v], "H_SDD.txt").record()["scale_m_per_px"] for v in videos}

    rows = baseline(paths, scales)  # warm the page cache and imports
    with tempfile.TemporaryDirectory() as tmp:
        run_pipeline(SPEC, root, tmp, videos=videos)
        tb, tp = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            baseline(paths, scales)
            tb.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            run_pipeline(SPEC, root, tmp, videos=videos)
            tp.append(time.perf_counter() - t0)
    b, p = min(tb), min(tp)
    print(f"machine: {platform.processor() or platform.machine()}, python {sys.version.split()[0]}, "
          f"pandas {pd.__version__}; {len(videos)} SDD videos, {rows} annotation rows; best of {args.repeat}")
    print(f"baseline (pandas read_csv + centre x scale): {b:.3f} s  {rows / b:,.0f} rows/s")
    print(f"trajkit full pipeline (to Parquet):          {p:.3f} s  {rows / p:,.0f} rows/s")
    print(f"ratio pipeline / baseline: {p / b:.2f}x  (target <= 1.5x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
