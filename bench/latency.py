"""Zoo latency and throughput on the CPU (a benchmark, not a test).

1. Prediction latency per registered model: one scene of 5 agents (plus a controlled agent), observing 32 and
   predicting 20 steps; median (and p90) over 100 `predict` calls after 20 warm-up calls. Latency does not depend on
   the weights' values, so models are freshly initialised. Baseline, measured in the same run: a Trajnet++-style
   vanilla LSTM (embedding 64 + ReLU, LSTMCell 128, Linear to 5 Gaussian parameters, stepped over all 51 steps,
   re-implemented here after trajnetbaselines/lstm/lstm.py); the issue quotes 6.2 ms for the original on this CPU.
2. With --data (a table folder from `trajkit run`): RED training throughput (windows/s, one epoch) and the time to
   build every scene's windows for the three horizons.

Usage: PYTHONPATH=. python bench/latency.py [--data out/sdd] [--threads N] [--models all]
Targets (issue 3): RED <= 1 ms, CTRV <= 0.2 ms.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from torch import nn

from trajkit.models import registry
from trajkit.models.training import TrainConfig
from trajkit.table.batch import Batch
from trajkit.table.schema import read_tables
from trajkit.table.windows import HORIZONS, build_windows, spec_for_horizon, split_windows

TARGETS_MS = {"red": 1.0, "ctrv": 0.2}
QUOTED_TRAJNETPP_MS = 6.2


def scene_batch(n_agents: int = 5, obs_len: int = 32, pred_len: int = 20, seed: int = 0) -> Batch:
    """One window: n_agents walking curved paths and a robot driving straight through them (metres)."""
    rng = np.random.default_rng(seed)
    t = np.arange(obs_len + pred_len) / 15.0
    pos = np.zeros((1, n_agents, len(t), 2), np.float32)
    for a in range(n_agents):
        th = rng.uniform(-np.pi, np.pi) + rng.uniform(-0.3, 0.3) * t
        v = rng.uniform(0.8, 1.6)
        pos[0, a] = rng.uniform(-5, 5, 2) + np.cumsum(np.stack([np.cos(th), np.sin(th)], 1) * v / 15.0, axis=0)
    robot = np.stack([t - 3.0, np.zeros_like(t)], 1).astype(np.float32)[None]
    return Batch(pos=torch.from_numpy(pos), mask=torch.ones(1, n_agents, len(t), dtype=torch.bool),
                 types=torch.zeros(1, n_agents, dtype=torch.long), target=torch.ones(1, n_agents, dtype=torch.bool),
                 robot_pos=torch.from_numpy(robot), robot_mask=torch.ones(1, len(t), dtype=torch.bool),
                 obs_len=obs_len, pred_len=pred_len, scene=["bench"], dataset=["bench"])


class VanillaLSTM(nn.Module):
    """Trajnet++'s vanilla LSTM shape: per step, embed the velocity, one LSTMCell step, a Gaussian head."""

    def __init__(self, embed: int = 64, hidden: int = 128):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(2, embed), nn.ReLU())
        self.cell = nn.LSTMCell(embed, hidden)
        self.head = nn.Linear(hidden, 5)
        self.hidden = hidden

    @torch.inference_mode()
    def forward(self, obs: torch.Tensor, pred_len: int) -> torch.Tensor:
        n = obs.shape[0]
        h = torch.zeros(n, self.hidden)
        c = torch.zeros(n, self.hidden)
        out = []
        pos = obs[:, 0]
        for k in range(1, obs.shape[1] + pred_len):
            vel = obs[:, k] - obs[:, k - 1] if k < obs.shape[1] else out[-1][:, :2]
            h, c = self.cell(self.embed(vel), (h, c))
            normal = self.head(h)
            out.append(normal)
            pos = pos + normal[:, :2]
        return torch.stack(out[-pred_len:], 1)


def time_calls(fn, n: int = 100, warmup: int = 20) -> tuple[float, float]:
    """Median and p90 wall time of fn() in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return statistics.median(times), times[int(0.9 * len(times)) - 1]


def _row(label: str, target: float | None, ms: float, p90: float, base_ms: float) -> None:
    """One Markdown row: figures, the target verdict, the ratio to the baseline."""
    verdict = "" if target is None else (" (met)" if ms <= target else f" (missed by {ms - target:.3f} ms)")
    ratio = f"{base_ms / ms:.1f}x faster" if ms <= base_ms else f"{ms / base_ms:.1f}x slower"
    print(f"| {label} | {ms:.3f} | {p90:.3f} | {'' if target is None else f'{target:.1f}{verdict}'} | {ratio} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="table folder for training throughput and window build times")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    ap.add_argument("--models", default="all")
    ap.add_argument("--calls", type=int, default=100)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); 5 agents, observe 32, predict 20; "
          f"median over {args.calls} calls after 20 warm-up calls\n")
    batch = scene_batch()
    base = VanillaLSTM().eval()
    obs = batch.pos[0, :, :32]
    base_ms, base_p90 = time_calls(lambda: base(obs, 20), args.calls)
    names = registry.names() if args.models == "all" else args.models.split(",")
    print("| model | median ms | p90 ms | target ms | vs Trajnet++-style LSTM (measured here) |")
    print("|---|---:|---:|---:|---:|")
    for name in names:
        model = registry.get(name)()
        try:
            ms, p90 = time_calls(lambda m=model: m.predict(batch), args.calls)
        except Exception as e:  # a model that cannot predict untrained is reported, not hidden
            print(f"| {name} | failed: {type(e).__name__}: {e} | | | |")
            continue
        _row(registry.get(name).display_name, TARGETS_MS.get(name), ms, p90, base_ms)
        if hasattr(model, "optimise_inference"):
            model.optimise_inference()
            ms, p90 = time_calls(lambda m=model: m.predict(batch), args.calls)
            _row(f"{registry.get(name).display_name} (optimise_inference)", TARGETS_MS.get(name), ms, p90, base_ms)
    print(f"| Trajnet++-style vanilla LSTM (baseline) | {base_ms:.3f} | {base_p90:.3f} | | 1.0x |")
    print(f"\n(the issue quotes {QUOTED_TRAJNETPP_MS} ms for the original Trajnet++ vanilla LSTM on this CPU; "
          "not measured here)")

    if args.data:
        tables = read_tables(args.data)
        print(f"\nwindow building on {args.data}: every scene, horizons {sorted(HORIZONS)}")
        per_scene = []
        for table in tables:
            for scene in table.scenes:
                sub = type(table)(df=table.df[table.df["scene"] == scene], meta=table.meta)
                t0 = time.perf_counter()
                for h in HORIZONS:
                    try:
                        build_windows([sub], spec_for_horizon(h))
                    except Exception:  # a short scene may have no windows for the longest horizon
                        pass
                per_scene.append((time.perf_counter() - t0, scene, len(sub.df)))
        per_scene.sort()
        print(f"  {len(per_scene)} scenes: median {statistics.median(s[0] for s in per_scene) * 1e3:.1f} ms, "
              f"slowest {per_scene[-1][0] * 1e3:.1f} ms ({per_scene[-1][1]}, {per_scene[-1][2]} rows)")
        ws = build_windows(tables, spec_for_horizon(8))
        sp = split_windows(ws)
        red = registry.get("red")()
        n = min(len(sp.train), 4096)
        hist = red.fit(sp.train, sp.val, TrainConfig(epochs=1, max_train_windows=n, max_val_windows=64))
        h = hist[0]
        print(f"\nRED training throughput (12+8 steps, batch 64, {h['train_windows']} windows, "
              f"mean {ws.n_agents.mean():.1f} agents/window): {h['windows_per_s']:.0f} windows/s "
              f"({h['train_s']:.2f} s for the epoch)")


if __name__ == "__main__":
    main()
