"""Latency of `trajkit plan`'s scoring on the CPU (a benchmark, not a test; issue 13).

What is timed: `trajkit.eval.plan.score_paths` (one batched RRNN-Vel `predict` over the window repeated for 64
candidate paths plus the keep-course reference, then the cost table) for one window of 20 agents observed 32 steps
and predicted 20 (`trajkit.sim.scenes.crowd_batch`, a robot crossing), on 1 and 2 torch threads; median and p90 over
`--calls` calls after 3 warm-up calls. The model is RRNN-Vel at its zoo size (zoo/rrnn_vel.toml, the fused C++
roll-out where it is the default), freshly initialised: latency does not depend on the weights' values.

Target (issue 13): <= 100 ms on this CPU; "the fused roll-out does 64 paths x 5 agents in about 120-145 ms today".

Usage: PYTHONPATH=. .venv/bin/python bench/plan_latency.py [--agents 20] [--paths 64] [--calls 15]
"""

from __future__ import annotations

import argparse
import os

import torch
from latency import time_calls  # bench/latency.py: the one median/p90 timer of the latency benches

from trajkit.eval.plan import candidate_paths, score_paths
from trajkit.eval.respond import _robot_state
from trajkit.models import registry
from trajkit.sim.scenes import crowd_batch

TARGET_MS = 100.0


def make_model() -> torch.nn.Module:
    """An untrained RRNN-Vel of the zoo's size, with the normalisation a trained one records."""
    torch.manual_seed(0)
    cfg = dict(registry.load_config("rrnn_vel")["model"])
    cfg.update(types=["pedestrian"], fallback_type="pedestrian")
    m = registry.get("rrnn_vel")(cfg)
    m.stats = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
    m.extra["motion_std"] = [0.1, 0.1]
    return m


def cfg_fused() -> bool:
    """Whether the zoo config uses the fused C++ roll-out."""
    return bool(registry.load_config("rrnn_vel")["model"].get("fused", False))


def main() -> None:
    """Time the scoring on 1 and 2 threads and print the figures and their ratio to the target."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--paths", type=int, default=64, help="turn rates x speeds: a square lattice (64 = 8 x 8)")
    ap.add_argument("--obs", type=int, default=32)
    ap.add_argument("--pred", type=int, default=20)
    ap.add_argument("--calls", type=int, default=15)
    args = ap.parse_args()
    side = int(round(args.paths ** 0.5))
    batch = crowd_batch(1, args.agents, args.obs, args.pred, seed=0)
    robot = _robot_state(batch, 0)
    paths = candidate_paths(robot.position, robot.velocity, args.pred, 1.0 / float(batch.hz), side, side)
    goal = robot.position + 5.0
    model = make_model()
    print(f"plan scoring: RRNN-Vel (zoo size, fused = {cfg_fused()}), {args.agents} agents, {len(paths)} paths x "
          f"{args.pred} steps (+1 keep-course), obs {args.obs}; "
          f"load {' / '.join(f'{v:.2f}' for v in os.getloadavg())}")
    before = torch.get_num_threads()
    print("| threads | median (ms) | p90 (ms) | median / target 100 ms |")
    print("|---:|---:|---:|---:|")
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            med, p90 = time_calls(lambda: score_paths(model, batch, paths, goal), args.calls, warmup=3)
            print(f"| {threads} | {med:.1f} | {p90:.1f} | {med / TARGET_MS:.2f} |")
    finally:
        torch.set_num_threads(before)


if __name__ == "__main__":
    main()
