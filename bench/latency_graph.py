"""Latency and training throughput of the graph models (ResponseRNN, Social-LSTM) on CPU.

One line per case, e.g. `ResponseRNN 5 agents 20 steps: 3.1 ms median`, with the ratio against the baseline it
names (the paper's GPU figures, or public implementations measured on this same 2-core CPU, quoted in issue 4).
Latency: median over `--calls` predict() calls on one window (observe 20, predict 20) after warm-up, untrained
full-size weights (latency does not depend on their values). Three ways to run the same model, before to after:
`torch, impl=loop` (one LSTM call per type pair per step), `torch, impl=grouped` (all type pairs in one call per
step, a Python loop over steps) and `fused` (the default: the whole roll-out in one C++ call,
trajkit/models/kernels/fused_rollout.cpp).

    PYTHONPATH=$PWD python bench/latency_graph.py [--threads 1] [--calls 100] [--quick]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import torch

from trajkit.models import registry
from trajkit.sim.scenes import crowd_batch
from trajkit.table.batch import Batch, repeat_batch

OBS, PRED = 20, 20
TYPES = ["pedestrian", "biker", "car"]  # + the robot: 4 types, 16 ordered type pairs
MIXED = ("pedestrian", "biker", "car", "pedestrian", "pedestrian")


VARIANTS = (("torch, impl=loop", {"impl": "loop", "fused": False}), ("torch, impl=grouped", {"fused": False}),
            ("fused", {}))
"""The ways of running ResponseRNN compared, before to after."""

CPU_TIMES: list[float] = []


def median_ms(fn: Callable[[], object], calls: int, warmup: int = 5) -> float:
    """Median wall time of fn() in milliseconds; the median CPU time of the calling thread goes to CPU_TIMES (with
    one torch thread it is the time the call would take on an idle core: the machine is shared)."""
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(calls):
        c = time.thread_time()
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.thread_time() - c)
    CPU_TIMES.append(statistics.median(cs) * 1e3)
    return statistics.median(ts) * 1e3


def line(label: str, ms: float, baseline: tuple[str, float] | None = None) -> str:
    """One result line, with the speed-up against a named baseline, and the thread's CPU time."""
    s = f"{label}: {ms:.2f} ms median"
    if baseline:
        s += f"  ({baseline[1] / ms:.1f}x faster than {baseline[0]} {baseline[1]:g} ms)"
    if CPU_TIMES and torch.get_num_threads() == 1:
        s += f"  [thread CPU time {CPU_TIMES[-1]:.2f} ms]"
    return s


def model(name: str, **config: object):
    """An untrained full-size model of the zoo with `config` overrides."""
    torch.manual_seed(0)
    cfg = {"types": TYPES} if name.startswith("rrnn") else {}
    return registry.get(name)({**cfg, **config})


def radial_paths(batch: Batch, k: int) -> torch.Tensor:
    """k planned robot futures [k, PRED, 2] from the robot's last observed position: headings spread over the
    circle at 1 m/s (15 Hz)."""
    start = batch.robot_pos[0, batch.obs_len - 1]
    ang = torch.arange(k, dtype=torch.float32) * (2 * math.pi / k)
    steps = torch.arange(1, batch.pred_len + 1, dtype=torch.float32)[None, :, None] / 15.0
    return start + steps * torch.stack([ang.cos(), ang.sin()], dim=-1)[:, None, :]


def gemm_rate() -> float:
    """Measured float32 matmul throughput at the current torch thread count, MAC/s (best of 20 products
    [2048, 196] x [196, 512], the shape of an edge-LSTM step): the unit of the arithmetic floors printed below."""
    a, w = torch.randn(2048, 196), torch.randn(196, 512)
    for _ in range(3):
        a @ w
    best = min(_timed(lambda: a @ w) for _ in range(20))
    return 2048 * 196 * 512 / best


def _timed(fn: Callable[[], object]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def rrnn_macs(n: int, steps: int, embed: int = 64, he: int = 128, hn: int = 64) -> float:
    """Multiply-accumulates of the ResponseRNN matmuls for n agents (all present, full graph) over `steps` steps:
    n(n-1) + n spatial edges and n temporal edges, each an LSTM step [embed + he] x 4he; per node the [2he] x embed
    embedding, the [2 embed + hn] x 4hn LSTM step and the attention's he x he map."""
    edges = n * (n - 1) + 2 * n
    node = 2 * he * embed + (2 * embed + hn) * 4 * hn + he * he + n * 2 * he
    return steps * (edges * (embed + he) * 4 * he + n * node)


def slstm_macs(n: int, steps: int, hidden: int = 128, embed: int = 64, social: int = 64, cells: int = 16) -> float:
    """Multiply-accumulates of the Social-LSTM matmuls: per agent and step the per-cell projection of its hidden
    state [hidden] x [cells x social] and the LSTM step [embed + social + hidden] x 4 hidden. The pooling itself
    (a sum of the neighbours' projected vectors) is left out: the torch path runs it as a dense one-hot product
    (n x cells x social per agent), the fused kernel as a sparse sum (at most n x social)."""
    return steps * n * (hidden * cells * social + (embed + social + hidden) * 4 * hidden)


def floor_note(macs: float, rate: float) -> str:
    """' (arithmetic floor X ms)': the time the matmuls alone take at the measured GEMM rate."""
    return f"  (matmul floor {macs / rate * 1e3:.2f} ms at {rate / 1e9:.0f} GMAC/s)"


def latency(args: argparse.Namespace) -> None:
    """Latency cases."""
    calls = args.calls
    rate = gemm_rate()
    steps = OBS + PRED - 1
    print(f"float32 matmul, {torch.get_num_threads()} thread(s): {rate / 1e9:.0f} GMAC/s; floors below = matmul work / "
          "that rate", flush=True)
    paper, srnn5, srnn50 = ("the paper (GPU)", 250.0), ("public SRNN", 41.0), ("public SRNN", 1170.0)
    for label, cfg in VARIANTS:
        m = model("rrnn_vel", **cfg)
        for comp, types in (("pedestrians", ("pedestrian",)), ("mixed types", MIXED)):
            b = crowd_batch(1, 5, OBS, PRED, types=types, seed=1)
            ms = median_ms(lambda m=m, b=b: m.predict(b), calls)
            print(line(f"ResponseRNN 5 agents 20 steps ({comp}, {label})", ms, paper)
                  + floor_note(rrnn_macs(5, steps), rate), flush=True)
            if label == "fused" and comp == "pedestrians":
                print(f"    = {srnn5[1] / ms:.1f}x faster than {srnn5[0]} {srnn5[1]:g} ms", flush=True)
    # planning: one window, K candidate robot paths evaluated in one batched call (the mission's use)
    m = model("rrnn_vel")
    b = crowd_batch(1, 5, OBS, PRED, types=("pedestrian",), seed=1)
    for k in (16, 64):
        bk = repeat_batch(b, k)
        paths = radial_paths(b, k)
        ms = median_ms(lambda m=m, bk=bk, paths=paths: m.predict(bk, robot_future=paths), max(calls // 5, 5), 2)
        print(line(f"ResponseRNN 5 agents 20 steps, {k} candidate robot paths in one call", ms) +
              f"  = {ms / k:.2f} ms per path", flush=True)
    b50 = crowd_batch(1, 50, OBS, PRED, types=MIXED, extent=20.0, seed=2)
    n50 = max(calls // 5, 5)
    for label, cfg in VARIANTS:
        m = model("rrnn_vel", **cfg)
        ms = median_ms(lambda m=m: m.predict(b50), n50, warmup=2)
        print(line(f"ResponseRNN 50 agents 20 steps (full graph, mixed types, {label})", ms, srnn50)
              + floor_note(rrnn_macs(50, steps), rate), flush=True)
    for r in (4.0, 2.0):
        mr = model("rrnn_vel", radius=r)
        ms = median_ms(lambda mr=mr: mr.predict(b50), n50, warmup=2)
        print(line(f"ResponseRNN 50 agents 20 steps (radius {r:g} m, mixed types)", ms, srnn50), flush=True)
    if "slstm_disp" in registry.names():  # the fused roll-out's form (displacement output, position input)
        for label, fused in (("torch", False), ("fused", True)):
            s = registry.get("slstm_disp")({"fused": fused})
            for n, base in ((5, ("public Trajnet++ S-LSTM", 22.6)), (50, ("public Trajnet++ S-LSTM", 75.0))):
                b = crowd_batch(1, n, OBS, PRED, types=("pedestrian",), extent=20.0 if n > 5 else 10.0, seed=3)
                ms = median_ms(lambda s=s, b=b: s.predict(b), calls if n == 5 else n50)
                print(line(f"SLSTM {n} agents 20 steps ({label})", ms, base) + floor_note(slstm_macs(n, steps), rate),
                      flush=True)
                if n == 5 and fused:
                    print(f"    = {300.0 / ms:.1f}x faster than the paper's S-LSTM 300 ms", flush=True)


def throughput(args: argparse.Namespace) -> None:
    """Training throughput: windows/s of loss + backward + Adam step on batches of 64 windows."""
    names = ["rrnn_vel"] + (["slstm"] if "slstm" in registry.names() else [])
    for name in names:
        for obs, pred in ((12, 8), (20, 20)):
            m = model(name)
            opt = torch.optim.Adam(m.net.parameters(), lr=3e-3)
            batches = [crowd_batch(64, 8, obs, pred, types=MIXED if name != "slstm" else ("pedestrian",),
                                   gaps=True, seed=s) for s in range(3)]

            def train_step(m=m, opt=opt, batches=batches) -> None:
                for b in batches:
                    loss = m.loss(b)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(m.net.parameters(), 10.0)
                    opt.step()

            ms = median_ms(train_step, 3 if args.quick else 5, warmup=1)
            wps = 64 * len(batches) / (ms / 1e3)
            print(f"{name} training, 64 windows x 8 agents, obs {obs} + pred {pred}: {wps:.0f} windows/s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (reported)")
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="fewer calls")
    ap.add_argument("--only", choices=["latency", "throughput"], default=None)
    args = ap.parse_args()
    if args.quick:
        args.calls = min(args.calls, 20)
    torch.set_num_threads(args.threads)
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), CPU, load average {load:.2f} "
          f"on {os.cpu_count()} cores", flush=True)
    from trajkit.models.kernels import fused

    print("fused kernels:", "built" if fused.ops() is not None else "unavailable: the 'fused' rows run the torch path",
          flush=True)
    if args.only in (None, "latency"):
        latency(args)
    if args.only in (None, "throughput"):
        throughput(args)


if __name__ == "__main__":
    main()
