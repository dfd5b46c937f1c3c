"""The robot input's scale (issue 22, item 3): how many metres trained RRNN-Vel's predictions move per metre of
sideways change in the robot's plan, against the same training with the edge inputs in their own units
(`rrnn_vel_es`) and the no-robot ablation (which must score 0), on CITR and the herd; with each model's test
ADE/FDE (mean feedback) beside, so that a plan that matters more is not bought with accuracy.

    python bench/robot_sensitivity.py [--data citr=out/citr,herd=out/herd_truth] [--obs 12 --pred 8]
        [--epochs 6 --windows 1000] [--seed 0] [--out out/results/robot_sensitivity]

Tables: `trajkit run citr --root $TRAJKIT_DATA/citr --out out/citr` and `trajkit simulate herd-truth --out
out/herd_truth`. Prints a Markdown table and, per dataset, the ratio of rrnn_vel_es's sensitivity to rrnn_vel's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from trajkit.app import train_named
from trajkit.core import markdown
from trajkit.eval.evaluation import evaluate_model
from trajkit.eval.sensitivity import plan_sensitivity
from trajkit.models import registry
from trajkit.table.windows import WindowSpec, load_windows, split_windows

MODELS = ("rrnn_vel", "rrnn_vel_es", "rrnn_vel_norobot")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="citr=out/citr,herd=out/herd_truth")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--obs", type=int, default=12)
    ap.add_argument("--pred", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--windows", type=int, default=1000, help="training windows per epoch (seeded draw)")
    ap.add_argument("--test-windows", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/results/robot_sensitivity")
    a = ap.parse_args()
    out = Path(a.out)
    rows, report = [], []
    t0 = time.perf_counter()
    for item in a.data.split(","):
        ds, _, path = item.partition("=")
        if not (ds and path):
            ap.error(f"--data {item!r}: expected NAME=TABLE, e.g. citr=out/citr")
        test = split_windows(load_windows(path, WindowSpec(a.obs, a.pred))).test.limit(a.test_windows, seed=a.seed)
        base = None
        for name in a.models.split(","):
            run_dir = out / f"{ds}_{name}_s{a.seed}"
            if not (run_dir / "model.json").exists():
                train_named(name, path, a.obs, a.pred, run_dir, seed=a.seed, epochs=a.epochs,
                            max_train_windows=a.windows, max_val_windows=300, patience=0)
            model = registry.load(run_dir)
            sens = plan_sensitivity(model, test)
            rec = evaluate_model(model, test, k=0)
            close = rec[rec["robot_dist"] <= 5.0]
            r = {"dataset": ds, "model": name, **sens, "ade": float(rec["ade_mean_fb"].mean()),
                 "fde": float(rec["fde_mean_fb"].mean()), "fde_5m": float(close["fde_mean_fb"].mean())}
            report.append(r)
            rows.append([ds, name, sens["all"], sens["within 5 m"], sens["within 2 m"], sens["targets within 5 m"],
                         r["ade"], r["fde"], r["fde_5m"]])
            if name == "rrnn_vel":
                base = sens
            elif name == "rrnn_vel_es" and base is not None:
                print(f"{ds}: rrnn_vel_es sensitivity within 5 m {sens['within 5 m']:.4f} vs rrnn_vel "
                      f"{base['within 5 m']:.4f}, ratio {sens['within 5 m'] / max(base['within 5 m'], 1e-12):.2f}")
    md = markdown.table(["dataset", "model", "m/m all", "m/m within 5 m", "m/m within 2 m", "targets within 5 m",
                         "ADE", "FDE", "FDE within 5 m"], rows, fmt=lambda v: markdown.cell(v, "{:.4f}"))
    print(md)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sensitivity.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "sensitivity.md").write_text(md)
    print(f"budget: {a.epochs} epochs x {a.windows} windows, {a.obs}+{a.pred} steps, seed {a.seed}; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
