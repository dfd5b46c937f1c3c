"""The robot input's scale (issue 22, item 3): how many metres trained RRNN-Vel's predictions move per metre of
sideways change in the robot's plan, against the same training with the edge inputs in their own units
(`rrnn_vel_es`) and the no-robot ablation (which must score 0), on CITR and the herd; with each model's test
ADE/FDE (mean feedback) beside, so that a plan that matters more is not bought with accuracy.

    python bench/robot_sensitivity.py [--data citr=out/citr,herd=out/herd_truth] [--obs 12 --pred 8 | --horizons 12,20]
        [--epochs 6 --windows 1000] [--seeds 0,1,2] [--out out/results/robot_sensitivity]
    python bench/robot_sensitivity.py --campaign bench/campaigns/zoo.toml [--horizons 12,20] [--seeds 0,1,2]
        [--data citr,herd,dut or citr=TABLE,...] [--models rrnn_vel,rrnn_vel_norobot]

Tables: `trajkit run citr --root $TRAJKIT_DATA/citr --out out/citr` and `trajkit simulate herd-truth --out
out/herd_truth`. With several --seeds each model is trained (or taken from the cache under --out) once per seed and
every figure is the mean over seeds with a 95 % interval (`trajkit.eval.intervals`: the sensitivities Student t
over seeds, ADE/FDE bootstrap over seeds and scenes); every seed is scored on the same test windows. --horizons
takes obs/pred from the paper's pairing (`spec_for_horizon`). With --campaign nothing trains: the models are the
campaign's finished runs (trajkit.app.campaign.finished_run; default --horizons 12,20 and the datasets where it
trains the no-robot ablation), on their runs' tables unless --data names them; a model the campaign lists no run of
(rrnn_vel_es) is one `skipped:` line, as is each run not finished. Prints a Markdown table and, per dataset, the
ratio of rrnn_vel_es's sensitivity to rrnn_vel's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from trajkit.app import train_named
from trajkit.app.campaign import finished_seeds, load_campaign
from trajkit.cli.base import named_tables
from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import int_list
from trajkit.eval.benchmark import parse_horizons
from trajkit.eval.evaluation import evaluate_model
from trajkit.eval.intervals import Interval, seed_interval, seed_scene_interval
from trajkit.eval.sensitivity import plan_sensitivity
from trajkit.models import registry
from trajkit.table.windows import WindowSpec, load_windows, spec_for_horizon, split_windows

MODELS = ("rrnn_vel", "rrnn_vel_es", "rrnn_vel_norobot")
SENS = ("all", "within 5 m", "within 2 m")
ERRORS = ("ade", "fde", "fde_5m")


def _error_interval(recs: Sequence[pd.DataFrame], column: str) -> Interval | None:
    """The mean over seeds of a per-target error with its 95 % interval over seeds and scenes; None without
    targets."""
    if any(r[column].notna().sum() == 0 for r in recs):
        return None
    return seed_scene_interval([r[column].to_numpy() for r in recs], [r["scene"].to_numpy() for r in recs])


def _cell(iv: Interval | None, fmt: str = "{:.4f}") -> str:
    """'mean [lo, hi]', the mean alone where the interval is a point (one seed), '-' without a value."""
    if iv is None:
        return "-"
    return fmt.format(iv.mean) if iv.lo == iv.hi == iv.mean else iv.text(fmt)


def _trained(ds: str, path: str, name: str, spec: WindowSpec, seeds: Sequence[int], a: argparse.Namespace,
             out: Path) -> dict[int, Path]:
    """Per seed, the model folder of `name` trained on this table under `out` (trained once, then the cache; the
    12 + 8 folders keep their names from before --horizons)."""
    steps = "" if (spec.obs_len, spec.pred_len) == (12, 8) else f"_{spec.obs_len}+{spec.pred_len}"
    dirs = {}
    for s in seeds:
        run_dir = out / f"{ds}{steps}_{name}_s{s}"
        if not (run_dir / "model.json").exists():
            train_named(name, path, spec.obs_len, spec.pred_len, run_dir, seed=s, epochs=a.epochs,
                        max_train_windows=a.windows, max_val_windows=300, patience=0)
        dirs[s] = run_dir
    return dirs


def _score(dirs: dict[int, Path], test: Any) -> tuple[list[dict[str, Any]], dict[str, Interval | None], int]:
    """Each seed's sensitivity and errors, the intervals over seeds (SENS and ERRORS), and the targets within 5 m
    (the same test windows for every seed)."""
    per_seed, recs, close = [], [], []
    for s, run_dir in dirs.items():
        model = registry.load(run_dir)
        sens = plan_sensitivity(model, test)
        rec = evaluate_model(model, test, k=0)
        recs.append(rec)
        close.append(rec[rec["robot_dist"] <= 5.0])
        per_seed.append({"seed": s, **sens, "ade": float(rec["ade_mean_fb"].mean()),
                         "fde": float(rec["fde_mean_fb"].mean()), "fde_5m": float(close[-1]["fde_mean_fb"].mean())})
    ivs = {k: seed_interval([p[k] for p in per_seed]) for k in SENS}
    ivs |= {"ade": _error_interval(recs, "ade_mean_fb"), "fde": _error_interval(recs, "fde_mean_fb"),
            "fde_5m": _error_interval(close, "fde_mean_fb")}
    return per_seed, ivs, int(per_seed[0]["targets within 5 m"])


def main(argv: Sequence[str] | None = None) -> None:
    """Score each model's plan sensitivity per dataset and horizon, print the table and write it under --out."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="NAME=TABLE,... (default citr=out/citr,herd=out/herd_truth; with "
                                                 "--campaign NAME alone takes the campaign's table)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--obs", type=int, default=None, help="observed steps (default 12; not with --horizons)")
    ap.add_argument("--pred", type=int, default=None, help="predicted steps (default 8; not with --horizons)")
    ap.add_argument("--horizons", default=None, help="predicted steps, observed as the paper pairs them, e.g. 12,20")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--windows", type=int, default=1000, help="training windows per epoch (seeded draw)")
    ap.add_argument("--test-windows", type=int, default=300)
    ap.add_argument("--seeds", default="0", help="training seeds, e.g. 0,1,2")
    ap.add_argument("--campaign", default=None, metavar="CAMPAIGN_FILE",
                    help="score the campaign's finished runs (e.g. bench/campaigns/zoo.toml); trains nothing")
    ap.add_argument("--out", default="out/results/robot_sensitivity")
    a = ap.parse_args(argv)
    out = Path(a.out)
    camp = None
    if a.campaign is not None:
        try:
            camp = load_campaign(a.campaign)
        except TrajkitError as e:
            ap.error(str(e))
    if (a.obs is not None or a.pred is not None) and (a.horizons is not None or camp is not None):
        ap.error("--obs/--pred or --horizons (the paper's pairing; always with --campaign), not both")
    horizons = a.horizons if a.horizons is not None else "12,20" if camp is not None else None
    specs = ([spec_for_horizon(h) for h in parse_horizons(horizons)] if horizons is not None else
             [WindowSpec(a.obs or 12, a.pred or 8)])
    seeds = int_list(a.seeds, "--seeds")
    try:
        items = (named_tables(a.data, names_alone=camp is not None) if a.data is not None else
                 [(ds, "") for ds in dict.fromkeys(r.dataset for r in camp.runs if r.model == "rrnn_vel_norobot")]
                 if camp is not None else named_tables("citr=out/citr,herd=out/herd_truth"))
    except TrajkitError as e:
        ap.error(str(e))
    models = a.models.split(",")
    if camp is not None:
        for name in [m for m in models if all(r.model != m for r in camp.runs)]:
            print(f"skipped: {name}: no run in campaign {camp.path}")
            models.remove(name)
    rows, report = [], []
    t0 = time.perf_counter()
    for ds, path in items:
        for spec in specs:
            found: dict[str, dict[int, Path]] = {}
            table = path
            for name in models:
                if camp is None:
                    found[name] = _trained(ds, path, name, spec, seeds, a, out)
                    continue
                found[name], run_table, lines = finished_seeds(camp, name, ds, spec.pred_len, seeds)
                table = table or run_table or ""
                for line in lines:
                    print(line)
            found = {name: dirs for name, dirs in found.items() if dirs}
            if not found:
                print(f"skipped: {ds} at {spec.pred_len} steps: no finished model")
                continue
            test = split_windows(load_windows(table, spec)).test.limit(a.test_windows, seed=seeds[0])
            base = None
            for name, dirs in found.items():
                per_seed, ivs, close = _score(dirs, test)
                report.append({"dataset": ds, "obs": spec.obs_len, "pred": spec.pred_len, "model": name,
                               "seeds": list(dirs), **{k: iv.mean if iv else None for k, iv in ivs.items()},
                               "targets within 5 m": close,
                               "interval": {k: [iv.lo, iv.hi] if iv else None for k, iv in ivs.items()},
                               "per_seed": per_seed})
                rows.append([ds, f"{spec.obs_len}+{spec.pred_len}", name, f"{','.join(map(str, dirs))}",
                             *(_cell(ivs[k]) for k in SENS), close, *(_cell(ivs[k], "{:.3f}") for k in ERRORS)])
                mean5 = ivs["within 5 m"].mean if ivs["within 5 m"] else float("nan")
                if name == "rrnn_vel":
                    base = mean5
                elif name == "rrnn_vel_es" and base is not None:
                    print(f"{ds} ({spec.obs_len}+{spec.pred_len}): rrnn_vel_es sensitivity within 5 m {mean5:.4f} vs "
                          f"rrnn_vel {base:.4f}, ratio {mean5 / max(base, 1e-12):.2f}")
    md = markdown.table(["dataset", "steps", "model", "seeds", "m/m all", "m/m within 5 m", "m/m within 2 m",
                         "targets within 5 m", "ADE", "FDE", "FDE within 5 m"], rows)
    source = "" if camp is None else f"; models from campaign {camp.config.name} ({camp.path})"
    md += ("\nMetres of predicted final-position change per metre of sideways plan shift (m/m) and the mean-feedback "
           "ADE/FDE (m); with several seeds the mean over them with a 95 % interval (m/m: Student t over seeds; "
           f"ADE/FDE: bootstrap over seeds and scenes){source}.\n")
    if not rows:
        print(f"nothing scored (the skipped lines above); nothing written; {time.perf_counter() - t0:.0f} s")
        return
    print(md)
    out.mkdir(parents=True, exist_ok=True)
    name = "sensitivity" if camp is None else (f"sensitivity_campaign_{camp.config.name}_h"
                                               + "_".join(str(s.pred_len) for s in specs))
    (out / f"{name}.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / f"{name}.md").write_text(md)
    budget = f"{a.epochs} epochs x {a.windows} windows" if camp is None else f"campaign {camp.config.name}"
    print(f"models: {budget}, {', '.join(f'{s.obs_len}+{s.pred_len}' for s in specs)} steps, seeds {a.seeds}; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    try:
        main()
    except TrajkitError as e:  # a user's mistake (a missing table, an unknown model): one line, exit 2
        print(f"{Path(__file__).name}: error: {e}", file=sys.stderr)
        sys.exit(2)
