"""`trajkit plan-loop`: the planner in closed loop on the herd simulator (issue 13). The robot must cross the herd
to a goal on its far side; each policy drives it there while the simulated herd responds:

- `straight`: drive at the cruise speed straight at the goal (the baseline);
- `plan:<model>`: every `replan_s` seconds, `trajkit plan`'s lattice (turn rate x speed arcs, none faster than the
  cruise speed, `lookahead_s` long: beyond the model's horizon every cow is held at its last predicted position)
  is scored by the model's predicted responses (`trajkit.planning.loop.replan`, the safety radius set to the herd's
  flight zone, each metre of the closest cow inside it costing `safety_weight` metres of progress and, with
  `crowding_weight`, each metre of every cow inside it that much), and the robot drives the cheapest
  arc for `replan_s` seconds (the arc continued past the model's horizon by its own turn rate and speed).

Every policy starts from the same world (same seed, same herd, same noise) and the same observed history (the
robot driving straight for `obs_len` steps), so the episodes differ only by the policy. Per episode: whether and
when the goal was reached, the cow-seconds spent inside the robot's flight zone (the intrusions), the distinct cows
that were intruded on, the closest approach and the planner's time per call. The planner (its settings, candidates
and choice) is `trajkit.planning.loop`; the herd world, the episodes and the report are here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.app.response_eval import model_labels
from trajkit.app.response_starts import HELD_OUT_SEED, history_batch, observed_agents
from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, write_report
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.eval.intervals import t_interval
from trajkit.models.base import TrajectoryModel
from trajkit.planning.loop import CRUISE_MPS, GOAL_RADIUS_M, LoopSettings, replan, straight_path
from trajkit.sim.counterfactual import HerdReplay, follow
from trajkit.sim.world import HerdConfig, make_world
from trajkit.table.schema import GRID_HZ

LOOP_SEED = HELD_OUT_SEED + 5_000
"""Episode m uses seed LOOP_SEED + m: held out from training tables and from eval-response's starts."""


@dataclass
class Episode:
    """What happened: robot positions [T, 2], cow positions [T, N, 2] on the grid, the goal, the figures."""

    policy: str
    robot: np.ndarray
    cows: np.ndarray
    goal: np.ndarray
    figures: dict[str, Any]


def _setup(m: int, s: LoopSettings) -> tuple[HerdReplay, np.ndarray, np.ndarray, HerdConfig]:
    """The world of episode m, the robot's start and the goal: opposite sides of the herd's centroid, so the
    straight line to the goal crosses the herd, each at least `approach_m` from the centre and moved out along the
    line until no cow is within two flight zones of it (a goal amid the herd could not be reached without
    intruding)."""
    cfg = HerdConfig(n_cows=s.cows, duration_s=max(s.max_s, 1.0), seed=LOOP_SEED + m)
    world = HerdReplay(make_world(cfg))
    cows = world.animals()
    centre = cows.mean(axis=0)
    a = np.random.default_rng([cfg.seed, 3]).uniform(0, 2 * math.pi)
    u = np.array([math.cos(a), math.sin(a)])

    def clear(sign: float) -> np.ndarray:
        r = s.approach_m
        while np.hypot(*(cows - (centre + sign * r * u)).T).min() < 2 * cfg.flight_zone_m:
            r += 0.5
        return centre + sign * r * u

    return world, clear(1.0), clear(-1.0), cfg


def _drive(world: HerdReplay, p0: np.ndarray, points: np.ndarray, cows: list, robot: list,
           goal: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """`follow` the points, recording the grid; stop at the first step within GOAL_RADIUS_M of `goal`. Returns the
    end and whether the goal was reached."""
    def at_goal(xy: np.ndarray) -> bool:
        return goal is not None and bool(np.hypot(*(goal - xy)) <= GOAL_RADIUS_M)

    prev = p0
    for prev, animals in follow(world, p0, points, at_goal):
        cows.append(animals)
        robot.append(prev)
    return prev, at_goal(prev)


def run_episode(m: int, policy: str, model: TrajectoryModel | None, s: LoopSettings, obs_len: int, pred_len: int
                ) -> Episode:
    """Episode m under `policy` ("straight", or a plan with `model`)."""
    world, start, goal, cfg = _setup(m, s)
    zone = cfg.flight_zone_m
    weights = s.weights(zone)
    cows: list[np.ndarray] = [world.animals()]
    robot: list[np.ndarray] = [start - (straight_path(start, goal, obs_len)[-1] - start)]  # obs_len steps back
    pos, _ = _drive(world, robot[0], straight_path(robot[0], goal, obs_len), cows, robot)
    per_plan = max(1, round(s.replan_s * GRID_HZ))
    limit = int(round(s.max_s * GRID_HZ))
    params = s.lattice()  # fastest = cruise
    plan_ms: list[float] = []
    reached_at = None
    while (done := len(robot) - obs_len - 1) < limit:
        per_plan = min(per_plan, limit - done)
        if model is None:
            points = straight_path(pos, goal, per_plan)
        else:
            hist_c = np.stack(cows[-obs_len:], axis=1)
            hist_r = np.stack(robot[-obs_len:])
            agents = observed_agents(hist_c, hist_r)
            vel = (hist_r[-1] - hist_r[-2]) * GRID_HZ
            heading = math.atan2(vel[1], vel[0])
            if not len(agents):
                points = straight_path(pos, goal, per_plan)
            else:
                batch = history_batch(hist_c[agents], hist_r, obs_len, pred_len)
                points, ms = replan(model, batch, pos, heading, goal, params, weights, s, per_plan)
                plan_ms.append(ms)
        pos, reached = _drive(world, pos, points, cows, robot, goal)
        if reached:
            reached_at = (len(robot) - obs_len - 1) / GRID_HZ
            break
    driven = np.stack(robot)[obs_len:]  # from the start on
    r = driven[1:]
    c = np.stack(cows)[obs_len + 1:]
    d = np.hypot(*(c - r[:, None]).transpose(2, 0, 1))  # [T, N]
    inside = d < zone
    figures = {"policy": policy, "episode": m, "reached": reached_at is not None,
               "time_to_goal_s": reached_at if reached_at is not None else float("nan"),
               "intrusion_cow_s": float(inside.sum() / GRID_HZ), "cows_intruded": int(inside.any(axis=0).sum()),
               "closest_m": float(d.min()), "path_m": float(np.hypot(*np.diff(driven, axis=0).T).sum()),
               "plan_ms": float(np.mean(plan_ms)) if plan_ms else float("nan")}
    return Episode(policy=policy, robot=np.stack(robot), cows=np.stack(cows), goal=goal, figures=figures)


def episode_figure(episodes: list[Episode], zone: float) -> Any:
    """One episode under each policy: the robot's path, the cows' paths (faint) and final positions with the
    flight zone drawn at the robot's closest approach."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(episodes), figsize=(5.5 * len(episodes), 5.2), squeeze=False)
    for ax, ep in zip(axes[0], episodes, strict=True):
        for k in range(ep.cows.shape[1]):
            ax.plot(ep.cows[:, k, 0], ep.cows[:, k, 1], color="0.6", lw=0.6)
        ax.plot(ep.cows[-1, :, 0], ep.cows[-1, :, 1], "o", color="saddlebrown", ms=3, label="cows (end)")
        ax.plot(ep.robot[:, 0], ep.robot[:, 1], color="tab:blue", lw=2, label="robot", gid="robot")
        ax.plot(*ep.goal, "*", color="gold", mec="black", ms=15, label="goal", gid="goal")
        f = ep.figures
        when = f"in {f['time_to_goal_s']:.1f} s" if f["reached"] else "missed"
        ax.set_title(f"{ep.policy}: {f['intrusion_cow_s']:.1f} cow-s in the {zone:g} m flight zone,\n"
                     f"{f['cows_intruded']} cows, goal {when}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[0][0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def paired_against_straight(df: pd.DataFrame, metric: str = "intrusion_cow_s") -> list[dict[str, Any]]:
    """Each planner's per-episode `metric` minus straight's on the same episode (same world): the mean difference,
    its standard error, a 95 % t interval and the two-sided Wilcoxon signed-rank p-value (None below 5 episodes or
    with no non-zero difference): whether a planner's gain is distinguishable from no difference."""
    from scipy import stats

    base = df[df["policy"] == "straight"].set_index("episode")[metric]
    out = []
    for policy in [p for p in df["policy"].unique() if p != "straight"]:
        d = (df[df["policy"] == policy].set_index("episode")[metric] - base).dropna().to_numpy(float)
        n = len(d)
        se = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
        iv = t_interval(d) if n > 1 and np.isfinite(d).all() else None
        p = float(stats.wilcoxon(d).pvalue) if n >= 5 and np.any(d != 0) else None
        out.append({"policy": policy, "metric": metric, "episodes": n, "mean_diff": float(d.mean()), "se": se,
                    "ci95": [iv.lo, iv.hi] if iv is not None else [float("nan"), float("nan")],
                    "fewer_in": int((d < 0).sum()), "wilcoxon_p": p})
    return out


def run_plan_loop(model_dirs: list[str], episodes: int, out: str | Path, settings: LoopSettings | None = None,
                  precision: str = "float32") -> dict[str, Any]:
    """`trajkit plan-loop`: `straight` and a planner per model, `episodes` episodes each; report.md, report.json
    and episode.png (episode 0 under every policy) written as one unit."""
    s = settings or LoopSettings()
    check_range("episodes", episodes)
    s.check()
    check_writable(out)
    models = model_labels(model_dirs, precision)
    horizons = {(int(m.horizon["obs_len"]), int(m.horizon["pred_len"])) for m in models.values()}
    if len(horizons) > 1:
        raise TrajkitError(f"--model-dir models must share one horizon; got {sorted(horizons)}")
    obs_len, pred_len = horizons.pop() if horizons else (20, 12)
    policies: list[tuple[str, TrajectoryModel | None]] = [("straight", None)]
    policies += [(f"plan:{name}", model) for name, model in models.items()]
    rows, first = [], []
    for m in progress(range(episodes), desc="plan-loop episodes"):
        for name, model in policies:
            ep = run_episode(m, name, model, s, obs_len, pred_len)
            rows.append(ep.figures)
            if m == 0:
                first.append(ep)
    df = pd.DataFrame(rows)
    summary = df.groupby("policy", sort=False).agg(
        episodes=("episode", "size"), reached=("reached", "mean"), time_to_goal_s=("time_to_goal_s", "mean"),
        intrusion_cow_s=("intrusion_cow_s", "mean"), cows_intruded=("cows_intruded", "mean"),
        closest_m=("closest_m", "mean"), path_m=("path_m", "mean"), plan_ms=("plan_ms", "mean")).reset_index()
    cols = list(summary.columns)
    md = (f"# Closed-loop planning on the herd simulator\n\n{episodes} episodes of {s.cows} cows (seeds "
          f"{LOOP_SEED}..{LOOP_SEED + episodes - 1}); the robot starts {s.approach_m:g} m from the herd's centre and "
          f"its goal is as far on the other side; cruise {CRUISE_MPS:g} m/s, re-plan every {s.replan_s:g} s, "
          f"{s.turn_rates}x{s.speeds} lattice"
          + (f" and {s.via_headings} routes via waypoints {s.via_m:g} m away" if s.via_headings else "")
          + f" scored {s.lookahead_s:g} s ahead, cost weights: goal 1, safety "
          f"{s.safety_weight:g}, crowding {s.crowding_weight:g}, disturbance 1; {s.max_s:g} s limit; inference in "
          f"{precision}.\n\n"
          + markdown.table(cols, [[f"{v:.2f}" if isinstance(v, float) else str(v) for v in r]
                                  for r in summary.itertuples(index=False)]) + "\n")
    paired = paired_against_straight(df)
    if paired:
        md += ("\nPaired against `straight` on the same episodes (cow-seconds in the flight zone, planner minus "
               "straight; negative is fewer):\n\n" + markdown.table(
                   ["policy", "mean difference", "95 % interval", "episodes with fewer", "Wilcoxon p"],
                   [[r["policy"], f"{r['mean_diff']:+.1f}",
                     "–" if r["episodes"] < 2 else f"{r['ci95'][0]:+.1f} .. {r['ci95'][1]:+.1f}",
                     f"{r['fewer_in']} of {r['episodes']}",
                     "–" if r["wilcoxon_p"] is None else
                     f"{r['wilcoxon_p']:.3f}" if r["wilcoxon_p"] >= 0.001 else "< 0.001"] for r in paired]) + "\n")
    report = {"settings": s.__dict__, "precision": precision, "paired": paired, "obs_len": obs_len,
              "pred_len": pred_len, "episodes": rows, "summary": summary.to_dict(orient="records"), "markdown": md}
    zone = HerdConfig().flight_zone_m
    fig = episode_figure(first, zone)

    write_report(out, md, report, {"episode.png": fig})
    return report
