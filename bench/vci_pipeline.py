"""Benchmark: the DUT and CITR readers, and their whole pipelines, against a bare pandas parse of the same files.

Baseline: `pandas.read_csv` of every file the reader reads (the ones its table's `sources` list), nothing else.
Reader: `reader.read` (header checks, parse, sort and duplicate checks, sha256 of every file, world tracks) and
`concat_tracks` (the tracks handed to the shared stages). Target: reader <= 1.5x baseline. Pipeline: `trajkit run`
(reader -> 15 Hz -> folds -> standardise -> validated zstd Parquet), with its stages timed one by one (build_table
and write_table are shared stages in trajkit/table/). Medians of --repeat runs, interleaved so that machine noise
falls on all alike. `--source raw` (or `both`) times the raw `trajectories/` option. Not a timed test.

    python bench/vci_pipeline.py [--repeat 7] [--source filtered|raw|both]
"""

from __future__ import annotations

import argparse
import platform
import re
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from trajkit.core import resources
from trajkit.core.settings import data_root
from trajkit.datasets.pipeline import load_spec, run_pipeline, select_scenes
from trajkit.table.schema import write_table
from trajkit.table.stages import build_table, concat_tracks


def spec_file(name: str, source: str, tmp: Path) -> str | Path:
    """The packaged spec of `name` (filtered), or a copy of it with `[reader] source` set."""
    if source == "filtered":
        return name
    text = resources.packaged("pipelines", name).read_text()
    path = tmp / f"{name}_{source}.toml"
    path.write_text(re.sub(r"(?m)^\[reader\]\n", f'[reader]\nsource = "{source}"\n', text, count=1))
    return path


def timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def bench(name: str, root: Path, source: str, repeat: int, tmp: Path) -> None:
    spec = spec_file(name, source, tmp)
    sp = load_spec(spec)
    scenes = select_scenes(sp, root, None, False).read

    def read():
        return sp.reader.read(root, scenes, sp.settings, sp.path)

    result = read()  # warm-up (imports, page cache)
    files = [root / s["path"] for s in result.meta["sources"]]
    rows = sum(s["rows"] for s in result.meta["sources"])
    out = tmp / "out"
    run_pipeline(spec, root, out)
    t: dict[str, list[float]] = {k: [] for k in ("pandas", "reader", "build", "write", "pipeline")}
    for _ in range(repeat):
        t["pandas"].append(timed(lambda: [pd.read_csv(p) for p in files]))
        t0 = time.perf_counter()
        tracks = concat_tracks(read().tracks)
        t1 = time.perf_counter()
        table = build_table(tracks, sp.stages, {"dataset": name, **result.meta})
        t2 = time.perf_counter()
        write_table(table, out / "stages.parquet")
        t3 = time.perf_counter()
        t["reader"].append(t1 - t0)
        t["build"].append(t2 - t1)
        t["write"].append(t3 - t2)
        t["pipeline"].append(timed(lambda: run_pipeline(spec, root, out)))
    m = {k: statistics.median(v) for k, v in t.items()}
    base = m["pandas"]
    print(f"{name} {source}: {len(files)} files, {rows} rows | pandas read_csv {base * 1e3:.0f} ms "
          f"({rows / base / 1e6:.2f} M rows/s)")
    print(f"  reader   {m['reader'] * 1e3:5.0f} ms = {m['reader'] / base:.2f}x baseline (target <= 1.5x)")
    print(f"  pipeline {m['pipeline'] * 1e3:5.0f} ms = {m['pipeline'] / base:.2f}x baseline; its stages: reader "
          f"{m['reader'] * 1e3:.0f}, build_table {m['build'] * 1e3:.0f}, write_table {m['write'] * 1e3:.0f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--source", choices=["filtered", "raw", "both"], default="filtered")
    args = ap.parse_args()
    root = data_root()
    if root is None:
        print("no shared data (set TRAJKIT_DATA): nothing to benchmark")
        return
    print(f"{platform.processor() or platform.machine()}, median of {args.repeat}")
    sources = ["filtered", "raw"] if args.source == "both" else [args.source]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("dut", "citr"):
            folder = "trajectories_filtered" if "filtered" in sources else "trajectories"
            if not (root / name / folder).is_dir():
                print(f"{name}: no {folder}/ under {root / name}")
                continue
            for source in sources:
                bench(name, root / name, source, args.repeat, Path(tmp))


if __name__ == "__main__":
    main()
