"""Benchmark: the ETH/UCY reader, and the whole pipeline, against a bare pandas parse of the same files.

Baseline: pandas.read_csv (C parser, whitespace separated, no header) of every file the reader reads (each scene's
obsmat.txt or annotation.vsp; a vsp line's comment words are parsed as further columns), nothing else. Reader:
`EthUcyReader.read` on every scene as the pipeline calls it (read, hash, parse and check, sample the splines at the
2.5 Hz grid's points, pixels -> metres). Pipeline: reader -> 2.5 Hz -> folds -> standardise -> validated zstd Parquet
(`trajkit run eth_ucy`). Prints the best wall times and the ratios to the baseline (target: reader <= 1.5x). Not a timed
test.

    python bench/eth_ucy_pipeline.py [--root DIR] [--repeat 5]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import pandas as pd

from trajkit.core.settings import data_root
from trajkit.datasets.pipeline import load_spec, run_pipeline


def baseline(files: list[Path]) -> int:
    """Parse every file with pandas; return the row count."""
    return sum(len(pd.read_csv(p, sep=r"\s+", header=None, names=range(8))) for p in files)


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
    ap.add_argument("--root", type=Path, default=None, help="the eth_ucy folder (default: $TRAJKIT_DATA/eth_ucy)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    root = args.root or ((data_root() or Path("/nonexistent")) / "eth_ucy")
    if not root.is_dir():
        print(f"no ETH/UCY data at {root} (set TRAJKIT_DATA or --root): nothing to benchmark")
        return
    spec = load_spec("eth_ucy")
    scenes = spec.reader.scenes(root)
    files = [spec.reader.scene_path(root, s) for s in scenes]
    rows = baseline(files)

    def read() -> None:
        spec.reader.read(root, scenes, spec.settings, spec.path, stages=spec.stages)

    with tempfile.TemporaryDirectory() as tmp:
        run_pipeline("eth_ucy", root, tmp)  # warm-up (imports, caches)
        # interleaved, so that a load from elsewhere on the machine weighs on all three alike
        times = [best(f, 1) for _ in range(args.repeat)
                 for f in (lambda: baseline(files), read, lambda: run_pipeline("eth_ucy", root, tmp))]
    t_base, t_read, t_pipe = (min(times[i::3]) for i in range(3))
    print(f"{platform.processor() or platform.machine()}, best of {args.repeat}; {len(files)} files "
          f"({', '.join(scenes)}), {rows} lines")
    print(f"pandas read_csv {t_base * 1e3:.1f} ms | reader {t_read * 1e3:.1f} ms = {t_read / t_base:.2f}x "
          f"(target <= 1.5x) | whole pipeline to Parquet {t_pipe * 1e3:.1f} ms = {t_pipe / t_base:.2f}x")


if __name__ == "__main__":
    main()
