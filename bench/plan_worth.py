"""The plan's worth on its own (issue 22, items 5 and 6): the same trained RRNN-Vel scored with three robot futures,
the actual plan, a constant-velocity extrapolation of the robot's observed past (`cv`) and the goal alone reached in
a straight line (`goal`; `trajkit.eval.robot_futures`), beside the no-robot ablation, over several training seeds,
each figure with a 95 % interval over seeds and scenes (`trajkit.eval.intervals`), overall and for the targets
within 5 m and 2 m of the robot at the last observed step.

    python bench/plan_worth.py --data citr=out/citr,dut=out/dut,herd=out/herd_manoeuvres --horizons 12 \
        --seeds 0,1,2 [--epochs 6 --windows 1000 --test-windows 300] [--budget dut=2x300] \
        [--out out/results/plan_worth]
    python bench/plan_worth.py --campaign bench/campaigns/zoo.toml --horizons 12,20 --seeds 0,1,2 \
        [--data citr,herd,dut or citr=TABLE,...] [--test-windows 300] [--out out/results/plan_worth]

Scored on the mean-feedback roll-out (the model's most likely future; k = 0, so no sampling noise enters a paired
difference; the cv and goal differences over the windows where those futures replace the plan). Trained models are
cached under --out (a rerun only scores). With --campaign nothing trains: the models are the campaign's finished
runs of rrnn_vel and rrnn_vel_norobot (`trajkit campaign run`; trajkit.app.campaign.finished_run), on the tables of
those runs unless --data names them (default: the campaign's datasets with both models); a run not finished is one
`skipped:` line and its seed is left out of that dataset and horizon (the table's `seeds` column says which).
Writes plan_worth_<datasets>_h<horizons>.md / .json (with --campaign
plan_worth_<datasets>_campaign_<name>_h<horizons>), both or neither, there and prints the table; the last
line gives the wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.app import train_named
from trajkit.app.campaign import Campaign, finished_seeds, load_campaign
from trajkit.cli.base import named_tables
from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import write_texts
from trajkit.core.ranges import int_list
from trajkit.eval.benchmark import parse_horizons
from trajkit.eval.evaluation import evaluate_model
from trajkit.eval.intervals import seed_scene_interval
from trajkit.models import registry
from trajkit.models.base import MODEL_FILE, TrajectoryModel
from trajkit.models.training import CHECKPOINT_FILE
from trajkit.table.windows import WindowSet, WindowSpec, load_windows, spec_for_horizon, split_windows

KEY = ["dataset", "scene", "start_frame", "agent_id"]
SETTINGS = (("rrnn_vel", "actual"), ("rrnn_vel", "cv"), ("rrnn_vel", "goal"), ("rrnn_vel_norobot", "actual"))
MODELS = tuple(dict.fromkeys(name for name, _ in SETTINGS))
GROUPS = (("all", np.inf), ("within 5 m", 5.0), ("within 2 m", 2.0))
DEFAULT_DATA = "citr=out/citr,dut=out/dut,herd=out/herd_manoeuvres"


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


def _trained(path: str, ds: str, spec: WindowSpec, seed: int, budget: tuple[int, int], out: Path
             ) -> dict[str, TrajectoryModel]:
    """Per model, the one trained on this dataset with this seed under `out` (trained once, then from the cache)."""
    models = {}
    for name in MODELS:
        run_dir = out / f"{ds}_h{spec.pred_len}_{name}_s{seed}"
        if not (run_dir / MODEL_FILE).exists():
            train_named(name, path, spec.obs_len, spec.pred_len, run_dir, seed=seed, epochs=budget[0],
                        max_train_windows=budget[1], max_val_windows=300, patience=0,
                        resume=(run_dir / CHECKPOINT_FILE).exists())  # an interrupted run goes on
        models[name] = registry.load(run_dir)
    return models


def _from_campaign(camp: Campaign, ds: str, pred: int, seeds: Sequence[int]
                   ) -> tuple[str | None, dict[int, dict[str, Path]], list[str]]:
    """The table of the campaign's runs on `ds` at `pred` steps, the seeds with every model finished (their model
    folders), and the `skipped:` lines (campaign.finished_seeds, per model)."""
    per_model = {name: finished_seeds(camp, name, ds, pred, seeds) for name in MODELS}
    both = [s for s in seeds if all(s in dirs for dirs, _, _ in per_model.values())]
    table = next((t for _, t, _ in per_model.values() if t), None)
    lines = [line for _, _, ls in per_model.values() for line in ls]
    return table, {s: {name: per_model[name][0][s] for name in MODELS} for s in both}, lines


def _test(path: str, spec: WindowSpec, n: int) -> WindowSet:
    """The scored test windows of a table: a seeded draw of `n`, the same for every training seed."""
    return split_windows(load_windows(path, spec)).test.limit(n, seed=0)


def _records(models: dict[str, TrajectoryModel], test: WindowSet) -> dict[tuple[str, str], pd.DataFrame]:
    """Per setting, the per-target records of the test windows `test` (each model scored under each of its robot
    futures)."""
    return {(name, future): evaluate_model(models[name], test, k=0, robot_future=future).set_index(KEY).sort_index()
            for name, future in SETTINGS}


def _rows(ds: str, pred: int, per_seed: list[dict[tuple[str, str], pd.DataFrame]], seeds_cell: str | None
          ) -> tuple[list[list[Any]], list[dict[str, Any]]]:
    """The table rows and JSON entries of one dataset and horizon, one per group with targets (`seeds_cell`: the
    seeds column of --campaign, None without)."""
    rows, report = [], []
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
        row: list[Any] = [ds, pred] + ([seeds_cell] if seeds_cell is not None else []) + [group, n,
                                                                                          fde.text("{:.3f}")]
        entry: dict[str, Any] = {"dataset": ds, "pred_len": pred, "group": group, "targets": n}
        if seeds_cell is not None:
            entry["seeds"] = seeds_cell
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
    return rows, report


def _campaign_datasets(camp: Campaign) -> list[tuple[str, str]]:
    """The campaign's datasets with runs of every model, in campaign order (table '': the campaign's)."""
    by_model: dict[str, set[str]] = {}
    for r in camp.runs:
        by_model.setdefault(r.model, set()).add(r.dataset)
    return [(ds, "") for ds in dict.fromkeys(r.dataset for r in camp.runs)
            if all(ds in by_model.get(m, set()) for m in MODELS)]


def _parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help=f"NAME=TABLE,... (default {DEFAULT_DATA}; with --campaign NAME "
                                                 "alone takes the campaign's table, default its datasets)")
    ap.add_argument("--horizons", default="12")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--epochs", type=int, default=6, help="training epochs (not with --campaign)")
    ap.add_argument("--windows", type=int, default=1000, help="training windows per epoch (not with --campaign)")
    ap.add_argument("--budget", default="", help="per-dataset epochs x windows, e.g. dut=2x300 (not with --campaign)")
    ap.add_argument("--campaign", default=None, metavar="CAMPAIGN_FILE",
                    help="score the campaign's finished runs (e.g. bench/campaigns/zoo.toml); trains nothing")
    ap.add_argument("--test-windows", type=int, default=300)
    ap.add_argument("--out", default="out/results/plan_worth")
    return ap


def main(argv: Sequence[str] | None = None) -> None:
    """Score the plan's worth for each dataset and horizon asked, print the table and write it under --out."""
    ap = _parser()
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    budgets = _budgets(ap, a.budget)
    camp = None
    if a.campaign is not None:
        if a.budget:
            ap.error("--budget sizes training; with --campaign nothing trains")
        try:
            camp = load_campaign(a.campaign)
        except TrajkitError as e:
            ap.error(str(e))
    try:
        datasets = (named_tables(a.data, names_alone=camp is not None) if a.data is not None else
                    _campaign_datasets(camp) if camp is not None else named_tables(DEFAULT_DATA))
    except TrajkitError as e:
        ap.error(str(e))
    seeds = int_list(a.seeds, "--seeds")
    horizons = parse_horizons(a.horizons)
    t0 = time.perf_counter()
    rows: list[list[Any]] = []
    report: list[dict[str, Any]] = []
    for ds, path in datasets:
        budget = budgets.get(ds, (a.epochs, a.windows))
        for pred in horizons:
            spec = spec_for_horizon(pred)
            seeds_cell = None
            if camp is None:
                test = _test(path, spec, a.test_windows)
                per_seed = [_records(_trained(path, ds, spec, s, budget, out), test) for s in seeds]
            else:
                found_table, dirs, lines = _from_campaign(camp, ds, pred, seeds)
                for line in lines:
                    print(line)
                if not dirs:
                    print(f"skipped: {ds} at {pred} steps: no seed of {a.seeds} with {' and '.join(MODELS)} "
                          f"finished in campaign {camp.config.name}")
                    continue
                test = _test(path or str(found_table), spec, a.test_windows)
                per_seed = [_records({m: registry.load(d) for m, d in run_dirs.items()}, test)
                            for run_dirs in dirs.values()]
                seeds_cell = f"{','.join(map(str, dirs))} ({len(dirs)} of {len(seeds)})"
            r, e = _rows(ds, pred, per_seed, seeds_cell)
            rows += r
            report += e
    if camp is not None and not rows:
        print(f"nothing scored for the datasets, horizons {a.horizons} and seeds {a.seeds} asked (the skipped "
              f"lines above; `trajkit campaign status {camp.path}`); nothing written; {time.perf_counter() - t0:.0f} s")
        return
    header = ["dataset", "horizon"] + (["seeds"] if camp is not None else []) + [
        "group", "targets (mean over seeds)", "FDE, actual plan", "cv - actual", "goal - actual",
        "no robot - actual"]
    md = markdown.table(header, rows) + "\n"
    trained = ("trained alike" if camp is None else
               f"trained alike, each to convergence in campaign {camp.config.name} ({camp.path})")
    seeds_text = (f"seeds {a.seeds}" if camp is None else
                  "the seeds whose runs of both models finished (column seeds)")
    md += (f"FDE (m) of RRNN-Vel's mean-feedback roll-out with its actual robot plan, and the change in FDE when the "
           f"plan is replaced by a constant-velocity guess (cv), by the goal alone (goal), or when the model has no "
           f"robot input (the ablation, {trained}); mean over {seeds_text} with a 95 % interval over seeds and "
           f"scenes; (n.s.): the interval holds 0, not measurably apart. Positive: the actual plan helps.\n")
    source = "" if camp is None else f"_campaign_{camp.config.name}"
    name = "plan_worth_" + "_".join(ds for ds, _ in datasets) + source + f"_h{'_'.join(map(str, horizons))}"
    write_texts(out, {f"{name}.json": json.dumps(report, indent=2) + "\n", f"{name}.md": md})
    print(md)
    if camp is None:
        print(f"budgets: {json.dumps({k: list(v) for k, v in budgets.items()})} (others {a.epochs} x {a.windows}); "
              f"{time.perf_counter() - t0:.0f} s")
    else:
        print(f"models: campaign {camp.config.name} ({camp.path}); {out / name}.md; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    try:
        main()
    except TrajkitError as e:  # a user's mistake (a missing table, an unknown model): one line, exit 2
        print(f"{Path(__file__).name}: error: {e}", file=sys.stderr)
        sys.exit(2)
