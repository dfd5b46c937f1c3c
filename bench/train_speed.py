"""Training speed against a baseline commit (issue 23), a benchmark and not a timed test.

In one run, on this machine: the same `trajkit train` (same model, table, horizon, windows, epochs and seed) with
this checkout and with the baseline commit (default c49ccae, a git worktree of it under --worktree, its fused kernels
built the same way on first use), one after the other and never at once, each in its own process on one torch
thread unless --threads says otherwise. From each run's train_log.jsonl:

- time to baseline quality: the baseline's best validation loss L0 (teacher-forced: the loss both commits compute
  the same way), the training seconds (the epochs' `train_s`, summed; validation passes left out of both, since the
  new code also rolls the model out every epoch) until each run first reaches L0 (to one part in 10^6); ratio =
  old / new. A run that never reaches L0 prints "not reached" and its best loss.
- the validation loss at equal epochs (the last), new against old (the issue: within 2 %);
- windows per second of the training passes, both.

Printed per model: `MODEL time to baseline quality: NEW s vs OLD s, ratio R (val loss new L1, old L0)`, then for
the crowd (`--dut`): `DUT speed: X windows/s vs c49ccae Y, ratio Q` for the all-pairs RRNN-Vel. The machine (CPU
model, AVX-512/AMX flags, cores, load average before and after) and both commits head the output; results also go
to OUT/train_speed.json and OUT/train_speed.md. Meaningful only on an otherwise idle machine: the load average is
printed so a reader can tell.

Usage: PYTHONPATH=. python bench/train_speed.py [--data citr=out/citr,herd=out/herd_manoeuvres]
    [--models rrnn_vel,slstm,red] [--obs 20] [--pred 12] [--epochs 4] [--windows 600] [--dut out/dut]
    [--dut-windows 100] [--baseline c49ccae] [--threads 1] [--threads-old 2] [--extra "--batch-size 16"]
    [--extra-old ""] [--out out/train_speed]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from trajkit.cli.base import named_tables  # noqa: E402
from trajkit.core.provenance import source_commit  # noqa: E402


def cpu_info() -> str:
    """CPU model, cores and the vector extensions that decide the fast paths (AVX-512, AMX)."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    ext = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags]
    return f"{model}, {os.cpu_count()} cores, {' '.join(ext) or 'no AVX2'}"


def worktree(rev: str, where: Path) -> Path:
    """A git worktree of `rev` at `where` (made once, reused)."""
    if not (where / "trajkit").is_dir():
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(where), rev], check=True,
                       capture_output=True)
    return where


def train(tree: Path, model: str, data: str, a: argparse.Namespace, out: Path, windows: int, epochs: int,
          timeout: float | None = None) -> dict[str, Any]:
    """`trajkit train` with the code of `tree` in a fresh process (killed after `timeout` seconds:
    subprocess.TimeoutExpired); its log and wall time. PYTHONPATH: `tree` first, then the caller's other entries
    (e.g. a GPU machine's carried packages), this checkout's left out so that a baseline tree runs its own code."""
    if out.exists():
        shutil.rmtree(out)
    threads = a.threads if tree == REPO or a.threads_old is None else a.threads_old
    keep = [str(Path(p).resolve()) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
            if p and Path(p).resolve() != REPO]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), *keep]), "OMP_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads), "TQDM_DISABLE": "1"}
    # the zoo config of the tree's own commit: an editable install maps trajkit.zoo to this checkout's zoo/
    cmd = [sys.executable, "-m", "trajkit", "train", "--model", model, "--data", str(Path(data).resolve()),
           "--config", str(tree / "zoo" / f"{model}.toml"), "--obs", str(a.obs),
           "--pred", str(a.pred), "--epochs", str(epochs), "--max-train-windows", str(windows), "--seed", "0",
           "--out", str(out), *shlex.split(a.extra if tree == REPO else a.extra_old)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=str(tree), capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"train failed ({tree}): {' '.join(cmd)}\n{r.stderr[-2000:]}")
    log = [json.loads(x) for x in (out / "train_log.jsonl").read_text().splitlines() if x.strip()]
    return {"log": log, "wall_s": wall}


REACHED_RTOL = 1e-6
"""Relative slack of "reached": two runs of one computation summed in another order (two workers against one
process) end a few parts in 10^7 apart, which is not a loss of quality."""


def time_to(log: list[dict[str, Any]], target: float) -> float | None:
    """Training seconds until the validation loss first reaches `target` within REACHED_RTOL (None: never)."""
    spent = 0.0
    for h in log:
        spent += float(h["train_s"])
        if h["val_loss"] <= target + abs(target) * REACHED_RTOL:
            return spent
    return None


def rate(log: list[dict[str, Any]]) -> float:
    """Training windows per second over all epochs' training passes."""
    return sum(h["train_windows"] for h in log) / max(sum(float(h["train_s"]) for h in log), 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="citr=out/citr,herd=out/herd_manoeuvres")
    ap.add_argument("--models", default="rrnn_vel,slstm,red")
    ap.add_argument("--obs", type=int, default=20)
    ap.add_argument("--pred", type=int, default=12)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--windows", type=int, default=600, help="training windows per epoch (a seeded draw)")
    ap.add_argument("--dut", default="out/dut", help="the crowd table ('' to skip)")
    ap.add_argument("--dut-windows", type=int, default=100)
    ap.add_argument("--baseline", default="c49ccae")
    ap.add_argument("--worktree", default="/tmp/trajkit_baseline")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per training process")
    ap.add_argument("--threads-old", type=int, default=None,
                    help="torch threads of the baseline's one process (default: --threads); e.g. 2 against this "
                         "checkout's --extra '--workers 2', each using the whole 2-core machine")
    ap.add_argument("--extra", default="", help="extra `trajkit train` options for this checkout (a lever)")
    ap.add_argument("--extra-old", default="", help="extra options for the baseline")
    ap.add_argument("--out", default="out/train_speed")
    a = ap.parse_args()
    out = Path(a.out).resolve()  # each training runs in its own tree's folder
    out.mkdir(parents=True, exist_ok=True)
    base = worktree(a.baseline, Path(a.worktree))
    old_threads = "" if a.threads_old is None else f" (baseline {a.threads_old})"
    head = (f"train_speed: this checkout {source_commit()} against {a.baseline}; {cpu_info()}; torch threads "
            f"{a.threads}{old_threads}; load average {os.getloadavg()[0]:.1f} before")
    print(head, flush=True)
    results: list[dict[str, Any]] = []
    lines = []
    for ds, path in named_tables(a.data):
        for model in filter(None, a.models.split(",")):
            old = train(base, model, path, a, out / f"{ds}_{model}_old", a.windows, a.epochs)
            new = train(REPO, model, path, a, out / f"{ds}_{model}_new", a.windows, a.epochs)
            l0 = min(h["val_loss"] for h in old["log"])
            t_old, t_new = time_to(old["log"], l0), time_to(new["log"], l0)
            l1 = min(h["val_loss"] for h in new["log"])
            same_epoch = (new["log"][-1]["val_loss"], old["log"][-1]["val_loss"])
            ratio = t_old / t_new if t_new else None
            line = (f"{model} ({ds}) time to baseline quality: "
                    f"{'not reached' if t_new is None else f'{t_new:.1f} s'} vs {t_old:.1f} s, ratio "
                    f"{'-' if ratio is None else f'{ratio:.2f}'} (val loss new {l1:.4f}, old {l0:.4f}); at epoch "
                    f"{len(new['log'])}: {same_epoch[0]:.4f} vs {same_epoch[1]:.4f}; windows/s "
                    f"{rate(new['log']):.1f} vs {rate(old['log']):.1f}")
            print(line, flush=True)
            lines.append(line)
            results.append({"dataset": ds, "model": model, "time_new_s": t_new, "time_old_s": t_old, "ratio": ratio,
                            "best_val_new": l1, "best_val_old": l0, "last_val_new": same_epoch[0],
                            "last_val_old": same_epoch[1], "windows_per_s_new": rate(new["log"]),
                            "windows_per_s_old": rate(old["log"]), "wall_new_s": new["wall_s"],
                            "wall_old_s": old["wall_s"]})
    if a.dut:
        old = train(base, "rrnn_vel", a.dut, a, out / "dut_old", a.dut_windows, 1)
        new = train(REPO, "rrnn_vel", a.dut, a, out / "dut_new", a.dut_windows, 1)
        x, y = rate(new["log"]), rate(old["log"])
        line = f"DUT speed: {x:.2f} windows/s vs {a.baseline} {y:.2f}, ratio {x / y:.2f}"
        print(line, flush=True)
        lines.append(line)
        results.append({"dataset": "dut", "model": "rrnn_vel", "windows_per_s_new": x, "windows_per_s_old": y})
    tail = f"load average {os.getloadavg()[0]:.1f} after"
    print(tail)
    args = vars(a)
    (out / "train_speed.json").write_text(json.dumps({"head": head, "args": args, "results": results,
                                                      "tail": tail}, indent=2) + "\n")
    (out / "train_speed.md").write_text("\n".join([head, "", *[f"- {x}" for x in lines], "", tail]) + "\n")


if __name__ == "__main__":
    main()
