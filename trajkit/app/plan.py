"""`trajkit plan`: choose a robot path by what a trained model predicts the agents around would do (issue 13).

The planner asks the question of `trajkit respond` for many paths at once: the lattice of constant turn rate x speed
arcs from the robot's last observed position and heading (`trajkit.planning.lattice`), ranked by the cost of each
path under the agents' predicted responses (`trajkit.planning.scoring`). Window selection, the robot's state and the
drawing are `trajkit respond`'s (`trajkit.eval.respond`, `respond_figure`), imported here.

Flow of `run_plan`: the goal and the output folder are checked -> the window of the scene nearest the asked time
(`respond.load_scenario`) -> the lattice -> one prediction over P + 1 copies of the window (the lattice and the
keep-course reference) -> the ranked table -> plan.png and plan.json written as one unit (`core.io.publish_files`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, publish_files
from trajkit.eval.respond import Response, Scenario, load_scenario
from trajkit.planning.lattice import MIN_SPEED, arcs, lattice, start_heading
from trajkit.planning.scoring import CostWeights, score_paths

OUTPUT_FILES = ("plan.png", "plan.json")
"""What `run_plan` publishes, the JSON (the main file) last."""

TOP_N = 5
"""Candidates drawn in the figure and printed in the Markdown table."""


def parse_goal(text: str) -> np.ndarray:
    """`X,Y` in world metres -> [2]; anything else is a TrajkitError."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        xy = np.array([float(p) for p in parts])
    except ValueError:
        raise TrajkitError(f"--goal must be X,Y in metres (two numbers and a comma), got {text!r}") from None
    if not np.isfinite(xy).all():
        raise TrajkitError(f"--goal must be finite, got {text!r}")
    return xy


@dataclass
class Plan:
    """A ranked lattice: the scenario, the paths [P, pred_len, 2] and their (turn rate, speed) [P, 2], the goal,
    the weights, the ranked `table` and the targets' predicted Gaussians `pred` [P, A, pred_len, 5]."""

    scenario: Scenario
    paths: np.ndarray
    params: np.ndarray
    goal: np.ndarray
    weights: CostWeights
    table: pd.DataFrame
    pred: np.ndarray


def make_plan(sc: Scenario, goal: np.ndarray, weights: CostWeights, turn_rates: int = 8, speeds: int = 8,
              max_turn_deg_s: float = 60.0, max_speed: float | None = None) -> Plan:
    """The lattice of the scenario's robot state (heading toward the goal where the robot does not move), ranked;
    no faster than `max_speed`, by default the robot's own top speed in its track (`Scenario.robot_top_speed`)."""
    r = sc.robot
    cap = max_speed if max_speed is not None else sc.robot_top_speed
    to_goal = math.atan2(goal[1] - r.position[1], goal[0] - r.position[0])
    params = lattice(turn_rates, speeds, max_turn_deg_s, max(r.speed, MIN_SPEED), cap)  # (lattice_paths' arcs)
    paths = arcs(np.asarray(r.position, np.float64), start_heading(r.velocity, to_goal), params, sc.batch.pred_len,
                 1.0 / sc.hz)
    table, pred = score_paths(sc.model, sc.batch, paths, goal, weights, params)
    return Plan(scenario=sc, paths=paths, params=params, goal=goal, weights=weights, table=table, pred=pred)


def _name(row: Any) -> str:
    """A candidate's label: its rank, turn rate and speed."""
    return f"#{int(row.rank)}: {row.turn_rate_deg_s:+.0f} deg/s, {row.speed_m_s:.2f} m/s"


def plan_figure(plan: Plan, top: int = TOP_N) -> Any:
    """respond's figure (`respond_figure.response_figure`) of the `top` cheapest paths with their predicted means,
    over every candidate path drawn faint (gid `candidates`), the goal (a star, gid `goal`) and the safety radius
    around the agents' last observed positions (dotted); the best path first (blue)."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    from trajkit.eval.respond_figure import response_figure

    sc = plan.scenario
    rows = list(plan.table.head(top).itertuples())
    idx = [int(r.path) for r in rows]
    names = [_name(r) for r in rows]
    g = plan.pred[idx]
    resp = Response(scenario=sc, paths={n: plan.paths[i] for n, i in zip(names, idx, strict=True)},
                    mean=g[..., :2], sigma=g[..., 2:4], rho=g[..., 4], samples=None, k=0, seed=0)
    fig = response_figure(resp)
    ax = fig.axes[0]
    now = sc.robot.position
    segs = [np.vstack([now[None], p]) for p in plan.paths]
    lc = LineCollection(segs, colors=[(0.5, 0.5, 0.5, 0.25)], linewidths=0.7, zorder=1.6)
    lc.set_gid("candidates")
    ax.add_collection(lc, autolim=False)
    (star,) = ax.plot([plan.goal[0]], [plan.goal[1]], "*", color="gold", mec="black", ms=16, zorder=9, gid="goal",
                      label="goal")
    legend = ax.get_legend()
    if legend is not None:  # respond's legend, with the goal and the candidates added
        handles, labels = list(legend.legend_handles), [t.get_text() for t in legend.get_texts()]
        grey = Line2D([], [], color=(0.5, 0.5, 0.5, 0.5), lw=0.7)
        ax.legend(handles=[*handles, grey, star], labels=[*labels, f"all {len(plan.paths)} candidates", "goal"],
                  loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    obs = sc.batch.obs_len
    pos = sc.batch.pos[0, :, obs - 1].double().numpy()
    for slot in sc.targets:
        c = safety_circle(pos[slot], plan.weights.safety_m)
        ax.add_patch(c)
    lo = np.minimum([ax.get_xlim()[0], ax.get_ylim()[0]], plan.goal - 1.0)
    hi = np.maximum([ax.get_xlim()[1], ax.get_ylim()[1]], plan.goal + 1.0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(f"{sc.model.display_name}: plan toward ({plan.goal[0]:.1f}, {plan.goal[1]:.1f}) m, best {top} of "
                 f"{len(plan.paths)} paths, {sc.dataset}/{sc.scene}, t = {sc.t_last:.2f} s\n(the predicted means "
                 f"under each of the best paths in its colour; grey: every candidate; dotted: the "
                 f"{plan.weights.safety_m:g} m safety radius)", fontsize=9)
    return fig


def safety_circle(centre: np.ndarray, radius: float) -> Any:
    """A dotted circle of `radius` metres (the safety radius around an agent)."""
    from matplotlib.patches import Circle

    c = Circle(tuple(centre), radius, fill=False, ls=":", lw=0.8, edgecolor="0.4", zorder=2)
    c.set_gid("safety")
    return c


def plan_json(plan: Plan) -> dict[str, Any]:
    """The JSON record: the window, the goal, the weights, the ranked paths (cost terms and robot path) and the best."""
    sc = plan.scenario
    b = sc.batch

    def xy(a: np.ndarray) -> list[list[float]]:
        return [[round(float(v), 6) for v in q] for q in a]

    def clean(v: Any) -> Any:
        f = float(v)
        return None if not math.isfinite(f) else round(f, 6)

    ranked = []
    for row in plan.table.itertuples():
        rec = {"rank": int(row.rank), "path": int(row.path), "turn_rate_deg_s": clean(row.turn_rate_deg_s),
               "speed_m_s": clean(row.speed_m_s), "cost": clean(row.cost),
               "goal_distance_m": clean(row.goal_distance_m), "min_distance_m": clean(row.min_distance_m),
               "intrusion_m": clean(row.intrusion_m),
               "disturbance_m": clean(row.disturbance_m), "robot_path": xy(plan.paths[int(row.path)])}
        ranked.append(rec)
    return {
        "model": sc.model.name, "display_name": sc.model.display_name, "precision": sc.model.precision,
        "reads_robot_plan": bool(getattr(sc.model, "reads_robot_plan", False)),
        "dataset": sc.dataset, "scene": sc.scene, "asked_t_s": sc.asked_t, "last_observed_t_s": sc.t_last,
        "start_frame": int(b.start_frame[0]), "obs_len": b.obs_len, "pred_len": b.pred_len, "hz": sc.hz,
        "goal": [float(v) for v in plan.goal], "weights": asdict(plan.weights),
        "robot": {"agent_id": sc.robot_id, "position": xy(sc.robot.position[None])[0],
                  "velocity": None if sc.robot.velocity is None else xy(sc.robot.velocity[None])[0]},
        "agents": sc.agent_ids, "best": ranked[0], "ranked": ranked,
    }


def plan_markdown(plan: Plan, top: int = TOP_N) -> str:
    """The Markdown `trajkit plan` prints: the window and the `top` cheapest paths with their cost terms."""
    sc = plan.scenario
    head = (f"{sc.model.display_name} on {sc.dataset}/{sc.scene}: last observed step t = {sc.t_last:.2f} s (asked "
            f"{sc.asked_t:g} s); {len(sc.targets)} agents; robot at ({sc.robot.position[0]:.2f}, "
            f"{sc.robot.position[1]:.2f}) m, {sc.robot.speed:.2f} m/s; goal ({plan.goal[0]:g}, {plan.goal[1]:g}) m; "
            f"{len(plan.paths)} candidate paths at {plan.params[:, 1].min():.2f}-{plan.params[:, 1].max():.2f} m/s"
            + ("" if sc.robot_top_speed is None else f" (the robot's top speed in its track: "
               f"{sc.robot_top_speed:.2f} m/s)")
            + ("" if sc.model.precision == "float32" else f"; inference in {sc.model.precision}"))
    rows = [[int(r.rank), f"{r.turn_rate_deg_s:+.1f}", f"{r.speed_m_s:.2f}", r.cost, r.goal_distance_m,
             r.min_distance_m, r.disturbance_m] for r in plan.table.head(top).itertuples()]
    table = markdown.table(["rank", "turn rate (deg/s)", "speed (m/s)", "cost", "to goal (m)",
                            "min distance to agents (m)", "disturbance (m)"], rows,
                           align=["---:", "---:", "---:", "---:", "---:", "---:", "---:"])
    lines = [head, "", table]
    if not getattr(sc.model, "reads_robot_plan", False):
        lines.append(f"{sc.model.display_name} ignores the robot's plan: its predictions (and the disturbance) are "
                     "the same for every path\n")
    return "\n".join(lines)


def write_plan(plan: Plan, fig: Any, out: str | Path) -> Path:
    """Publish plan.png and plan.json into `out` as one unit (`core.io.publish_files`)."""

    def build(stage: Path) -> None:
        fig.savefig(stage / "plan.png", format="png", dpi=150, bbox_inches="tight")
        (stage / "plan.json").write_text(json.dumps(plan_json(plan), indent=1, allow_nan=False) + "\n")

    return publish_files(out, [Path(f) for f in OUTPUT_FILES], build)


def run_plan(model_dir: str | Path, data: str | Path, scene: str, at: float, goal: str, out: str | Path,
             turn_rates: int = 8, speeds: int = 8, max_turn_deg_s: float = 60.0, safety_m: float = 1.5,
             precision: str = "float32", max_speed: float | None = None) -> str:
    """`trajkit plan`: everything checked before anything is written; returns the Markdown table of the top 5."""
    out = check_writable(out)
    xy = parse_goal(goal)
    weights = CostWeights(safety_m=safety_m)
    weights.check()
    lattice(turn_rates, speeds, max_turn_deg_s, max_speed=max_speed)  # bad lattice settings: before any loading
    sc = load_scenario(model_dir, data, scene, at, [], precision)
    plan = make_plan(sc, xy, weights, turn_rates, speeds, max_turn_deg_s, max_speed)
    fig = plan_figure(plan)
    write_plan(plan, fig, out)
    return plan_markdown(plan) + f"\nwritten: {out}/{', '.join(OUTPUT_FILES)}"
