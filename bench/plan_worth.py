"""The plan's worth on its own (issue 22, items 5 and 6): the same trained RRNN-Vel scored with three robot futures,
the actual plan, a constant-velocity extrapolation of the robot's observed past (`cv`) and the goal alone reached in
a straight line (`goal`; `trajkit.eval.robot_futures`), beside the no-robot ablation, over several training seeds,
each figure with a 95 % interval over seeds and scenes (`trajkit.eval.intervals`), overall and for the targets
within 5 m and 2 m of the robot at the last observed step.

    python bench/plan_worth.py --data citr=out/citr,dut=out/dut,herd=out/herd_manoeuvres --horizons 12 \
        --seeds 0,1,2 [--epochs 6 --windows 1000 --test-windows 300] [--budget dut=2x300] \
        [--out out/results/plan_worth]

Scored on the mean-feedback roll-out (the model's most likely future; k = 0, so no sampling noise enters a paired
difference; the cv and goal differences over the windows where those futures replace the plan). Trained models are
cached under --out (a rerun only scores). Writes plan_worth_<datasets>.md / .json there and prints the table; the
last line gives the wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.app import train_named
from trajkit.core import markdown
from trajkit.eval.evaluation import evaluate_model
from trajkit.eval.intervals import seed_scene_interval
from trajkit.models import registry
from trajkit.models.base import MODEL_FILE
from trajkit.models.training import CHECKPOINT_FILE
from trajkit.table.windows import HORIZONS, WindowSpec, load_windows, split_windows

KEY = ["dataset", "scene", "start_frame", "agent_id"]
SETTINGS = (("rrnn_vel", "actual"), ("rrnn_vel", "cv"), ("rrnn_vel", "goal"), ("rrnn_vel_norobot", "actual"))
GROUPS = (("all", np.inf), ("within 5 m", 5.0), ("within 2 m", 2.0))


def _budgets(ap: argparse.ArgumentParser, spec: str) -> dict[str, tuple[int, int]]:
    """Per-dataset (epochs, windows) from 'dut=2x300,...' (a malformed item is one line, exit 2)."""
    out: dict[str, tuple[int, int]] = {}
    for item in filter(None, spec.split(",")):
        ds, _, b = item.partition("=")
        e, _, w = b.partition("x")
        if not (ds and e.isdigit() and w.isdigit()):
            ap.error(f"--budget {item!r}: expected DATASET=EPOCHSxWINDOWS, e.g. dut=2x300")
        out[ds] = (int(e), int(w))
    return out


def _datasets(ap: argparse.ArgumentParser, spec: str) -> list[tuple[str, str]]:
    """(name, table) pairs from 'citr=out/citr,...' (a malformed item is one line, exit 2)."""
    out = []
    for item in filter(None, spec.split(",")):
        ds, _, path = item.partition("=")
        if not (ds and path):
            ap.error(f"--data {item!r}: expected NAME=TABLE, e.g. citr=out/citr")
        out.append((ds, path))
    return out


def _records(path: str, ds: str, test: Any, seed: int, budget: tuple[int, int], out: Path
             ) -> dict[tuple[str, str], pd.DataFrame]:
    """Per setting, the per-target records of the test windows `test` of this dataset and training seed (each
    model trained or taken from the cache once, then scored under each of its robot futures)."""
    spec = test.spec
    recs, models = {}, {}
    for name, future in SETTINGS:
        if name not in models:
            run_dir = out / f"{ds}_h{spec.pred_len}_{name}_s{seed}"
            if not (run_dir / MODEL_FILE).exists():
                train_named(name, path, spec.obs_len, spec.pred_len, run_dir, seed=seed, epochs=budget[0],
                            max_train_windows=budget[1], max_val_windows=300, patience=0,
                            resume=(run_dir / CHECKPOINT_FILE).exists())  # an interrupted run goes on
            models[name] = registry.load(run_dir)
        recs[(name, future)] = evaluate_model(models[name], test, k=0, robot_future=future).set_index(KEY).sort_index()
    return recs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="citr=out/citr,dut=out/dut,herd=out/herd_manoeuvres")
    ap.add_argument("--horizons", default="12")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--windows", type=int, default=1000)
    ap.add_argument("--budget", default="", help="per-dataset epochs x windows, e.g. dut=2x300")
    ap.add_argument("--test-windows", type=int, default=300)
    ap.add_argument("--out", default="out/results/plan_worth")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    budgets = _budgets(ap, a.budget)
    datasets = _datasets(ap, a.data)
    seeds = [int(s) for s in a.seeds.split(",")]
    t0 = time.perf_counter()
    rows: list[list[Any]] = []
    report: list[dict[str, Any]] = []
    for ds, path in datasets:
        budget = budgets.get(ds, (a.epochs, a.windows))
        for pred in (int(h) for h in a.horizons.split(",")):
            test = split_windows(load_windows(path, WindowSpec(HORIZONS[pred], pred))).test.limit(a.test_windows,
                                                                                                   seed=0)
            per_seed = [_records(path, ds, test, s, budget, out) for s in seeds]
            for group, radius in GROUPS:
                def pick(recs: dict, setting: tuple[str, str], radius: float = radius) -> pd.DataFrame:
                    r = recs[setting]
                    return r[r["robot_dist"] <= radius] if np.isfinite(radius) else r
                base = [pick(r, ("rrnn_vel", "actual")) for r in per_seed]
                scenes = [b.index.get_level_values("scene").to_numpy() for b in base]
                n = int(np.mean([len(b) for b in base]))
                if n == 0:
                    continue
                fde = seed_scene_interval([b["fde_mean_fb"].to_numpy() for b in base], scenes)
                row: list[Any] = [ds, pred, group, n, fde.text("{:.3f}")]
                entry: dict[str, Any] = {"dataset": ds, "pred_len": pred, "group": group, "targets": n}
                for setting in SETTINGS[1:]:
                    # paired by target; cv / goal only where they replaced the plan (elsewhere the difference is 0)
                    diffs, where = [], []
                    for r, b in zip(per_seed, base, strict=True):
                        other = pick(r, setting).reindex(b.index)
                        keep = other["robot_future_replaced"].fillna(False).to_numpy(bool) if setting[1] != "actual" \
                            else np.ones(len(b), bool)
                        diffs.append((other["fde_mean_fb"].to_numpy() - b["fde_mean_fb"].to_numpy())[keep])
                        where.append(b.index.get_level_values("scene").to_numpy()[keep])
                    iv = seed_scene_interval(diffs, where)
                    row.append(iv.text("{:+.4f}") + ("" if not iv.holds(0.0) else " (n.s.)"))
                    entry[f"{setting[0]}:{setting[1]} - actual"] = [iv.mean, iv.lo, iv.hi]
                rows.append(row)
                report.append(entry)
    header = ["dataset", "horizon", "group", "targets (mean over seeds)", "FDE, actual plan", "cv - actual",
              "goal - actual", "no robot - actual"]
    md = markdown.table(header, rows) + "\n"
    md += (f"FDE (m) of RRNN-Vel's mean-feedback roll-out with its actual robot plan, and the change in FDE when the "
           f"plan is replaced by a constant-velocity guess (cv), by the goal alone (goal), or when the model has no "
           f"robot input (the ablation, trained alike); mean over seeds {a.seeds} with a 95 % interval over seeds and "
           f"scenes; (n.s.): the interval holds 0, not measurably apart. Positive: the actual plan helps.\n")
    name = "plan_worth_" + "_".join(ds for ds, _ in datasets)
    (out / f"{name}.md").write_text(md)
    (out / f"{name}.json").write_text(json.dumps(report, indent=2) + "\n")
    print(md)
    print(f"budgets: {json.dumps({k: list(v) for k, v in budgets.items()})} (others {a.epochs} x {a.windows}); "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
