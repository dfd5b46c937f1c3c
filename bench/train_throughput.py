"""RRNN-Vel training throughput on every core (issue 12), a benchmark and not a timed test.

In one run, on the same table and the same training settings, three ways to train the full-size RRNN-Vel (its zoo
config): one process on one torch thread (baseline: today's path, `workers = 1`, about 60 windows/s on this 2-core
machine, zoo/rrnn_vel.md), data-parallel processes with one thread each (`TrainConfig.workers`,
trajkit/models/distributed.py) and one process on intra-op threads (`torch.set_num_threads`), the alternative the
issue asks to measure. Target: workers = 2 at least 1.8x the baseline here.

Throughput is the training windows of all epochs over their training seconds (the loop's `train_s`: no validation,
no start-up); the fit's wall time, start-up and validation included, is printed beside it. The loss curves of the
one-process and the data-parallel runs are printed side by side: they agree up to float summation order.

The default table is generated (trajkit.sim.scenes.avoidance_tracks: robot passes through groups of 8 pedestrians,
so every window holds 8 agents and the robot); `--data` takes a table folder from `trajkit run` instead (e.g.
`trajkit run citr --root /work/shared/data/citr --out out/citr`). The figures mean something only on an idle
machine: the load average is printed before and after.

Usage: PYTHONPATH=. python bench/train_throughput.py [--data out/citr] [--windows 768] [--epochs 2] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import torch

from trajkit.models import registry
from trajkit.models.training import TrainConfig
from trajkit.sim.scenes import avoidance_tracks
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, build_windows, load_windows, split_windows

TARGET_RATIO = 1.8


def windows(args: argparse.Namespace) -> Any:
    """The train/val splits of the bench's table: `--data`, or a generated crowd (seeded)."""
    spec = WindowSpec(args.obs, args.pred)
    if args.data:
        return split_windows(load_windows(args.data, spec))
    table = build_table(avoidance_tracks(args.passes, n_agents=8, seed=0), StageSettings(), {"source": "bench"})
    return split_windows(build_windows([table], spec))


def fit(splits: Any, args: argparse.Namespace, workers: int, threads: int, epochs: int | None = None,
        n_windows: int | None = None) -> dict[str, Any]:
    """Train a fresh RRNN-Vel with `workers` processes on `threads` torch threads (in this process); its history,
    windows/s over the training seconds and the fit's wall time."""
    sections = registry.load_config("rrnn_vel")
    model = registry.get("rrnn_vel")(sections["model"])
    cfg = TrainConfig(epochs=epochs or args.epochs, batch_size=args.batch_size, patience=10**6, seed=args.seed,
                      max_train_windows=n_windows or args.windows, max_val_windows=args.val_windows, workers=workers)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        t0 = time.perf_counter()
        history = model.fit(splits.train, splits.val, cfg)
        wall = time.perf_counter() - t0
    finally:
        torch.set_num_threads(before)
    seen = sum(h["train_windows"] for h in history)
    return {"history": history, "windows_per_s": seen / sum(h["train_s"] for h in history), "wall_s": wall}


def load() -> str:
    """The 1, 5 and 15 minute load averages (what else ran while the bench did)."""
    return " / ".join(f"{v:.2f}" for v in os.getloadavg())


def rel(a: float, b: float) -> float:
    """|a - b| relative to |a|."""
    return abs(a - b) / max(abs(a), 1e-12)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="Table folder from `trajkit run` (default: a generated crowd).")
    parser.add_argument("--passes", type=int, default=60, help="Robot passes of the generated table.")
    parser.add_argument("--obs", type=int, default=12)
    parser.add_argument("--pred", type=int, default=8)
    parser.add_argument("--windows", type=int, default=768, help="Training windows per epoch (a seeded draw).")
    parser.add_argument("--val-windows", type=int, default=128)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)),
                        help="Processes of the data-parallel run (default: this machine's cores).")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)),
                        help="Intra-op threads of the threaded run (default: this machine's cores).")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    print(f"load average before (1/5/15 min): {load()}; {os.cpu_count()} CPUs, torch {torch.__version__}")
    splits = windows(args)
    print(f"table: {args.data or 'generated crowd'}; {len(splits.train)} train / {len(splits.val)} val windows at "
          f"{args.obs}+{args.pred} steps; {args.epochs} epochs of {min(args.windows, len(splits.train))} windows, "
          f"batch {args.batch_size}")
    fit(splits, args, 1, 1, epochs=1, n_windows=16)  # warm-up: this process loads the fused kernels, untimed
    one = fit(splits, args, 1, 1)
    par = fit(splits, args, args.workers, 1)
    thr = fit(splits, args, 1, args.threads)

    for label, r in (("1 process, 1 thread", one), (f"{args.workers} workers, 1 thread each", par),
                     (f"1 process, {args.threads} intra-op threads", thr)):
        per_epoch = ", ".join(f"{h['windows_per_s']:.1f}" for h in r["history"])
        print(f"  {label}: {r['windows_per_s']:.1f} windows/s (epochs: {per_epoch}); fit {r['wall_s']:.1f} s "
              "with start-up and validation")
    ratio = par["windows_per_s"] / one["windows_per_s"]
    print(f"RRNN-Vel training: {par['windows_per_s']:.1f} windows/s vs {one['windows_per_s']:.1f} windows/s single "
          f"process: ratio {ratio:.2f}")
    ratio_thr = thr["windows_per_s"] / one["windows_per_s"]
    print(f"RRNN-Vel training, {args.threads} intra-op threads: {thr['windows_per_s']:.1f} windows/s vs "
          f"{one['windows_per_s']:.1f} windows/s single process: ratio {ratio_thr:.2f}")
    print(f"target: ratio >= {TARGET_RATIO} ({'met' if ratio >= TARGET_RATIO else 'not met'} in this run)")

    print(f"\nloss curves (1 process vs {args.workers} workers vs {args.threads} threads; relative differences):")
    print(f"{'epoch':>5} {'train 1 proc':>14} {'train workers':>14} {'rel':>8} {'train threads':>14} "
          f"{'val 1 proc':>14} {'val workers':>14} {'rel':>8} {'val threads':>14}")
    for a, b, c in zip(one["history"], par["history"], thr["history"], strict=True):
        print(f"{a['epoch']:>5} {a['train_loss']:>14.8f} {b['train_loss']:>14.8f} "
              f"{rel(a['train_loss'], b['train_loss']):>8.1e} {c['train_loss']:>14.8f} {a['val_loss']:>14.8f} "
              f"{b['val_loss']:>14.8f} {rel(a['val_loss'], b['val_loss']):>8.1e} {c['val_loss']:>14.8f}")
    print(f"\nload average after (1/5/15 min): {load()}")


if __name__ == "__main__":  # the workers are spawned: they import this file without running it
    main()
