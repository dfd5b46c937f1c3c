"""Latency of `trajkit plan`'s scoring on the CPU (a benchmark, not a test; issue 13).

What is timed: `trajkit.planning.scoring.score_paths` (the predictions for 64 candidate paths plus the keep-course
reference, then the cost table) for one window of 20 agents observed 32 steps and predicted 20
(`trajkit.sim.scenes.crowd_batch`, a robot crossing), three ways:

- baseline: RRNN-Vel with the window repeated once per path and one `predict` over the copies (`shared=False`, the
  path before issue 13's latency work);
- shared: RRNN-Vel with the observed steps the paths share run once (`predict_branches`, the default of
  `trajkit plan`; the same predictions to 1e-5, tests/test_plan_latency_paths.py);
- r4: the variant `rrnn_vel_r4` (4 m radius graph, shared steps): another model, zoo/rrnn_vel_r4.md;
- r4 e64: the variant `rrnn_vel_r4_e64` (the same graph with a 64-unit edge LSTM): another model,
  zoo/rrnn_vel_r4_e64.md;
- bf16: shared and r4 with `--precision bfloat16` (`set_precision`: the fused roll-out's LSTM and node-input products
  in bfloat16 with float32 sums, on AMX where the CPU has it); its effect on predictions of trained models is measured
  with `trajkit eval-response --precision` (docs/respond.md).

Each model is at its zoo size (the fused C++ roll-out where it is the default), freshly initialised: latency does
not depend on the weights' values. The configurations are timed interleaved (one call of each per round, after 2
warm-up calls each), so a load that changes during the run affects them alike; median and p90 over `--calls`
rounds, per torch thread count of `--threads`. The load average is printed: figures taken while other work runs on
the machine are slower than idle ones.

Target (issue 13): <= 100 ms on this CPU.

Usage: PYTHONPATH=. .venv/bin/python bench/plan_latency.py [--agents 20] [--paths 64] [--calls 7] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
from collections.abc import Callable

import torch
from latency import time_calls  # bench/latency.py: the one timer of the latency benches

from trajkit.models import registry
from trajkit.planning.lattice import lattice_paths
from trajkit.planning.paths import robot_state
from trajkit.planning.scoring import score_paths
from trajkit.sim.scenes import crowd_batch
from trajkit.table.batch import Batch

TARGET_MS = 100.0


def make_model(name: str = "rrnn_vel") -> torch.nn.Module:
    """An untrained zoo model `name` (a ResponseRNN) of the zoo's size, with the normalisation a trained one
    records."""
    torch.manual_seed(0)
    cfg = dict(registry.load_config(name)["model"])
    cfg.update(types=["pedestrian"], fallback_type="pedestrian")
    m = registry.get(name)(cfg)
    m.stats = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
    m.extra["motion_std"] = [0.1, 0.1]
    return m


def cfg_fused(name: str = "rrnn_vel") -> bool:
    """Whether the zoo config of `name` uses the fused C++ roll-out."""
    return bool(registry.load_config(name)["model"].get("fused", False))


def interleaved(fns: dict[str, Callable[[], object]], rounds: int, warmup: int = 2) -> dict[str, tuple[float, float]]:
    """Median and p90 (ms) of each fn, timed one call of each per round (`time_calls` of one call)."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            times[k].append(time_calls(fn, 1, warmup=0)[0])
    out = {}
    for k, ts in times.items():
        ts.sort()
        out[k] = (statistics.median(ts), ts[max(int(0.9 * len(ts)) - 1, 0)])
    return out


def load() -> str:
    """The 1, 5 and 15 minute load averages."""
    return " / ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    """Time baseline, shared, r4 and r4 e64 (float32 and bfloat16) on each thread count; print the figures, the
    ratio to the baseline and to the target."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--paths", type=int, default=64, help="turn rates x speeds: a square lattice (64 = 8 x 8)")
    ap.add_argument("--obs", type=int, default=32)
    ap.add_argument("--pred", type=int, default=20)
    ap.add_argument("--calls", type=int, default=7, help="timed rounds (one call of each configuration per round)")
    ap.add_argument("--threads", default="1", help="torch thread counts, separated by commas")
    args = ap.parse_args()
    side = int(round(args.paths ** 0.5))
    batch: Batch = crowd_batch(1, args.agents, args.obs, args.pred, seed=0)
    robot = robot_state(batch, 0)
    paths = lattice_paths(robot.position, robot.velocity, args.pred, 1.0 / float(batch.hz), side, side)
    goal = robot.position + 5.0
    vel, r4, e64 = make_model("rrnn_vel"), make_model("rrnn_vel_r4"), make_model("rrnn_vel_r4_e64")
    vel16, r416, e6416 = make_model("rrnn_vel"), make_model("rrnn_vel_r4"), make_model("rrnn_vel_r4_e64")
    for m in (vel16, r416, e6416):
        m.set_precision("bfloat16")
    fns = {"baseline (rrnn_vel, window repeated per path)": lambda: score_paths(vel, batch, paths, goal, shared=False),
           "shared (rrnn_vel, observed steps once)": lambda: score_paths(vel, batch, paths, goal),
           "r4 (rrnn_vel_r4, 4 m radius, shared)": lambda: score_paths(r4, batch, paths, goal),
           "shared, bfloat16": lambda: score_paths(vel16, batch, paths, goal),
           "r4, bfloat16": lambda: score_paths(r416, batch, paths, goal),
           "r4 e64 (rrnn_vel_r4_e64, 64-unit edge LSTM, shared)": lambda: score_paths(e64, batch, paths, goal),
           "r4 e64, bfloat16": lambda: score_paths(e6416, batch, paths, goal)}
    print(f"plan scoring: ResponseRNN at zoo size (fused = {cfg_fused()}), {args.agents} agents, {len(paths)} paths x "
          f"{args.pred} steps (+1 keep-course), obs {args.obs}; load before {load()}")
    before = torch.get_num_threads()
    print("| configuration | threads | median (ms) | p90 (ms) | baseline / this | this / target 100 ms |")
    print("|---|---:|---:|---:|---:|---:|")
    try:
        for threads in (int(t) for t in args.threads.split(",")):
            torch.set_num_threads(threads)
            res = interleaved(fns, args.calls)
            base = next(iter(res.values()))[0]
            for label, (med, p90) in res.items():
                print(f"| {label} | {threads} | {med:.1f} | {p90:.1f} | {base / med:.2f}x | {med / TARGET_MS:.2f} |")
    finally:
        torch.set_num_threads(before)
    print(f"load after {load()}")


if __name__ == "__main__":
    main()
