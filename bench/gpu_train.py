"""Training on a GPU machine within one device call (issue 23's `bench/gpu_train.sh`; run through it, not alone).

Two parts, under one time budget (--budget-s, default 480 s: a 9-minute call less the start and transfers):

1. The same training as `bench/train_speed.py` (its `train`: one `trajkit train` process per model, the same
   models, table, horizon, windows, epochs and seed) on --device: windows/s of the training passes and the best
   validation loss, per model, then RRNN-Vel all-pairs on the crowd table (--dut). With --reference (a
   train_speed.json written on the 2-core machine, carried) each line gives the ratio against its figures.
2. A slice of the trained zoo's campaign (issue 24): `trajkit campaign run CAMPAIGN --device DEV --only ONLY` for
   the time left, stopped with SIGINT at the deadline (the run in progress keeps its last epoch's checkpoint and is
   resumed by the next call, here or on a CPU). The campaign's state and finished runs come back whole in
   OUT/campaign_slice.tar.gz (unpack it in the repo root: `tar xzf .../campaign_slice.tar.gz`; it also holds part
   1's models and logs, under out/gpu_train_speed, less their checkpoints), its status in
   OUT/campaign_status.md, and every run's learning curve in OUT/curves_gpu_train.png.

Written to --out (default $OUT, else out/gpu_train): gpu_train.json, gpu_train.md, campaign_run.log (the runner's
output, streamed), campaign_status.md, campaign_slice.tar.gz, curves_gpu_train.png (and gpu_train.log from the shell
script): 7 files, within the 8 a device call brings back. Stop a local campaign runner before unpacking the tarball
here (`campaign run` skips a run finished meanwhile, and a finished copy in `results` is never replaced).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from train_speed import rate, train  # noqa: E402

from trajkit.cli.base import named_tables  # noqa: E402
from trajkit.core.provenance import source_commit  # noqa: E402


def device_name(device: str) -> str:
    """The accelerator's name and torch's version, in words."""
    import torch

    if device.startswith("cuda") and torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(torch.device(device))}, torch {torch.__version__}"
    return f"{device} ({os.cpu_count()} cores), torch {torch.__version__}"


def reference_rates(path: str) -> dict[tuple[str, str], dict[str, Any]]:
    """(dataset, model) -> the CPU figures of a train_speed.json (empty without one)."""
    if not path or not Path(path).is_file():
        return {}
    return {(r["dataset"], r["model"]): r for r in json.loads(Path(path).read_text())["results"]}


def speed(a: argparse.Namespace, deadline: float) -> list[dict[str, Any]]:
    """Part 1: each model's training on the device; a job not finished by `deadline` (the part's share of the
    budget) is stopped, one that fails is a line, and the next goes on."""
    ref = reference_rates(a.reference)
    models = [m for m in a.models.split(",") if m]
    jobs = [(ds, m, p, a.windows, a.epochs) for ds, p in named_tables(a.data) for m in models]
    if a.dut:
        jobs.append(("dut", "rrnn_vel", a.dut, a.dut_windows, 1))
    results = []
    for ds, model, path, windows, epochs in jobs:
        left = deadline - time.monotonic()
        why = ("the speed part's share of the budget is spent" if left <= 0 else
               f"no table at {path} (carry it)" if not Path(path).exists() else "")
        if not why:
            try:
                run = train(REPO, model, path, a, SPEED_DIR / f"{ds}_{model}", windows, epochs, timeout=left)
            except subprocess.TimeoutExpired:
                why = f"stopped after {left:.0f} s, the speed part's share of the budget"
            except SystemExit as e:  # train_speed.train: the command and its stderr
                why = f"failed: {str(e)[-600:]}"
        if why:
            print(f"{model} ({ds}): {why}", flush=True)
            results.append({"dataset": ds, "model": model, "line": f"{model} ({ds}): {why}"})
            continue
        log = run["log"]
        row = {"dataset": ds, "model": model, "device": a.device, "windows": windows, "epochs": len(log),
               "windows_per_s": rate(log), "best_val_loss": min(h["val_loss"] for h in log), "wall_s": run["wall_s"]}
        line = (f"{model} ({ds}) on {a.device}: {row['windows_per_s']:.1f} windows/s, best val loss "
                f"{row['best_val_loss']:.4f} ({len(log)} epochs of {windows} windows, {run['wall_s']:.0f} s wall)")
        r = ref.get((ds, model))
        if r:
            row["cpu_new_windows_per_s"], row["cpu_old_windows_per_s"] = r["windows_per_s_new"], r["windows_per_s_old"]
            line += (f"; the 2-core machine: {r['windows_per_s_new']:.1f} (this code), {r['windows_per_s_old']:.1f} "
                     f"(baseline), ratio against the baseline {row['windows_per_s'] / r['windows_per_s_old']:.1f}")
        print(line, flush=True)
        results.append({**row, "line": line})
    return results


def run_slice(a: argparse.Namespace, out: Path, deadline: float) -> dict[str, Any]:
    """Part 2: `trajkit campaign run` of the runs matching --only on the device until `deadline`, then SIGINT (the
    runner removes its lock; the run in progress keeps its last epoch's checkpoint). Its output streams to
    OUT/campaign_run.log, so a call killed meanwhile still brings it back."""
    cmd = [sys.executable, "-m", "trajkit", "campaign", "run", a.campaign, "--device", a.device]
    cmd += ["--only", a.only] if a.only else []
    left = deadline - time.monotonic()
    print(f"campaign slice: {' '.join(cmd)} for {left:.0f} s", flush=True)
    t0, log = time.monotonic(), out / "campaign_run.log"
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, cwd=str(REPO), env={**os.environ, "TQDM_DISABLE": "1"}, stdout=f,
                                stderr=subprocess.STDOUT, text=True)
        stopped = False
        try:
            proc.wait(timeout=max(left, 1))
        except (subprocess.TimeoutExpired, KeyboardInterrupt):
            stopped = True
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    text = log.read_text()
    print(text[-3000:], flush=True)
    return {"command": cmd, "seconds": round(time.monotonic() - t0, 1), "stopped_at_deadline": stopped,
            "rc": proc.returncode, "output_tail": text[-3000:]}


def slice_runs(a: argparse.Namespace) -> tuple[Any, list[Any]]:
    """The campaign and its runs matching --only (the slice)."""
    from trajkit.app.campaign import load_campaign

    camp = load_campaign(a.campaign)
    return camp, [r for r in camp.runs if not a.only or a.only in r.id]


def bring_back(a: argparse.Namespace, out: Path, camp: Any, runs: list[Any]) -> dict[str, Any]:
    """The slice's status (OUT/campaign_status.md), and its runs' folders, in `out` and in `results`, with part
    1's models and logs (less their checkpoints), in OUT/campaign_slice.tar.gz: names relative to the repo root,
    where `tar xzf` puts them back (a folder outside the repo: its own last two names)."""
    from trajkit.models.training import CHECKPOINT_FILE

    status = subprocess.run([sys.executable, "-m", "trajkit", "campaign", "status", a.campaign], cwd=str(REPO),
                            capture_output=True, text=True).stdout
    (out / "campaign_status.md").write_text(status)
    with tarfile.open(out / "campaign_slice.tar.gz", "w:gz") as tar:
        if SPEED_DIR.is_dir():
            tar.add(SPEED_DIR, arcname=str(SPEED_DIR.relative_to(REPO)),
                    filter=lambda t: None if t.name.endswith(CHECKPOINT_FILE) else t)
        for folder in (camp.out, camp.results):
            for run in runs:
                d = (REPO / folder / run.id) if folder is not None else None
                if d is None or not d.is_dir():
                    continue
                inside = REPO == d.resolve() or REPO in d.resolve().parents
                name = d.resolve().relative_to(REPO) if inside else Path(folder.name, run.id)
                tar.add(d, arcname=str(name))
    return {"status": status}


def curves_figure(out: Path, camp: Any, runs: list[Any]) -> str | None:
    """One figure of the training logs this call wrote (the speed part's and the slice's runs); None without."""
    from trajkit.eval.curves import find_runs, plot_runs

    folders = [camp.model_dir(r) for r in runs] + sorted(SPEED_DIR.glob("*"))
    fresh = [f for f in folders if (f / "train_log.jsonl").is_file()
             and (f / "train_log.jsonl").stat().st_mtime >= START_WALL]
    if not fresh:
        return None
    try:
        plot_runs(find_runs(fresh), out / "curves_gpu_train.png", title="gpu_train: learning curves of this call")
    except Exception as e:  # noqa: BLE001 - a figure must never cost the call its results
        print(f"gpu_train: no curves figure ({e})", flush=True)
        return None
    return "curves_gpu_train.png"


START_WALL = time.time()
SPEED_DIR = REPO / "out" / "gpu_train_speed"
"""The speed part's `trajkit train` folders (not under --out: a device call brings back 8 files; they travel in the
tarball, less their checkpoints)."""


def main() -> int:
    """Both parts under the budget; whatever happens in them (a failure, the hard timeout's SIGINT), the summary,
    status and tarball are written."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--budget-s", type=float, default=480.0, help="the whole script's time (both parts)")
    ap.add_argument("--speed-share", type=float, default=0.3, help="the share of the budget the speed part may use")
    ap.add_argument("--data", default="citr=out/citr")
    ap.add_argument("--models", default="rrnn_vel,slstm,red")
    ap.add_argument("--obs", type=int, default=20)
    ap.add_argument("--pred", type=int, default=12)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--windows", type=int, default=600)
    ap.add_argument("--dut", default="out/dut", help="the crowd table ('' to skip)")
    ap.add_argument("--dut-windows", type=int, default=100)
    ap.add_argument("--reference", default="out/train_speed/train_speed.json",
                    help="the 2-core machine's train_speed.json, for ratios (skipped when absent)")
    ap.add_argument("--campaign", default="bench/campaigns/zoo.toml")
    ap.add_argument("--only", default="dut", help="the campaign runs of the slice (ids containing this)")
    ap.add_argument("--threads", type=int, default=4, help="torch threads of each training process")
    ap.add_argument("--out", default=os.environ.get("OUT") or "out/gpu_train")
    a = ap.parse_args()
    a.threads_old, a.extra_old = None, ""  # train_speed.train's baseline options (no baseline here)
    a.extra = f"--device {a.device}"  # train_speed.train's options for this checkout
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    head = f"gpu_train: commit {source_commit()}; {device_name(a.device)}; budget {a.budget_s:.0f} s"
    print(head, flush=True)
    results: list[dict[str, Any]] = []
    sl: dict[str, Any] | None = None
    fig, rc = None, 0
    try:
        results = speed(a, t0 + a.speed_share * a.budget_s)
        if a.campaign:
            sl = run_slice(a, out, t0 + a.budget_s)
    except KeyboardInterrupt:  # the hard timeout: keep what was done
        print("gpu_train: interrupted; writing what was done", flush=True)
        rc = 124
    finally:
        if a.campaign:
            camp, runs = slice_runs(a)
            sl = {**(sl or {}), **bring_back(a, out, camp, runs)}
            fig = curves_figure(out, camp, runs)
        (out / "gpu_train.json").write_text(json.dumps({"head": head, "args": vars(a), "speed": results,
                                                        "campaign": sl, "figure": fig}, indent=2) + "\n")
        md = [head, "", *[f"- {r['line']}" for r in results]]
        if sl:
            md += ["", f"campaign slice ({sl.get('seconds', 0):.0f} s, stopped at the deadline: "
                   f"{sl.get('stopped_at_deadline')}):", "", sl["status"]]
        (out / "gpu_train.md").write_text("\n".join(md) + "\n")
    print(f"gpu_train: wrote {out} in {time.monotonic() - t0:.0f} s", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
