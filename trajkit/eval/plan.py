"""`trajkit plan`: choose a robot path by what a trained model predicts the agents around would do (issue 13).

The planner asks the question of `trajkit respond` for many paths at once: a lattice of constant turn rate x speed
arcs from the robot's last observed position and heading (`candidate_paths`), every agent's response to all of them
predicted in ONE batched call (what `predict` over the window repeated once per path gives; ResponseRNN runs the
observed steps the paths share once, `predict_paths`), and a cost per path
(`cost_table`, documented on `CostWeights`): distance left to the goal, intrusion into a safety radius around the
agents' predicted means, and the disturbance the path causes relative to keeping course. Window selection, the
robot's state and the drawing are `trajkit respond`'s (`trajkit.eval.respond`, `respond_figure`), imported here.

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
import torch

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, publish_files
from trajkit.core.ranges import check_range
from trajkit.eval.respond import Response, Scenario, _robot_state, load_scenario
from trajkit.eval.respond_paths import RobotState, family_path
from trajkit.models.base import TrajectoryModel
from trajkit.table.batch import Batch, repeat_batch

OUTPUT_FILES = ("plan.png", "plan.json")
"""What `run_plan` publishes, the JSON (the main file) last."""

MIN_SPEED = 0.5
"""m/s: the lattice's reference speed is the robot's observed speed, but at least this (a stopped robot still gets
paths that move)."""

SPEED_RANGE = (0.25, 1.5)
"""Smallest and largest speed factor of the lattice (times the reference speed)."""

TOP_N = 5
"""Candidates drawn in the figure and printed in the Markdown table."""


@dataclass(frozen=True)
class CostWeights:
    """The cost of a path, in metres-equivalent, lower is better:

    `goal * goal_distance + safety * intrusion + crowding * crowding_m + disturbance * disturbance_m`, where

    - `goal_distance` is the distance (m) from the path's final position to the goal (the progress term);
    - `intrusion = max(0, safety_m - min_distance)`, `min_distance` being the smallest predicted distance, over the
      future steps and the agents, between the robot path and an agent's predicted mean at the same step (so a path
      that keeps every agent's prediction `safety_m` away costs nothing here; each metre inside costs `safety`);
    - `crowding_m` is the same hinge summed over the agents, each at its own closest predicted distance: every agent
      the path comes within `safety_m` of counts, not only the closest (0 by default; `trajkit plan-loop` uses it
      for a herd, where a flight zone holds several animals at once);
    - `disturbance_m` is the sum over the agents of the distance between their predicted final position under this
      path and under the robot's keep-course path (its last observed velocity held): how much the path makes the
      agents change what they would have done. A model that ignores the robot's plan gives 0 for every path.
    """

    goal: float = 1.0
    safety: float = 10.0
    disturbance: float = 1.0
    safety_m: float = 1.5
    crowding: float = 0.0

    def check(self) -> None:
        """Refuse negative or non-finite weights and a non-positive radius (a TrajkitError)."""
        for k, v in asdict(self).items():
            if not math.isfinite(v) or v < 0:
                raise TrajkitError(f"cost weight {k} must be a finite number >= 0, got {v}")
        check_range("safety_m", self.safety_m)


def lattice(turn_rates: int = 8, speeds: int = 8, max_turn_deg_s: float = 60.0, ref_speed: float = 1.0,
            max_speed: float | None = None) -> np.ndarray:
    """The (turn rate rad/s, speed m/s) of each lattice path, [turn_rates * speeds, 2], turn rate major: turn rates
    evenly spaced in [-max, +max] (one count: 0), speeds evenly spaced from `ref_speed` times SPEED_RANGE's first
    factor to its last, the top capped at `max_speed` (the robot's own top speed; one count: `ref_speed`, capped)."""
    check_range("turn_rates", turn_rates)
    check_range("speeds", speeds)
    check_range("max_turn_deg", max_turn_deg_s)
    if max_speed is not None:
        check_range("max_speed", max_speed)
    w = math.radians(max_turn_deg_s)
    omegas = np.linspace(-w, w, turn_rates) if turn_rates > 1 else np.zeros(1)
    top = ref_speed * SPEED_RANGE[1] if max_speed is None else min(ref_speed * SPEED_RANGE[1], max_speed)
    low = min(ref_speed * SPEED_RANGE[0], top)
    v = np.linspace(low, top, speeds) if speeds > 1 else np.full(1, min(ref_speed, top))
    om, vv = np.meshgrid(omegas, v, indexing="ij")
    return np.stack([om.reshape(-1), vv.reshape(-1)], axis=1)


def arcs(p0: np.ndarray, heading: float, params: np.ndarray, pred_len: int, dt: float) -> np.ndarray:
    """Constant turn rate and speed arcs [P, pred_len, 2] from `p0` at `heading` (rad, counter-clockwise from +x),
    one per row (omega rad/s, v m/s) of `params`, in closed form (exact whatever the step; straight where omega
    is 0), positions at t = dt, 2 dt, ..., pred_len dt."""
    t = np.arange(1, pred_len + 1, dtype=np.float64) * dt
    om, v = params[:, :1].astype(np.float64), params[:, 1:].astype(np.float64)
    th = heading + om * t
    small = np.abs(om) < 1e-9
    safe = np.where(small, 1.0, om)
    x = np.where(small, v * t * math.cos(heading), v / safe * (np.sin(th) - math.sin(heading)))
    y = np.where(small, v * t * math.sin(heading), -v / safe * (np.cos(th) - math.cos(heading)))
    return np.stack([p0[0] + x, p0[1] + y], axis=-1)


def candidate_paths(last_pos: np.ndarray, last_vel: np.ndarray | None, pred_len: int, dt: float,
                    turn_rates: int = 8, speeds: int = 8, max_turn_deg_s: float = 60.0,
                    heading: float | None = None, max_speed: float | None = None) -> np.ndarray:
    """The planning lattice [turn_rates * speeds, pred_len, 2] (metres): constant-curvature arcs (`lattice`, `arcs`)
    from the robot's last observed position, starting along its last observed velocity; the reference speed is
    its speed, at least MIN_SPEED. Where the velocity is unknown or under 5 cm/s the heading is `heading` (rad; the
    planner passes the direction of the goal), else +x. No path is faster than `max_speed` (m/s) where given."""
    p0 = np.asarray(last_pos, np.float64)
    speed = float(np.hypot(*last_vel)) if last_vel is not None else 0.0
    if speed >= 0.05:
        heading = math.atan2(float(last_vel[1]), float(last_vel[0]))
    elif heading is None:
        heading = 0.0
    params = lattice(turn_rates, speeds, max_turn_deg_s, max(speed, MIN_SPEED), max_speed)
    return arcs(p0, heading, params, pred_len, dt)


def keep_course(robot: RobotState, pred_len: int, hz: float) -> np.ndarray:
    """The disturbance reference [pred_len, 2]: the last observed velocity held (respond's `keep`), or holding the
    position where the velocity is unknown (respond's `stop`)."""
    return family_path("keep" if robot.velocity is not None else "stop", robot, pred_len, hz, 0.0)


def predict_paths(model: TrajectoryModel, batch: Batch, paths: np.ndarray, shared: bool = True) -> np.ndarray:
    """The predicted Gaussians [P, A, pred_len, 5] (mu_x, mu_y, sigma_x, sigma_y, rho) of the one-window `batch`'s
    targets (in slot order) under each robot path of `paths` [P, pred_len, 2]: what ONE `predict` call over the
    observed window repeated P times gives. A model with `predict_branches` (ResponseRNN) computes it with the
    observed steps the paths share run once (`shared`; False: the repeated call itself, the baseline of
    bench/plan_latency.py); the same numbers to float rounding (tests/test_plan_latency_paths.py)."""
    obs = batch.observed()
    future = torch.from_numpy(np.ascontiguousarray(paths, dtype=np.float32))
    branches = getattr(model, "predict_branches", None) if shared else None
    with torch.no_grad():
        if branches is not None:
            params = branches(obs, future).params
        else:
            params = model.predict(repeat_batch(obs, len(paths)), robot_future=future).params
    targets = np.flatnonzero(batch.target[0].numpy())
    return params[:, targets].detach().cpu().double().numpy()


def cost_table(paths: np.ndarray, mean: np.ndarray, ref_mean: np.ndarray, goal: np.ndarray,
               weights: CostWeights, params: np.ndarray | None = None) -> pd.DataFrame:
    """The cost terms of each path (`CostWeights`) from its predicted means `mean` [P, A, pred_len, 2] and the
    keep-course prediction `ref_mean` [A, pred_len, 2]; rows sorted by cost, best first (ties by path index), with
    `rank` (1 = best) and `path` (the index into `paths`); `turn_rate_deg_s`, `speed_m_s` where `params` is given."""
    p_n, a_n = mean.shape[:2]
    goal_d = np.hypot(*(paths[:, -1] - goal[None]).T)
    if a_n:
        gap = np.hypot(*(mean - paths[:, None]).transpose(3, 0, 1, 2))  # [P, A, pred_len]
        closest = gap.min(axis=2)  # [P, A]
        min_d = closest.min(axis=1)
        crowd = np.maximum(0.0, weights.safety_m - closest).sum(axis=1)
        disturb = np.hypot(*(mean[:, :, -1] - ref_mean[None, :, -1]).transpose(2, 0, 1)).sum(axis=1)
    else:
        min_d, disturb, crowd = np.full(p_n, np.inf), np.zeros(p_n), np.zeros(p_n)
    intrusion = np.maximum(0.0, weights.safety_m - min_d)
    cost = (weights.goal * goal_d + weights.safety * intrusion + weights.crowding * crowd
            + weights.disturbance * disturb)
    df = pd.DataFrame({"path": np.arange(p_n), "cost": cost, "goal_distance_m": goal_d,
                       "min_distance_m": np.where(np.isfinite(min_d), min_d, np.nan), "intrusion_m": intrusion,
                       "crowding_m": crowd, "disturbance_m": disturb})
    if params is not None:
        df.insert(1, "turn_rate_deg_s", np.degrees(params[:, 0]))
        df.insert(2, "speed_m_s", params[:, 1])
    df = df.sort_values(["cost", "path"], kind="stable").reset_index(drop=True)
    df.insert(0, "rank", np.arange(1, p_n + 1))
    return df


def score_paths(model: TrajectoryModel, batch: Batch, paths: np.ndarray, goal: np.ndarray | tuple[float, float],
                weights: CostWeights | None = None, params: np.ndarray | None = None, shared: bool = True
                ) -> tuple[pd.DataFrame, np.ndarray]:
    """Rank the robot paths `paths` [P, T, 2] in the one-window `batch` toward `goal` (x, y metres): one batched
    prediction over P + 1 copies of the window (the paths' first pred_len steps and the keep-course reference,
    appended last; `predict_paths`, `shared` as there), then `cost_table`. Paths longer than the model's horizon
    (T > pred_len: a planning look-ahead) are scored over all T steps with every agent held at its last predicted
    position after the horizon. Returns the table (best first) and the predicted Gaussians [P, A, pred_len, 5]."""
    weights = weights or CostWeights()
    weights.check()
    pl, t_len = batch.pred_len, paths.shape[1]
    if t_len < pl:
        raise TrajkitError(f"robot paths of {t_len} steps are shorter than the model's horizon of {pl}")
    ref = keep_course(_robot_state(batch, 0), t_len, float(batch.hz))
    pred = predict_paths(model, batch, np.concatenate([paths, ref[None]], axis=0)[:, :pl], shared)
    mean = pred[..., :2]
    if t_len > pl:
        mean = np.concatenate([mean, np.repeat(mean[:, :, -1:], t_len - pl, axis=2)], axis=2)
    return cost_table(paths, mean[:-1], mean[-1], np.asarray(goal, np.float64), weights, params), pred[:-1]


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

    @property
    def best(self) -> int:
        """Index into `paths` of the cheapest path."""
        return int(self.table["path"].iloc[0])


def make_plan(sc: Scenario, goal: np.ndarray, weights: CostWeights, turn_rates: int = 8, speeds: int = 8,
              max_turn_deg_s: float = 60.0, max_speed: float | None = None) -> Plan:
    """The lattice of the scenario's robot state (heading toward the goal where the robot does not move), ranked;
    no faster than `max_speed`, by default the robot's own top speed in its track (`Scenario.robot_top_speed`)."""
    r = sc.robot
    cap = max_speed if max_speed is not None else sc.robot_top_speed
    to_goal = math.atan2(goal[1] - r.position[1], goal[0] - r.position[0])
    paths = candidate_paths(r.position, r.velocity, sc.batch.pred_len, 1.0 / sc.hz, turn_rates, speeds,
                            max_turn_deg_s, heading=to_goal, max_speed=cap)
    params = lattice(turn_rates, speeds, max_turn_deg_s, max(r.speed, MIN_SPEED), cap)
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
