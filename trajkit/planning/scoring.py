"""Scoring robot paths by what a trained model predicts the agents around would do (issue 13): every agent's
response to all the paths predicted in ONE batched call (what `predict` over the window repeated once per path
gives; ResponseRNN runs the observed steps the paths share once, `predict_paths`), and a cost per path
(`cost_table`, documented on `CostWeights`): distance left to the goal, intrusion into a safety radius around the
agents' predicted means, and the disturbance the path causes relative to keeping course (`score_paths`).
`trajkit plan` ranks the lattice with it, `plan-loop` re-plans with it, and eval-response's counterfactual metrics
use its one batched prediction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import torch

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.models.base import TrajectoryModel
from trajkit.planning.paths import keep_course, robot_state
from trajkit.table.batch import Batch, repeat_batch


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
    ref = keep_course(robot_state(batch, 0), t_len, float(batch.hz))
    pred = predict_paths(model, batch, np.concatenate([paths, ref[None]], axis=0)[:, :pl], shared)
    mean = pred[..., :2]
    if t_len > pl:
        mean = np.concatenate([mean, np.repeat(mean[:, :, -1:], t_len - pl, axis=2)], axis=2)
    return cost_table(paths, mean[:-1], mean[-1], np.asarray(goal, np.float64), weights, params), pred[:-1]
