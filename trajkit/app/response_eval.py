"""`trajkit eval-response`: trained models' predicted responses to robot paths against the simulator's
counterfactual truth (issue 13; the scenarios, starts and paths in trajkit.app.response_starts, metrics in
trajkit.eval.counterfactual, replay in trajkit.sim.counterfactual).

For each held-out start the same herd is re-simulated under N robot paths (`response_starts.start_paths`); every
model predicts every path from the same observed history, and is scored against each path's truth; the report
(report.md, report.json, disturbance.png) is one row per model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.app.response_starts import (
    HELD_OUT_SEED,
    REFERENCE,
    CfScenario,
    make_start,
    observed_agents,
    scenario,
    start_batch,
    start_paths,
)
from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, write_report
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.eval.counterfactual import StartScore, predict_means, score_start, summarise_starts
from trajkit.eval.respond import load_model
from trajkit.models import pretrained
from trajkit.models.base import TrajectoryModel
from trajkit.sim.counterfactual import branch


def evaluate_starts(models: dict[str, TrajectoryModel], sc: CfScenario, n_paths: int, n_starts: int,
                    obs_len: int, pred_len: int
                    ) -> tuple[list[dict[str, Any]], dict[str, list[StartScore]], list[dict[str, Any]]]:
    """Every model on every start: the summary rows (one per model), the per-start scores and, per start tried, its
    seed, t0 and agent count (or why it was skipped: a robot that never neared the herd, no target)."""
    scores: dict[str, list[StartScore]] = {name: [] for name in models}
    meta: list[dict[str, Any]] = []
    for m in progress(range(n_starts), desc=f"eval-response {sc.name}"):
        try:
            start = make_start(sc, m, obs_len, pred_len)
        except TrajkitError as e:  # this seed's robot never came close: record it, go on
            meta.append({"seed": HELD_OUT_SEED + m, "skipped": str(e)})
            continue
        agents = (np.arange(len(start.animals)) if sc.herd is None and sc.planted is None
                  else observed_agents(start.animals, start.robot))
        batch = start_batch(start, agents, obs_len, pred_len) if len(agents) else None
        keep = np.flatnonzero(batch.target[0].numpy()) if batch is not None else np.zeros(0, int)
        if not len(keep):
            meta.append({"seed": start.seed, "skipped": "no target within the sense radius"})
            continue
        paths = start_paths(start, n_paths, pred_len)
        names = list(paths)
        stacked = np.stack([paths[n] for n in names])
        truth = branch(start, stacked)[:, agents[keep]]
        meta.append({"seed": start.seed, "t0_s": start.t0_s, "agents": int(len(agents)), "targets": int(len(keep))})
        for name, model in models.items():
            pred = predict_means(model, batch, stacked)
            scores[name].append(score_start(pred, truth, names, REFERENCE))
    if not any(scores.values()):
        raise TrajkitError(f"scenario {sc.name}: none of the {n_starts} starts could be scored ({meta[-1]['skipped']})")
    return [summarise_starts(name, s) for name, s in scores.items()], scores, meta


COLUMNS = [("model", "Model"), ("cf_ade", "CF ADE m"), ("cf_fde", "CF FDE m"), ("true_disturbance", "true D mm"),
           ("pred_disturbance", "predicted D mm"), ("response_error", "response error mm"),
           ("spearman", "rank corr."), ("top1", "least-disturbing right"), ("ranked_starts", "ranked starts")]


MM_COLUMNS = ("true_disturbance", "pred_disturbance", "response_error")
"""Shown in millimetres: over a 0.5-1.3 s horizon a path changes a grazing herd's future by millimetres to cm."""


def report_markdown(rows: list[dict[str, Any]], sc: CfScenario, n_paths: int, meta: list[dict[str, Any]],
                    horizon: int) -> str:
    """The Markdown report: what was run and one row per model."""
    def fmt(v: Any, key: str) -> str:
        if not isinstance(v, float):
            return str(v)
        if not np.isfinite(v):
            return "-"
        return f"{1000 * v:.2f}" if key in MM_COLUMNS else f"{v:.3f}"

    scored = [m for m in meta if "skipped" not in m]
    skipped = f" ({len(meta) - len(scored)} more skipped: see report.json)" if len(scored) < len(meta) else ""
    head = (f"# Counterfactual accuracy: scenario `{sc.name}` ({sc.about})\n\n{len(scored)} held-out starts scored "
            f"(seeds {meta[0]['seed']}..{meta[-1]['seed']}){skipped}, {n_paths} robot paths each, {horizon} predicted "
            "steps at 15 Hz; reference path: keep course. Definitions: docs/metrics.md, 'Counterfactual accuracy'.\n\n")
    table = markdown.table([c[1] for c in COLUMNS], [[fmt(r[c[0]], c[0]) for c in COLUMNS] for r in rows])
    return head + table + "\n"


def model_labels(model_dirs: list[str], precision: str = "float32") -> dict[str, TrajectoryModel]:
    """The models of `model_dirs` (trained folders, pretrained names, or models that need no weights:
    trajkit.models.pretrained), each loaded once (predicting in `precision`), labelled by name (with the folder
    where two share one); one loaded by name without weights takes the horizon of the others when they share one."""
    trained = {d: load_model(d, precision) for d in model_dirs if pretrained.resolve(d).kind != "by_name"}
    shared = {(int(m.horizon["obs_len"]), int(m.horizon["pred_len"])) for m in trained.values()}
    horizon = next(iter(shared)) if len(shared) == 1 else None
    models: dict[str, TrajectoryModel] = {}
    for d in model_dirs:
        model = trained.get(d) or load_model(d, precision, horizon)
        label = f"{model.name} ({Path(d).name})" if model.name in {m.name for m in models.values()} else model.name
        models[label] = model
    return models


def run_eval_response(model_dirs: list[str], scenario_name: str, n_paths: int, n_starts: int, out: str | Path,
                      precision: str = "float32") -> dict[str, Any]:
    """`trajkit eval-response`: load the models (one horizon for all), evaluate, publish report.md, report.json
    and disturbance.png in `out` as one unit; return the report."""
    check_range("n_starts", n_starts)
    check_range("n_paths", n_paths)
    sc = scenario(scenario_name)
    check_writable(out)
    models = model_labels(model_dirs, precision)
    horizons = {(int(m.horizon["obs_len"]), int(m.horizon["pred_len"])) for m in models.values()}
    if len(horizons) != 1:
        raise TrajkitError(f"--model-dir models must share one horizon (observed, predicted); got {sorted(horizons)}")
    obs_len, pred_len = horizons.pop()
    rows, scores, meta = evaluate_starts(models, sc, n_paths, n_starts, obs_len, pred_len)
    md = report_markdown(rows, sc, n_paths, meta, pred_len)
    if precision != "float32":
        md += f"\nInference precision: {precision} (`--precision`).\n"
    per_path = {name: [s.paths.to_dict(orient="records") for s in sc_list] for name, sc_list in scores.items()}
    report = {"scenario": sc.name, "about": sc.about, "paths": n_paths, "starts": meta, "obs_len": obs_len,
              "pred_len": pred_len, "precision": precision, "models": rows, "per_start": per_path, "markdown": md}
    fig = disturbance_figure(scores, sc, pred_len)

    write_report(out, md, report, {"disturbance.png": fig})
    return report


def disturbance_figure(scores: dict[str, list[StartScore]], sc: CfScenario, pred_len: int) -> Any:
    """Predicted against true disturbance (mm), one point per start and non-reference path, one panel per model,
    each on its own predicted scale (a model can rank the paths right while predicting changes a hundred times too
    small); the mean rank correlation in each title. A model that cannot respond lies on 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(scores), figsize=(3.6 * len(scores), 3.7), squeeze=False)
    for ax, (name, sl) in zip(axes[0], scores.items(), strict=True):
        rows = [s.paths[~s.paths["reference"]] for s in sl]
        rhos = [s.spearman for s in sl if s.spearman is not None]
        if rows:
            both = pd.concat(rows)
            ax.scatter(1000 * both["true_disturbance"], 1000 * both["pred_disturbance"], s=9, alpha=0.6,
                       gid="paths")
            top = float(1000 * both["pred_disturbance"].max())
            ax.set_ylim(0, top * 1.1 if top > 0 else 1.0)
        rho = f"rank corr. {np.mean(rhos):.2f}" if rhos else "no ranking"
        ax.set_title(f"{name}: {rho}", fontsize=9)
        ax.set_xlabel("true disturbance (mm)")
        ax.set_xlim(left=0)
    axes[0][0].set_ylabel("predicted disturbance (mm, own scale)")
    fig.suptitle(f"Disturbance each robot path causes (mean final-position change against keep course), scenario "
                 f"{sc.name}, {pred_len} steps", fontsize=9)
    fig.tight_layout()
    return fig
