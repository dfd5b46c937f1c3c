"""`trajkit campaign report CAMPAIGN.toml --out DIR` (issue 24 item 4): a training campaign's finished runs as
Markdown tables and learning-curve figures, re-measured with the converged models.

DIR holds results.md (and results.json, the same numbers): per dataset and horizon one row per finished run (its
test ADE/FDE under the paper protocol and with the means fed back, minADE/minFDE, NLL, collisions) with a line per
run (steps, windows, wall time, how it stopped, the epoch kept, the commit); per model the mean over its seeds with
a 95 % Student t interval; the robot ablation (each model against its `_norobot` twin, paired by seed); the runs not
finished yet; and per dataset `curves_<dataset>.png` (trajkit.eval.curves) of every run with a training log. DIR is
built beside itself and renamed into place, so it appears whole or not at all (an existing report is replaced).
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

from trajkit.app.campaign import FAILED_FILE, Campaign, Run, load_campaign, run_record, run_state, runner_lock
from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_dir, json_safe
from trajkit.eval import curves
from trajkit.eval.intervals import Interval, seed_interval
from trajkit.models.training import LOG_FILE

REPORT_FILE = "results.md"
JSON_FILE = "results.json"
TWIN_SUFFIX = "_norobot"  # a model's ablation without the robot input (rrnn_vel -> rrnn_vel_norobot)

ERRORS = (("ade", "ADE"), ("fde", "FDE"), ("ade_mean_fb", "ADE fb"), ("fde_mean_fb", "FDE fb"),
          ("min_ade", "minADE"), ("min_fde", "minFDE"), ("nll", "NLL"))
"""The test row's error columns, in table order, and their headers."""
COLLISIONS = {"col_i": "Col-I %", "col_ii": "Col-II %", "col_robot": "robot col. %"}
SEED_METRICS = ("ade", "fde", "ade_mean_fb", "fde_mean_fb")  # summarised over seeds
ABLATION_METRICS = ("ade_mean_fb", "fde_mean_fb", "ade", "fde")  # paired twin - model differences
APART = "not measurably apart"
NO_INTERVAL = "1 seed, no interval"
NONE_FINISHED = "no finished runs yet"


def report(path: str | Path, out: str | Path) -> str:
    """`trajkit campaign report`: write results.md, results.json and one learning-curve PNG per dataset into `out`
    as one unit (replacing a previous report there). Returns a one-line summary."""
    camp = load_campaign(path)
    out = Path(out)
    check_out(camp, out)
    lock = runner_lock(camp.out)
    states = {r.id: run_state(camp, r, lock) for r in camp.runs}
    finished = [(r, rec) for r in camp.runs if (rec := run_record(camp, r)) is not None]  # done: run.json written
    datasets = list(dict.fromkeys(r.dataset for r in camp.runs))
    order = model_order(camp)
    with atomic_dir(out) as stage:
        stage.mkdir()
        figures: dict[str, tuple[str | None, list[curves.Run], list[str]]] = {}
        for ds in datasets:
            logged, unreadable = learning_curves(camp, ds, states, order)
            name = None
            if logged:
                name = f"curves_{re.sub(r'[^A-Za-z0-9_.-]+', '_', ds)}.png"
                curves.plot_runs(logged, stage / name, title=f"{ds}: learning curves (campaign {camp.config.name})")
            figures[ds] = (name, logged, unreadable)
        md, data = results(camp, states, finished, figures, order)
        (stage / JSON_FILE).write_text(json.dumps(json_safe(data), indent=1) + "\n")
        (stage / REPORT_FILE).write_text(md)
    n_fig = sum(f[0] is not None for f in figures.values())
    return (f"wrote {out}: {REPORT_FILE} and {JSON_FILE} ({len(finished)} of {len(camp.runs)} runs finished), "
            f"{n_fig} learning-curve figure(s)\n")


def check_out(camp: Campaign, out: Path) -> None:
    """Refuse an --out that the report's replace-whole would destroy: the campaign's state or file (or a folder
    above them), a file, or a folder with files that is not a previous report."""
    o = out.resolve()
    for keep in (camp.out.resolve(), camp.path.resolve(), *([camp.results.resolve()] if camp.results else [])):
        if o == keep or o in keep.parents:
            raise TrajkitError(f"--out {out}: the report replaces its folder whole, and {keep} (the campaign's "
                               "state or file) is in it; give another folder")
    if o.exists() and not o.is_dir():
        raise TrajkitError(f"--out {out}: exists and is not a folder")
    if o.is_dir() and any(o.iterdir()) and not (o / REPORT_FILE).is_file():
        raise TrajkitError(f"--out {out}: a folder with files that is not a campaign report (no {REPORT_FILE}); "
                           "the report replaces its folder whole, so give a new folder or a previous report's")


def model_order(camp: Campaign) -> dict[str, int]:
    """Each model's rank in the campaign file's order (tables and figures list models so)."""
    return {m: i for i, m in enumerate(dict.fromkeys(r.model for r in camp.runs))}


def learning_curves(camp: Campaign, dataset: str, states: dict[str, str], order: dict[str, int]
                    ) -> tuple[list[curves.Run], list[str]]:
    """The training logs of `dataset`'s runs, finished or not (labelled model, horizon and seed, with the state of
    one not done; models in `order`), and the ids of runs whose log cannot be read (one being written)."""
    logged, unreadable = [], []
    for r in sorted(camp.runs, key=lambda r: (r.horizon, order[r.model], r.seed)):
        folder = camp.model_dir(r)
        if r.dataset != dataset or not (folder / LOG_FILE).is_file():
            continue
        try:
            (run,) = curves.find_runs([folder])
        except TrajkitError:
            unreadable.append(r.id)
            continue
        state = states[r.id]
        run.label = f"{r.model} h{r.horizon} s{r.seed}" + ("" if state == "done" else f" ({state})")
        logged.append(run)
    return logged, unreadable


def results(camp: Campaign, states: dict[str, str], finished: list[tuple[Run, dict[str, Any]]],
            figures: dict[str, tuple[str | None, list[curves.Run], list[str]]], order: dict[str, int]
            ) -> tuple[str, dict[str, Any]]:
    """results.md and the results.json object: the head (counts, what the columns mean), then per dataset its
    figure, per horizon its table, run lines, seed summary and robot ablation, then the curves' summary."""
    counts = Counter(states.values())
    left = left_line(camp, counts)
    md = [f"# Campaign {camp.config.name}: results\n",
          f"Campaign file {camp.path}, {camp.where}: {len(finished)} of {len(camp.runs)} runs finished"
          + ("" if finished else f" ({NONE_FINISHED})") + f". {left}\n",
          f"Test split, metres: ADE/FDE the paper protocol (a generative model's mean over k = {camp.config.k} "
          "sampled roll-outs, a deterministic model's one prediction), fb the roll-out that feeds back the means, "
          "minADE/minFDE the best of k, NLL (nats) of the mean-feedback roll-out, collisions % of targets "
          "(mean-feedback roll-out; Col-I / Col-II Trajnet++, robot: its actual future). Seed summaries and the "
          "robot ablation: mean over seeds with a 95 % Student t interval over the per-seed test values.\n"]
    data: dict[str, Any] = {"campaign": camp.config.name, "file": str(camp.path), "state": str(camp.out),
                            "results": str(camp.results) if camp.results else None,
                            "runs": len(camp.runs), "finished": len(finished),
                            "states": dict(sorted(counts.items())),
                            "not_finished": left, "k": camp.config.k, "datasets": []}
    for ds, (fig, logged, unreadable) in figures.items():
        md.append(f"## {ds}\n")
        ds_data: dict[str, Any] = {"dataset": ds, "figure": fig, "horizons": []}
        mine = [(r, rec) for r, rec in finished if r.dataset == ds]
        if not mine:
            md.append(f"{ds}: {NONE_FINISHED}.\n")
        for h in sorted({r.horizon for r, _ in mine}):
            group = sorted(((r, rec) for r, rec in mine if r.horizon == h), key=lambda x: (order[x[0].model],
                                                                                            x[0].seed))
            text, g_data = horizon_section(ds, h, group)
            md.append(text)
            ds_data["horizons"].append(g_data)
        if fig is not None:
            md += [f"### Learning curves, {ds}\n", f"![learning curves, {ds}]({fig})\n",
                   curves.summary_markdown(logged)]
        else:
            md.append(f"No learning curves for {ds}: none of its runs has a training log yet (a fitted model has "
                      "none).\n")
        if unreadable:
            md.append(f"Training log not readable (being written?), left out of the figure: {', '.join(unreadable)}.\n")
        data["datasets"].append(ds_data)
    return "\n".join(md), data


def left_line(camp: Campaign, n: Counter[str]) -> str:
    """The one line on the runs not finished yet (`n`: the runs per state): how many are left, running, failed,
    resumable or not started."""
    if n["done"] == len(camp.runs):
        return f"All {len(camp.runs)} runs finished."
    return (f"Not finished yet: {len(camp.runs) - n['done']} of {len(camp.runs)} runs left ({n['running']} running, "
            f"{n['failed']} failed: RUN/{FAILED_FILE}, {n['stopped']} stopped and resumable, {n['left']} not "
            "started).")


def horizon_section(dataset: str, horizon: int, group: list[tuple[Run, dict[str, Any]]]) -> tuple[str, dict]:
    """One dataset and horizon: the table of its finished runs, a line per run, the seed summary and the robot
    ablation, as Markdown and as a results.json object."""
    obs = group[0][1].get("obs", "?")
    cols = [c for c in COLLISIONS if any(c in rec.get("test", {}) for _, rec in group)]
    rows = [[r.model, r.seed, *(fmt(rec.get("test", {}).get(k)) for k, _ in ERRORS),
             *(fmt(rec.get("test", {}).get(c), percent=True) for c in cols)] for r, rec in group]
    table = markdown.table(["model", "seed", *(h for _, h in ERRORS), *(COLLISIONS[c] for c in cols)], rows,
                           align=["---", "---:"] + ["---:"] * (len(ERRORS) + len(cols)), fmt=str)
    lines = [run_line(r, rec) for r, rec in group]
    seeds = seed_summaries(group)
    ablation = ablations(group)
    md = [f"### {dataset}, {horizon} predicted steps ({obs} observed)\n", table, *(f"- {ln}" for ln in lines), ""]
    md += ["Over seeds (mean [95 % t interval]):\n", markdown.table(
        ["model", "seeds", *(dict(ERRORS)[m] for m in SEED_METRICS)],
        [[s["model"], s["seeds_text"], *(s["cells"][m] for m in SEED_METRICS)] for s in seeds],
        align=["---", "---"] + ["---:"] * len(SEED_METRICS), fmt=str)]
    if ablation:
        md += ["Robot ablation (the `_norobot` twin minus the model, paired by seed, metres: positive, the model with "
               "the robot input is better):\n", markdown.table(
                   ["model", "ablation", "paired seeds", *(f"Δ {dict(ERRORS)[m]}" for m in ABLATION_METRICS)],
                   [[a["model"], a["twin"], a["seeds_text"], *(a["cells"][m] for m in ABLATION_METRICS)]
                    for a in ablation], align=["---", "---", "---"] + ["---:"] * len(ABLATION_METRICS), fmt=str)]
    runs = [{**{k: rec.get(k) for k in ("id", "model", "seed", "tier", "fold", "epochs", "steps", "windows_seen",
                                        "wall_s", "converged", "stopped", "best_epoch", "select",
                                        "best_select_value", "commit")},
             "test": rec.get("test", {}), "line": ln} for (_, rec), ln in zip(group, lines, strict=True)]
    for s in seeds:
        del s["cells"]
    for a in ablation:
        del a["cells"]
    return "\n".join(md), {"horizon": horizon, "obs": obs, "runs": runs, "seed_summaries": seeds,
                           "ablations": ablation}


def fmt(v: Any, percent: bool = False) -> str:
    """A test figure as a cell: three decimals (a collision rate as a percentage to one), '–' where missing."""
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
        return "–"
    return f"{100 * v:.1f}" if percent else markdown.cell(float(v))


def run_line(run: Run, rec: dict[str, Any]) -> str:
    """`MODEL seed S: N optimiser steps, W windows, H h wall time, how it stopped, the epoch kept, commit C`."""
    conv = rec.get("converged")
    how = "fitted (no optimiser)" if conv is None else "converged" if conv else "stopped at max epochs"
    kept = ""
    if rec.get("best_epoch") is not None:
        v = rec.get("best_select_value")
        kept = f", kept epoch {rec['best_epoch']} by {rec.get('select')} = {fmt(v)}"
    return (f"{run.model} seed {run.seed}: {int(rec.get('steps') or 0):,} optimiser steps, "
            f"{int(rec.get('windows_seen') or 0):,} windows, {float(rec.get('wall_s') or 0) / 3600:.2f} h wall "
            f"time, {how}{kept}, commit {rec.get('commit') or '?'}")


def finite(values: list[Any]) -> list[float]:
    """The finite numbers among `values` (a missing or NaN figure is left out)."""
    return [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]


def interval_json(iv: Interval) -> dict[str, Any]:
    """An interval as results.json holds it."""
    return {"mean": iv.mean, "lo": iv.lo, "hi": iv.hi, "seeds": iv.seeds, "level": iv.level}


def seed_summaries(group: list[tuple[Run, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per model of one dataset and horizon: its finished seeds and, per SEED_METRICS, the mean with a 95 % t
    interval over them (2 or more seeds) or the one seed's value."""
    out = []
    for model in dict.fromkeys(r.model for r, _ in group):
        recs = [(r.seed, rec.get("test", {})) for r, rec in group if r.model == model]
        seeds = [s for s, _ in recs]
        s_data: dict[str, Any] = {"model": model, "seeds": seeds, "metrics": {}, "cells": {},
                                  "seeds_text": (f"{len(seeds)} ({', '.join(map(str, seeds))})" if len(seeds) > 1
                                                 else f"seed {seeds[0]}: {NO_INTERVAL}")}
        for m in SEED_METRICS:
            iv = seed_interval([t.get(m) for _, t in recs])
            if iv is None:
                s_data["metrics"][m], s_data["cells"][m] = None, "–"
            elif iv.seeds >= 2:
                s_data["metrics"][m], s_data["cells"][m] = interval_json(iv), iv.text()
            else:
                s_data["metrics"][m] = {"value": iv.mean, "seeds": 1, "note": NO_INTERVAL}
                s_data["cells"][m] = fmt(iv.mean) + ("" if len(seeds) == 1 else f" ({NO_INTERVAL})")
        out.append(s_data)
    return out


def verdict(iv: Interval, model: str) -> str:
    """What a twin-minus-model interval says: not measurably apart (it holds 0), else which is better."""
    return APART if iv.holds(0.0) else f"{model} better" if iv.mean > 0 else "the ablation better"


def ablations(group: list[tuple[Run, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per model whose `_norobot` twin finished at the same dataset, horizon and some of its seeds: the paired
    per-seed difference twin - model of ABLATION_METRICS, with a 95 % t interval and its verdict."""
    by = {(r.model, r.seed): rec.get("test", {}) for r, rec in group}
    out = []
    for model in dict.fromkeys(r.model for r, _ in group):
        twin = model + TWIN_SUFFIX
        seeds = sorted(s for m, s in by if m == model and (twin, s) in by)
        if model.endswith(TWIN_SUFFIX) or not seeds:
            continue
        a: dict[str, Any] = {"model": model, "twin": twin, "seeds": seeds, "metrics": {}, "cells": {},
                             "seeds_text": f"{len(seeds)} ({', '.join(map(str, seeds))})"}
        for m in ABLATION_METRICS:
            pairs = [(by[(model, s)].get(m), by[(twin, s)].get(m)) for s in seeds]
            diffs = [float(t) - float(b) for b, t in pairs if len(finite([b, t])) == 2]  # both seeds scored
            iv = seed_interval(diffs)
            if iv is None:
                a["metrics"][m], a["cells"][m] = None, "–"
            elif iv.seeds >= 2:
                a["metrics"][m] = {**interval_json(iv), "per_seed": diffs, "verdict": verdict(iv, model)}
                a["cells"][m] = f"{iv.text('{:+.3f}')}: {verdict(iv, model)}"
            else:
                a["metrics"][m] = {"per_seed": diffs, "mean": iv.mean, "seeds": 1, "verdict": NO_INTERVAL}
                a["cells"][m] = f"{iv.mean:+.3f} ({NO_INTERVAL})"
        out.append(a)
    return out
