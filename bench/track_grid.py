"""Track metrics over a grid of simulated scenarios: simulate a herd bag -> `fuse_lidar` -> `track_eval.evaluate`
for every combination of herd size, LiDAR beams, response strength and seed, so the pipeline is measured on many
worlds, not one default (issue 13, "An honest simulator").

    python bench/track_grid.py --out out/track_grid [--cows 20,40,80,150] [--beams 16,32] [--strengths 0,1,2]
                               [--seeds 0,1] [--duration 30] [--work DIR]

Per run: MOTA, IDF1, HOTA, RMSE, ID switches, false positives and misses on the visible cows (>= 10 LiDAR returns,
`eval-tracks`' default), MOTA / IDF1 with every cow within 15 m counted (`--min-returns 0`), and how often a cow
within 15 m was partly / fully hidden by other objects (from the simulator's unoccluded-return counts). Writes
`track_grid.md` (means over seeds, then every run), `.csv` and `.json` into --out as one unit. Each finished run's
metrics are kept in --work (default: <out>.work), so an interrupted grid resumes; bags are deleted after use.
"""

from __future__ import annotations

import argparse
import io
import itertools
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd

from trajkit.core import markdown
from trajkit.core.io import write_texts
from trajkit.core.progress import progress
from trajkit.core.provenance import source_commit
from trajkit.robot.fusion import fuse_lidar
from trajkit.robot.track_eval import evaluate
from trajkit.sim.herd import HerdConfig, simulate_herd
from trajkit.sim.truth_stats import by_body

KEYS = ["cows", "beams", "strength", "seed"]
SHOWN = ["MOTA", "IDF1", "HOTA", "RMSE m", "ID switches", "false positives", "misses", "MOTA all", "IDF1 all",
         "recall calf", "recall cow", "recall large", "RMSE calf", "partly hidden", "fully hidden", "wall s"]


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x]


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x]


def run_one(cows: int, beams: int, strength: float, seed: int, duration: float, work: Path) -> dict[str, Any]:
    """One scenario end to end; the bag and tracks live in `work` only while it runs."""
    name = f"c{cows}_b{beams}_s{strength:g}_seed{seed}"
    bag, tracks = work / f"{name}.bag", work / f"{name}_tracks"
    t0 = time.perf_counter()
    cfg = HerdConfig(n_cows=cows, beams=beams, response_strength=strength, seed=seed, duration_s=duration)
    summary = simulate_herd(cfg, bag)
    t_sim = time.perf_counter() - t0
    try:
        fuse_lidar(bag, tracks)
        vis = evaluate(bag, tracks, min_returns=10)
        every = evaluate(bag, tracks, min_returns=0)
        body = by_body(bag, tracks)
    finally:
        bag.unlink(missing_ok=True)
        shutil.rmtree(tracks, ignore_errors=True)
    occ = summary["occlusion"]
    n = max(occ["cow_scans"], 1)
    return {"cows": cows, "beams": beams, "strength": strength, "seed": seed,
            "MOTA": vis["MOTA"], "IDF1": vis["IDF1"], "HOTA": vis["HOTA"], "RMSE m": vis["RMSE m"],
            "ID switches": vis["ID switches"], "false positives": vis["false positives"], "misses": vis["misses"],
            "ground-truth objects": vis["ground-truth objects"], "class accuracy": vis["class accuracy"],
            "MOTA all": every["MOTA"], "IDF1 all": every["IDF1"], "misses all": every["misses"],
            "cow scans within 15 m": occ["cow_scans"], "partly hidden": occ["partly_hidden"] / n,
            "fully hidden": occ["fully_hidden"] / n, "under 10 returns": occ["under_10_returns"] / n,
            **{f"recall {k}": body.get(k, {}).get("recall", float("nan")) for k in ("calf", "cow", "large")},
            **{f"RMSE {k}": body.get(k, {}).get("RMSE m", float("nan")) for k in ("calf", "cow", "large")},
            "scans": vis["scans"], "sim s": t_sim, "wall s": time.perf_counter() - t0}


def report(rows: list[dict[str, Any]], args: argparse.Namespace, wall: float) -> dict[str, str]:
    """The Markdown, CSV and JSON texts of the grid."""
    df = pd.DataFrame(rows).sort_values(KEYS).reset_index(drop=True)
    means = df.groupby(KEYS[:3], as_index=False)[SHOWN].mean()
    head = (f"Command: `python bench/track_grid.py {' '.join(sys.argv[1:])}`; commit {source_commit()}; "
            f"{platform.machine()} {os.cpu_count()} CPU cores ({platform.processor() or platform.platform()}); "
            f"{len(df)} runs of {args.duration:g} s simulated each; wall time {df['wall s'].sum() / 60:.1f} min "
            f"(sum over runs: simulate + fuse + evaluate twice; this invocation {wall / 60:.1f} min).\n\n"
            "MOTA, IDF1, HOTA, RMSE, ID switches, false positives (FP) and misses (FN) on the cows with >= 10 LiDAR "
            "returns (`eval-tracks` default); `MOTA all` / `IDF1 all`: every cow within 15 m counted; `partly "
            "hidden` / `fully hidden`: share of cow-scans within 15 m with < 90 % / none of their unoccluded "
            "returns; `recall calf / cow / large`: share of visible cow-scans of that body class matched by a cow "
            "track within 1 m, `RMSE calf` its centre error.\n\n")

    def cellf(c: str, v: Any) -> str:
        if c in ("cows", "beams", "seed"):
            return str(int(v))
        if c == "strength":
            return f"{v:g}"
        if c in ("ID switches", "false positives", "misses"):
            return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"
        if c in ("partly hidden", "fully hidden"):
            return f"{100 * v:.0f} %"
        if c == "wall s":
            return f"{v:.0f}"
        return f"{v:.3f}"

    def fmt(d: pd.DataFrame, keys: list[str]) -> str:
        cols = keys + SHOWN
        return markdown.table(cols, [[cellf(c, r[c]) for c in cols] for _, r in d.iterrows()])

    md = (f"## Track metrics over the scenario grid\n\n{head}### Means over seeds {sorted(set(df['seed']))}\n\n"
          f"{fmt(means, KEYS[:3])}\n\n### Every run\n\n{fmt(df, KEYS)}\n")
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format="%.4f")
    meta = {"command": sys.argv, "commit": source_commit(), "cpus": os.cpu_count(), "wall_s": wall,
            "duration_s": args.duration, "runs": df.to_dict("records"), "means": means.to_dict("records")}
    return {"track_grid.md": md, "track_grid.csv": buf.getvalue(),
            "track_grid.json": json.dumps(meta, indent=1, default=float)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cows", type=_ints, default=[20, 40, 80, 150])
    ap.add_argument("--beams", type=_ints, default=[16, 32])
    ap.add_argument("--strengths", type=_floats, default=[0.0, 1.0, 2.0])
    ap.add_argument("--seeds", type=_ints, default=[0, 1])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds simulated per run")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: <out>.work)")
    args = ap.parse_args()
    work = args.work or args.out.with_name(args.out.name + ".work")
    work.mkdir(parents=True, exist_ok=True)
    grid = list(itertools.product(args.cows, args.beams, args.strengths, args.seeds))
    t0 = time.perf_counter()
    rows = []
    for cows, beams, strength, seed in progress(grid, desc="track grid", total=len(grid)):
        done = work / f"c{cows}_b{beams}_s{strength:g}_seed{seed}.json"
        if done.is_file():
            rows.append(json.loads(done.read_text()))
            continue
        row = run_one(cows, beams, strength, seed, args.duration, work)
        tmp = done.with_suffix(".tmp")
        tmp.write_text(json.dumps(row))
        os.replace(tmp, done)
        rows.append(row)
        print(f"cows {cows:3d} beams {beams} strength {strength:g} seed {seed}: MOTA {row['MOTA']:.3f} "
              f"IDF1 {row['IDF1']:.3f} RMSE {row['RMSE m']:.3f} IDsw {row['ID switches']} "
              f"FP {row['false positives']} FN {row['misses']} partly {row['partly hidden']:.2f} "
              f"fully {row['fully hidden']:.2f} ({row['wall s']:.0f} s)", flush=True)
    wall = time.perf_counter() - t0
    texts = report(rows, args, wall)
    write_texts(args.out, texts)
    print(texts["track_grid.md"])
    print(f"wrote {args.out}/track_grid.md (.csv, .json); {len(rows)} runs, {wall / 60:.1f} min", flush=True)


if __name__ == "__main__":
    main()
