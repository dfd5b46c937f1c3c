"""The CUDA path, checked in one short run (issue 12): train RRNN-Vel and SLSTM on CUDA and on the CPU through the
normal training path, time them, and hold the CUDA results to the CPU's.

`--device cuda` had never run: this is the prepared script a person runs once on a GPU machine (no internet needed,
no data needed) to say whether it works and how fast it is. bench/gpu_check.sh is the wrapper to run (it picks the
repo's venv and puts the repo on the path); this module does the work:

1. prints the device (torch.cuda.get_device_name), torch, CUDA and cuDNN versions, and whether the fused C++
   kernels (the CPU comparison's fast path) are available;
2. builds a small deterministic table (tests/helpers_tables.synthetic_table: curved walkers of three types and a
   robot), cuts windows of 12 observed + 8 predicted steps and splits them; plus a generated crowd
   (trajkit.sim.scenes.crowd_batch: agents entering and leaving, a type never seen in training);
3. per model, trains a fixed budget (default 2 epochs of 512 windows) with TrainConfig(device=...) from the zoo
   config, on the CPU and on the device, and reports windows/s per epoch and prediction latency;
4. checks: the device-trained model's predictions (`predict`, with and without a planned robot path, on the crowd)
   and samples equal, within --atol/--rtol, those of the same model moved to the CPU (torch path, and fused kernels
   when built); a save/load round trip on the device predicts the same; `evaluate_model` gives the same metrics on
   both; the CPU-trained and device-trained runs from the same seed reach similar losses (loose tolerance);
5. writes the figures (gpu_check.json) and the summary (gpu_check.txt) to --out, else $OUT, else out/gpu_check/.

Exit status: 0 all checks passed; 1 a check failed (each failure is printed with its figures); 3 no CUDA device
("no CUDA device: gpu_check is ready but was not run"); 4 the time budget (--budget-s) ran out before every stage.
`--device cpu` is the dry run: the same logic with the CPU standing in for the device (use small sizes, e.g.
`--windows 64 --val-windows 32 --epochs 1`), to test the script where there is no GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NO_CUDA = "no CUDA device: gpu_check is ready but was not run"
EXIT_FAILED, EXIT_NO_CUDA, EXIT_BUDGET = 1, 3, 4
MODELS = ("rrnn_vel", "slstm", "slstm_disp")  # slstm_disp: the form the fused CPU roll-out implements
OBS, PRED = 12, 8  # the paper's shortest horizon (15 Hz: 0.8 s observed, 0.53 s predicted)


def _path() -> None:
    """Make the repo's trajkit importable (first on the path) when run as `python bench/gpu_check.py`."""
    sys.path[:] = [str(ROOT), *(p for p in sys.path if p != str(ROOT))]


class Run:
    """The figures and check results of one run, printed as they come and written at the end."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.t0 = time.perf_counter()
        self.figures: dict[str, Any] = {"args": vars(args)}
        self.checks: list[dict[str, Any]] = []
        self.lines: list[str] = []
        self.over_budget = False

    def say(self, line: str = "") -> None:
        """Print a line of the summary (and keep it for gpu_check.txt)."""
        print(line, flush=True)
        self.lines.append(line)

    def check(self, name: str, ok: bool, detail: str, **figures: Any) -> bool:
        """Record one check; a failure is printed loudly so it is not lost in the figures."""
        self.checks.append({"check": name, "ok": bool(ok), "detail": detail, **figures})
        self.say(f"  [{'ok' if ok else 'FAIL'}] {name}: {detail}")
        return ok

    def guarded(self, name: str, fn: Any, *a: Any, **kw: Any) -> Any:
        """fn(*a, **kw), an exception recorded as a failed check `name` (so one broken path does not hide the rest);
        returns None on failure."""
        try:
            return fn(*a, **kw)
        except Exception as e:  # the point of the run is to see every failure on the device at once
            tb = traceback.format_exc().strip().splitlines()
            where = next((ln.strip() for ln in reversed(tb) if ln.strip().startswith('File "')), "")
            self.check(name, False, f"raised {type(e).__name__}: {e} ({where})", traceback=tb[-12:])
            return None

    def elapsed(self) -> float:
        """Seconds since the run started."""
        return time.perf_counter() - self.t0

    def within_budget(self, stage: str) -> bool:
        """Whether there is time left for `stage`; once the budget is spent every later stage is skipped."""
        if self.elapsed() > self.args.budget_s:
            if not self.over_budget:
                self.check("time budget", False, f"{self.args.budget_s:g} s (--budget-s) spent before {stage}: "
                           "later stages skipped")
            self.over_budget = True
        return not self.over_budget

    def write(self, out: Path) -> None:
        """Write gpu_check.json (figures and checks) and gpu_check.txt (the printed summary) to `out`."""
        out.mkdir(parents=True, exist_ok=True)
        self.figures["elapsed_s"] = round(self.elapsed(), 2)
        blob = {"figures": self.figures, "checks": self.checks,
                "passed": all(c["ok"] for c in self.checks) and not self.over_budget}
        (out / "gpu_check.json").write_text(json.dumps(blob, indent=2, default=str) + "\n")
        (out / "gpu_check.txt").write_text("\n".join(self.lines) + "\n")


# --- environment and data --------------------------------------------------------------------------------------


def environment(run: Run, device: str) -> dict[str, Any]:
    """Versions, the device, float32 matmul precision and the fused kernels' state (building them, timed)."""
    import torch

    from trajkit.models.kernels import fused

    env: dict[str, Any] = {"python": platform.python_version(), "torch": torch.__version__,
                           "cuda_build": torch.version.cuda, "cuda_available": torch.cuda.is_available(),
                           "cpu_threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine(),
                           "float32_matmul_precision": torch.get_float32_matmul_precision()}
    if device == "cuda":
        props = torch.cuda.get_device_properties(0)
        env.update(device_name=torch.cuda.get_device_name(0), capability=f"{props.major}.{props.minor}",
                   device_memory_gib=round(props.total_memory / 2**30, 1), cudnn=torch.backends.cudnn.version(),
                   device_count=torch.cuda.device_count())
        with warnings.catch_warnings():  # newer torch warns that the TF32 flags have a new API; the value still holds
            warnings.simplefilter("ignore")
            env["cuda_matmul_allow_tf32"] = bool(torch.backends.cuda.matmul.allow_tf32)
    t = time.perf_counter()
    env["fused_kernels"] = fused.ops() is not None  # builds them on first use (about a minute on a fresh machine)
    env["fused_build_s"] = round(time.perf_counter() - t, 1)
    if not env["fused_kernels"]:
        env["fused_error"] = (fused.build_error() or "disabled (TRAJKIT_FUSED=0)").splitlines()[0][:300]
    run.figures["environment"] = env
    name = env.get("device_name", "CPU (dry run: the CPU stands in for the device)")
    run.say(f"device: {name}; torch {env['torch']}, CUDA {env['cuda_build']}, cuDNN {env.get('cudnn')}, "
            f"python {env['python']}, {env['cpu_threads']} CPU threads")
    run.say(f"float32 matmul precision {env['float32_matmul_precision']}; fused C++ kernels (CPU side): "
            f"{'built' if env['fused_kernels'] else 'unavailable: ' + env.get('fused_error', '')} "
            f"({env['fused_build_s']} s)")
    return env


def data(run: Run) -> tuple[Any, Any, Any, Any, Any]:
    """(train, val, eval windows, eval batch, crowd batch): a deterministic synthetic table with a robot, cut and
    split as `trajkit train` does, and a generated crowd with entering/leaving agents and an unseen type (car)."""
    import importlib.util

    import numpy as np

    from trajkit.sim.scenes import crowd_batch
    from trajkit.table.windows import WindowSpec, build_windows, split_windows

    # tests/ is a namespace package: an installed package named `tests` would win an import, so load it by path
    spec = importlib.util.spec_from_file_location("gpu_check_helpers_tables", ROOT / "tests" / "helpers_tables.py")
    helpers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(helpers)
    a = run.args
    table = helpers.synthetic_table(n_scenes=a.scenes, n_agents=a.agents, duration_s=a.duration_s, robot=True, seed=0)
    ws = build_windows([table], WindowSpec(OBS, PRED, stride=1), data_hash="gpu_check")
    sp = split_windows(ws)
    evw = (sp.test if len(sp.test) else sp.val).limit(a.eval_windows, seed=0)
    eval_batch = evw.batch(np.arange(len(evw)))
    crowd = crowd_batch(4, a.crowd_agents, OBS, PRED, types=("pedestrian", "biker", "skater", "car"), gaps=True,
                        seed=1)
    run.figures["data"] = {"windows": len(ws), "train": len(sp.train), "val": len(sp.val), "test": len(sp.test),
                           "eval_windows": len(evw), "mean_agents": round(float(ws.n_agents.mean()), 2),
                           "crowd": [crowd.size, a.crowd_agents], "obs_len": OBS, "pred_len": PRED}
    run.say(f"data: synthetic table, {a.scenes} scenes x {a.agents} agents + robot, {a.duration_s:g} s at 15 Hz -> "
            f"{len(ws)} windows ({OBS}+{PRED}), {len(sp.train)} train / {len(sp.val)} val / {len(sp.test)} test, "
            f"{ws.n_agents.mean():.1f} agents per window; training on {min(a.windows, len(sp.train))}, "
            f"{a.epochs} epoch(s)")
    return sp.train, sp.val, evw, eval_batch, crowd


# --- training and timing ---------------------------------------------------------------------------------------


def sync(device: str) -> None:
    """Wait for the device's queued work (timings of CUDA calls are otherwise the launch time)."""
    import torch

    if device == "cuda":
        torch.cuda.synchronize()


def train(run: Run, name: str, device: str, train_ws: Any, val_ws: Any) -> tuple[Any, dict[str, Any]]:
    """Fit model `name` from its zoo config on `device` through TorchTrajectoryModel.fit (trajkit.models.training),
    with a fixed number of epochs (no early stop); return the model and its figures."""
    import torch

    from trajkit.models import registry
    from trajkit.models.training import train_config_for

    a = run.args
    sections = registry.load_config(name)
    cfg = train_config_for(name, sections, seed=a.seed, device=device, epochs=a.epochs, patience=a.epochs + 1,
                           max_train_windows=a.windows, max_val_windows=a.val_windows)
    model = registry.get(name)(sections["model"])
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    hist = model.fit(train_ws, val_ws, cfg)
    sync(device)
    fit_s = time.perf_counter() - t0
    fig = {"fit_s": round(fit_s, 2), "epochs": len(hist), "batch_size": cfg.batch_size,
           "train_windows": hist[0]["train_windows"] if hist else 0,
           "windows_per_s": [h["windows_per_s"] for h in hist],
           "train_loss": [h["train_loss"] for h in hist], "val_loss": [h["val_loss"] for h in hist]}
    if device == "cuda":
        fig["peak_memory_mib"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return model, fig


def predict_ms(model: Any, batch: Any, device: str, calls: int = 5) -> float:
    """Median wall time (ms) of `predict` on `batch` (one warm-up call; the device synchronised)."""
    model.predict(batch)
    sync(device)
    times = []
    for _ in range(calls):
        t = time.perf_counter()
        model.predict(batch)
        sync(device)
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


# --- comparisons -----------------------------------------------------------------------------------------------


def compare(a: Any, b: Any, atol: float, rtol: float) -> tuple[bool, float, str]:
    """(a equals b within |a - b| <= atol + rtol |b| everywhere and both finite, the largest |a - b|, a note)."""
    import torch

    a, b = a.detach().cpu().double(), b.detach().cpu().double()
    if a.shape != b.shape:
        return False, float("inf"), f"shapes differ: {tuple(a.shape)} vs {tuple(b.shape)}"
    if not (torch.isfinite(a).all() and torch.isfinite(b).all()):
        return False, float("nan"), f"non-finite values ({int((~torch.isfinite(a)).sum())} vs " \
                                    f"{int((~torch.isfinite(b)).sum())})"
    diff = (a - b).abs()
    worst = float(diff.max()) if diff.numel() else 0.0
    ok = bool((diff <= atol + rtol * b.abs()).all())
    return ok, worst, f"max |diff| {worst:.2e} over {diff.numel()} values"


def outputs(model: Any, batch: Any, crowd: Any, k: int) -> dict[str, Any]:
    """What the comparisons read from a model: predictions (plain, with a planned robot path, on the crowd) and
    seeded samples, all moved to the CPU; also the device the plain prediction came back on."""
    import torch

    pred = model.predict(batch).params
    plan = batch.robot_pos[:, OBS - 1 : OBS] + torch.linspace(0.1, 1.5, PRED)[None, :, None] * torch.tensor([1.0, -0.5])
    return {"device": str(pred.device), "predict": pred.cpu(),
            "predict_plan": model.predict(batch, robot_future=plan).params.cpu(),  # a CPU plan for a device model
            "predict_crowd": model.predict(crowd).params.cpu(),
            "sample": model.sample(batch, k, seed=3).cpu(),
            "sample_crowd": model.sample(crowd, k, seed=4).cpu()}


def hold_equal(run: Run, label: str, got: dict[str, Any], ref: dict[str, Any], atol: float, rtol: float) -> None:
    """One check per output: the device's `got` against the reference `ref`."""
    for key in ("predict", "predict_plan", "predict_crowd", "sample", "sample_crowd"):
        ok, worst, note = compare(got[key], ref[key], atol, rtol)
        run.check(f"{label}: {key}", ok, note, max_abs_diff=worst)


def evaluation(model: Any, windows: Any, k: int) -> dict[str, float]:
    """trajkit.eval.evaluation.evaluate_model's mean metrics over `windows` (the path `trajkit evaluate` runs)."""
    from trajkit.eval.evaluation import METRICS, evaluate_model

    rec = evaluate_model(model, windows, k=k, batch_size=64, seed=0)
    return {m: float(rec[m].mean()) for m in METRICS if m in rec}


def check_model(run: Run, name: str, device: str, data_: tuple[Any, ...]) -> dict[str, Any]:
    """Train `name` on the CPU and on `device`, then every check of the module docstring; returns its figures."""
    a = run.args
    train_ws, val_ws, evw, batch, crowd = data_
    fig: dict[str, Any] = {}
    run.say(f"\n{name}:")
    models = {}
    for key, dev in (("cpu", "cpu"), ("device", device)):  # in the dry run the CPU is both
        if not run.within_budget(f"{name} training on {dev}"):
            return fig
        got = run.guarded(f"{name}: training on {dev}", train, run, name, dev, train_ws, val_ws)
        if got is None:
            continue
        models[key], fig[f"train_{key}"] = got
        f = fig[f"train_{key}"]
        mem = f", peak {f['peak_memory_mib']} MiB" if "peak_memory_mib" in f else ""
        where = "cpu" if key == "cpu" else f"{device} (device)"
        run.say(f"  train on {where:13s}: {f['train_windows']} windows x {f['epochs']} epochs in {f['fit_s']} s; "
                f"windows/s per epoch {f['windows_per_s']}; loss train {f['train_loss'][-1]:.4f} "
                f"val {f['val_loss'][-1]:.4f}{mem}")
    if "cpu" in models and "device" in models:
        lc, ld = fig["train_cpu"], fig["train_device"]
        diffs = [abs(x - y) for x, y in zip(lc["train_loss"] + lc["val_loss"], ld["train_loss"] + ld["val_loss"],
                                            strict=True)]
        worst = max(diffs)
        scale = max(abs(v) for v in lc["train_loss"] + lc["val_loss"])
        run.check(f"{name}: same-seed losses, CPU vs {device}", worst <= a.loss_atol + a.loss_rtol * scale,
                  f"largest per-epoch loss difference {worst:.2e} (tolerance {a.loss_atol:g} + {a.loss_rtol:g} x "
                  f"{scale:.3f})", max_loss_diff=worst)
    m = models.get("device")
    if m is None or not run.within_budget(f"{name} checks"):
        return fig
    fig["predict_ms_device"] = run.guarded(f"{name}: predict latency on {device}", predict_ms, m, batch, device)
    got = run.guarded(f"{name}: predict and sample on {device}", outputs, m, batch, crowd, a.k)
    if got is None:
        return fig
    run.check(f"{name}: predictions stay on the model's device", got["device"].startswith(device),
              f"predict returned params on {got['device']}")
    again = run.guarded(f"{name}: predict again on {device}", lambda: m.predict(batch).params.cpu())
    if again is not None:
        ok, worst, note = compare(again, got["predict"], 0.0, 0.0)
        run.check(f"{name}: repeated predict on {device} identical", ok, note, max_abs_diff=worst)
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp:
        saved = run.guarded(f"{name}: save from {device}", m.save, tmp)
        loaded = None if saved is None else run.guarded(f"{name}: load onto {device}",
                                                        lambda: type(m).load(tmp).to(device))
    if loaded is not None:
        back = run.guarded(f"{name}: predict after save/load", lambda: loaded.predict(batch).params.cpu())
        if back is not None:
            ok, worst, note = compare(back, got["predict"], a.atol, a.rtol)
            run.check(f"{name}: save on {device}, load, predict on {device}", ok, note, max_abs_diff=worst)
        ev_dev = run.guarded(f"{name}: evaluate_model on {device}", evaluation, loaded, evw, a.k)
    else:
        ev_dev = None
    moved = run.guarded(f"{name}: move the {device}-trained model to the CPU", m.to, "cpu")
    if moved is None:
        return fig
    paths = [("torch path", False)] + ([("fused kernels", True)] if run.figures["environment"]["fused_kernels"]
                                       and m.net.fused else [])
    own_fused = m.net.fused
    for label, use_fused in paths:
        m.net.fused = use_fused and own_fused
        ref = run.guarded(f"{name}: predict and sample on the CPU ({label})", outputs, m, batch, crowd, a.k)
        if ref is not None:
            hold_equal(run, f"{name}: {device} vs CPU {label}", got, ref, a.atol, a.rtol)
    m.net.fused = own_fused
    fig["predict_ms_cpu"] = run.guarded(f"{name}: predict latency on the CPU", predict_ms, m, batch, "cpu")
    if ev_dev is not None:
        ev_cpu = run.guarded(f"{name}: evaluate_model on the CPU", evaluation, m, evw, a.k)
        if ev_cpu is not None:
            fig["metrics_device"], fig["metrics_cpu"] = ev_dev, ev_cpu
            worst = max(abs(ev_dev[k] - ev_cpu[k]) for k in ev_dev)
            ok = all(abs(ev_dev[k] - ev_cpu[k]) <= a.atol + a.rtol * abs(ev_cpu[k]) for k in ev_dev)
            run.check(f"{name}: evaluate_model metrics, {device} vs CPU", ok,
                      "; ".join(f"{k} {ev_dev[k]:.4f}/{ev_cpu[k]:.4f}" for k in ev_dev), max_abs_diff=worst)
    if "cpu" in models:  # how far apart two same-seed runs end up (a figure, not a check: float sums differ)
        other = run.guarded(f"{name}: CPU-trained model's predictions", lambda: models["cpu"].predict(batch).params)
        if other is not None:
            fig["cpu_vs_device_trained_max_mean_diff_m"] = float((other[..., :2] - got["predict"][..., :2])
                                                                 .abs().max())
    pm = (fig.get("predict_ms_device"), fig.get("predict_ms_cpu"))
    if None not in pm:
        run.say(f"  predict {batch.size} windows: {pm[0]:.2f} ms on {device}, {pm[1]:.2f} ms on the CPU; "
                f"CPU-trained vs {device}-trained means differ by at most "
                f"{fig.get('cpu_vs_device_trained_max_mean_diff_m', float('nan')):.2e} m")
    return fig


def summary_table(run: Run, device: str) -> None:
    """The compact figures: training windows/s (last epoch: past the warm-up) and predict latency, per model."""
    rows = []
    for name, f in run.figures.get("models", {}).items():
        cpu = (f.get("train_cpu") or {}).get("windows_per_s") or [None]
        dev = (f.get("train_device") or {}).get("windows_per_s") or [None]
        ratio = f"{dev[-1] / cpu[-1]:.2f}x" if cpu[-1] and dev[-1] else "-"
        ms = [f"{v:.1f}" if v is not None else "-" for v in (f.get("predict_ms_cpu"), f.get("predict_ms_device"))]
        rows.append(f"| {name} | {cpu[-1] or '-'} | {dev[-1] or '-'} | {ratio} | {ms[0]} | {ms[1]} |")
    if rows:
        run.say(f"\n| model | train windows/s CPU | train windows/s {device} | {device}/CPU | predict ms CPU "
                f"| predict ms {device} |")
        run.say("|---|---:|---:|---:|---:|---:|")
        for r in rows:
            run.say(r)


# --- the run ---------------------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (defaults: the few-minutes run on a GPU machine)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"),
                    help="the device under test; cpu = dry run of the script's logic (default: cuda)")
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated zoo names (default: %(default)s)")
    ap.add_argument("--windows", type=int, default=512, help="training windows per epoch (default: %(default)s)")
    ap.add_argument("--val-windows", type=int, default=128, help="validation windows (default: %(default)s)")
    ap.add_argument("--epochs", type=int, default=2, help="epochs, no early stop (default: %(default)s)")
    ap.add_argument("--eval-windows", type=int, default=64, help="windows predicted and evaluated (default: 64)")
    ap.add_argument("--k", type=int, default=5, help="samples per agent in the checks (default: %(default)s)")
    ap.add_argument("--scenes", type=int, default=4, help="synthetic scenes (default: %(default)s)")
    ap.add_argument("--agents", type=int, default=8, help="agents per scene, plus a robot (default: %(default)s)")
    ap.add_argument("--duration-s", type=float, default=60.0, help="seconds per scene (default: %(default)s)")
    ap.add_argument("--crowd-agents", type=int, default=24, help="agents per window of the crowd (default: 24)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--atol", type=float, default=1e-4, help="device vs CPU output tolerance, absolute (m)")
    ap.add_argument("--rtol", type=float, default=1e-4, help="... and relative")
    ap.add_argument("--loss-atol", type=float, default=0.05, help="CPU vs device loss tolerance, absolute")
    ap.add_argument("--loss-rtol", type=float, default=0.05, help="... and relative to the largest loss")
    ap.add_argument("--budget-s", type=float, default=360.0, help="stop starting stages after this (default: 360)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--out", default=None, help="output folder (default: $OUT, else out/gpu_check)")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run every stage; return the exit status (see the module docstring)."""
    args = parse_args(argv)
    out = Path(args.out or os.environ.get("OUT") or ROOT / "out" / "gpu_check")
    _path()
    import torch

    run = Run(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        run.say(f"{NO_CUDA} (torch {torch.__version__}, built with CUDA {torch.version.cuda})")
        run.figures["status"] = "no cuda"
        run.write(out)
        return EXIT_NO_CUDA
    try:
        environment(run, args.device)
        if args.device == "cuda":  # the context and cuBLAS start before any timing
            (torch.ones(64, 64, device="cuda") @ torch.ones(64, 64, device="cuda")).sum().item()
        data_ = data(run)
        run.figures["models"] = {}
        for name in args.models.split(","):
            run.figures["models"][name] = check_model(run, name, args.device, data_)
    except KeyboardInterrupt:  # gpu_check.sh's hard timeout (SIGINT): keep what was measured
        run.check("run", False, "interrupted (the hard timeout, or Ctrl-C) before the last stage")
    except Exception:  # a failure outside the per-stage guards (environment, data): print it and fail
        run.check("run", False, traceback.format_exc().strip().splitlines()[-1],
                  traceback=traceback.format_exc().splitlines()[-12:])
    if not run.checks:
        run.check("run", False, "no check ran")
    failed = [c for c in run.checks if not c["ok"]]
    summary_table(run, args.device)
    status = ("budget exceeded" if run.over_budget else "failed" if failed else "passed")
    run.figures["status"] = status
    run.say(f"\ngpu_check {status}: {len(run.checks) - len(failed)}/{len(run.checks)} checks passed in "
            f"{run.elapsed():.0f} s on {run.figures.get('environment', {}).get('device_name', args.device)}")
    for c in failed:
        run.say(f"  FAILED {c['check']}: {c['detail']}")
    run.write(out)
    run.say(f"figures: {out / 'gpu_check.json'}, summary: {out / 'gpu_check.txt'}")
    return EXIT_BUDGET if run.over_budget else EXIT_FAILED if failed else 0


if __name__ == "__main__":
    sys.exit(main())
