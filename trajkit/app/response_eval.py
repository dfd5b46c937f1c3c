"""`trajkit eval-response` and `trajkit simulate herd-truth`: trained models' predicted responses to robot paths
against the simulator's counterfactual truth (issue 13; metrics in trajkit.eval.counterfactual, replay in
trajkit.sim.counterfactual).

For each held-out start (a herd world of its own seed, run until the robot nears the herd) the same herd is
re-simulated under N robot paths: the robot's own plan (`actual`), the built-in families of `trajkit respond`
(keep course: the reference; left, right, stop, faster, slower) and seeded random constant-curvature arcs; every
model predicts every path from the same observed history, and is scored against each path's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, publish_files, write_report
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.eval.counterfactual import StartScore, predict_means, score_start, summarise_starts
from trajkit.eval.plan import SPEED_RANGE, arcs
from trajkit.eval.respond import load_model
from trajkit.eval.respond_paths import RobotState, family_path
from trajkit.models import pretrained
from trajkit.models.base import TrajectoryModel
from trajkit.sim.counterfactual import (
    SENSE_RADIUS_M,
    AnalyticWorld,
    Start,
    branch,
    find_start,
    herd_start,
    scenario_config,
    truth_tracks,
    world_tracks,
)
from trajkit.sim.planted import PlantedConfig, PlantedWorld, planted_config, planted_start
from trajkit.sim.routes import check_routes
from trajkit.sim.scenes import make_batch
from trajkit.sim.world import HerdConfig
from trajkit.table.batch import TYPE_INDEX, Batch
from trajkit.table.schema import GRID_HZ, write_table
from trajkit.table.stages import StageSettings, build_table

FAMILY_ORDER = ("keep", "actual", "left", "right", "stop", "faster", "slower")
"""Paths tried first, in this order (keep course is the reference); random arcs fill the rest."""

REFERENCE = "keep"

TURN_DEG = 45.0
"""Heading change of the `left` / `right` families over the horizon."""

HELD_OUT_SEED = 10_000
"""Start m uses seed HELD_OUT_SEED + m: never a seed of a training table made with `simulate herd-truth`."""


@dataclass(frozen=True)
class CfScenario:
    """A named world for counterfactual starts: herd settings (its robot on `routes`), the planted world
    (trajkit.sim.planted), or the analytic world (`gain`)."""

    name: str
    about: str
    herd: HerdConfig | None = None
    gain: float = 0.0
    planted: PlantedConfig | None = None
    routes: str = "waypoints"


SCENARIOS: dict[str, CfScenario] = {
    "herd": CfScenario("herd", "40 cows, the default response model", HerdConfig(n_cows=40, duration_s=120.0)),
    "herd-small": CfScenario("herd-small", "20 cows, the default response model", HerdConfig(n_cows=20,
                                                                                              duration_s=120.0)),
    "herd-none": CfScenario("herd-none", "40 cows that ignore the robot: the truth does not change with the path",
                            HerdConfig(n_cows=40, duration_s=120.0, response="none")),
    "herd-manoeuvres": CfScenario("herd-manoeuvres", "40 cows, the default response model, the robot on random "
                                  "manoeuvres", HerdConfig(n_cows=40, duration_s=120.0), routes="manoeuvres"),
    "analytic": CfScenario("analytic", "5 agents moving by 0.5 x the robot's displacement (closed form)", gain=0.5),
    "planted": CfScenario("planted", "4 agents pushed away from the robot's next position within 3 m at 1 m/s "
                          "per metre inside, the robot on random manoeuvres", planted=PlantedConfig()),
}


def scenario(name: str) -> CfScenario:
    """The scenario `name`, or a TrajkitError listing the known ones."""
    if name not in SCENARIOS:
        raise TrajkitError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def make_start(sc: CfScenario, m: int, obs_len: int, pred_len: int) -> Start:
    """Held-out start m of the scenario (seed HELD_OUT_SEED + m)."""
    seed = HELD_OUT_SEED + m
    if sc.herd is not None:
        return herd_start(scenario_config(sc.herd, seed), obs_len, pred_len, routes=sc.routes)
    if sc.planted is not None:
        return planted_start(planted_config(sc.planted, seed), obs_len, pred_len)
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-math.pi, math.pi)
    vel = 1.0 * np.array([math.cos(heading), math.sin(heading)])
    world = AnalyticWorld(rng.uniform(-4, 4, (5, 2)), -vel * 3.0, vel, sc.gain)
    return find_start(world, obs_len, pred_len, seed, near_m=1e9, min_s=obs_len / GRID_HZ, max_s=60.0)


def start_paths(start: Start, n: int, pred_len: int) -> dict[str, np.ndarray]:
    """`n` robot paths [pred_len, 2] from the start's robot state: FAMILY_ORDER first, then seeded random arcs."""
    check_range("n_paths", n)
    vel = (start.robot[-1] - start.robot[-2]) * GRID_HZ
    state = RobotState(position=start.robot[-1], velocity=vel, recorded=start.actual)
    out = {name: family_path(name, state, pred_len, GRID_HZ, TURN_DEG) for name in FAMILY_ORDER[:n]}
    extra = n - len(out)
    if extra > 0:
        rng = np.random.default_rng([start.seed, 11])
        speed = max(float(np.hypot(*vel)), 0.5)
        params = np.column_stack([np.radians(rng.uniform(-60, 60, extra)),
                                  speed * rng.uniform(*SPEED_RANGE, extra)])
        for k, path in enumerate(arcs(start.robot[-1], math.atan2(vel[1], vel[0]), params, pred_len, 1 / GRID_HZ)):
            out[f"arc{k}"] = path
    return out


def history_batch(animals: np.ndarray, robot: np.ndarray, obs_len: int, pred_len: int,
                  robot_future: np.ndarray | None = None) -> Batch:
    """The one-window Batch a model observes, built as the truth tables' windows are: the animals' history
    [A, obs_len, 2] present at the steps they were within SENSE_RADIUS_M of the robot, type cow, targets by the
    table's rule; the robot's history [obs_len, 2] and its future [pred_len, 2] (held at its last position where
    not given)."""
    near = np.hypot(*(animals - robot[None]).transpose(2, 0, 1)) <= SENSE_RADIUS_M
    pos = np.zeros((1, len(animals), obs_len + pred_len, 2))
    mask = np.zeros((1, len(animals), obs_len + pred_len), bool)
    pos[0, :, :obs_len] = animals * near[..., None]
    mask[0, :, :obs_len] = near
    future = np.repeat(robot[-1:], pred_len, axis=0) if robot_future is None else robot_future
    types = np.full((1, len(animals)), TYPE_INDEX["cow"])
    return make_batch(pos, mask, types, np.concatenate([robot, future])[None], np.ones((1, obs_len + pred_len), bool),
                      obs_len, pred_len)


def observed_agents(animals: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """Indices of the animals [N, obs_len, 2] within SENSE_RADIUS_M of the robot [obs_len, 2] at any observed step:
    the agents a window of the truth table holds."""
    return np.flatnonzero((np.hypot(*(animals - robot[None]).transpose(2, 0, 1)) <= SENSE_RADIUS_M).any(axis=1))


def start_batch(start: Start, agents: np.ndarray, obs_len: int, pred_len: int) -> Batch:
    """`history_batch` of the start's chosen animals, with the robot's actual future."""
    return history_batch(start.animals[agents], start.robot, obs_len, pred_len, start.actual)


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


def check_training_seeds(seeds: int, first_seed: int) -> None:
    """Refuse a seed range a truth table cannot have: none, negative, or reaching the held-out starts' seeds."""
    check_range("seeds", seeds)
    check_range("first_seed", first_seed)
    if first_seed + seeds > HELD_OUT_SEED:
        raise TrajkitError(f"training seeds must stay below {HELD_OUT_SEED} (the held-out starts' seeds)")


def publish_truth(out: Path, frames: list[pd.DataFrame], meta: dict[str, Any], name: str) -> Path:
    """The tracks `frames` through the shared table stages (folds by time within each scene), published as
    OUT/`name` with `meta` in the table's metadata."""
    table = build_table(pd.concat(frames, ignore_index=True), StageSettings(), {**meta,
                                                                               "sense_radius_m": SENSE_RADIUS_M})

    def build(stage: Path) -> None:
        write_table(table, stage / name)

    publish_files(out, [Path(name)], build)
    return out / name


def write_truth_table(out: str | Path, n_cows: int, seeds: int, duration_s: float, first_seed: int = 0,
                      response: str | None = None, routes: str = "waypoints") -> Path:
    """`trajkit simulate herd-truth`: the simulator's ground truth of `seeds` worlds (seeds first_seed.., each a
    scene with its own random robot route: a waypoint loop or, `routes` = "manoeuvres", random stops, turns and
    speed changes) as one canonical table, OUT/herd_truth.parquet (folds by time within each scene), the training
    data of the models `eval-response` judges."""
    check_training_seeds(seeds, first_seed)
    check_routes(routes)
    out = check_writable(out)
    base = HerdConfig(n_cows=n_cows, duration_s=duration_s)
    if response is not None:
        base = replace(base, response=response)
    frames = [truth_tracks(scenario_config(base, s), routes=routes)
              for s in progress(range(first_seed, first_seed + seeds), desc="simulate herd truth")]
    meta = {"source": "trajkit simulate herd-truth", "cows": n_cows, "seeds": seeds, "first_seed": first_seed,
            "duration_s": duration_s, "response": base.response}
    if routes != "waypoints":  # the waypoint tables' metadata stay as they were
        meta["routes"] = routes
    return publish_truth(out, frames, meta, "herd_truth.parquet")


def write_planted_table(out: str | Path, seeds: int, duration_s: float, first_seed: int = 0,
                        base: PlantedConfig | None = None) -> Path:
    """`trajkit simulate planted-truth`: the ground truth of `seeds` planted worlds (trajkit.sim.planted; seeds
    first_seed.., each a scene) as one canonical table, OUT/planted_truth.parquet: the training data of the models
    `eval-response --scenario planted` judges."""
    check_training_seeds(seeds, first_seed)
    base = replace(base or SCENARIOS["planted"].planted or PlantedConfig(), duration_s=duration_s)
    base.check()
    out = check_writable(out)
    frames = [world_tracks(PlantedWorld(planted_config(base, s)), duration_s, "planted_truth", f"seed{s}")
              for s in progress(range(first_seed, first_seed + seeds), desc="simulate planted truth")]
    meta = {"source": "trajkit simulate planted-truth", "agents": base.n_agents, "seeds": seeds,
            "first_seed": first_seed, "duration_s": duration_s, "radius_m": base.radius_m, "gain": base.gain}
    return publish_truth(out, frames, meta, "planted_truth.parquet")
