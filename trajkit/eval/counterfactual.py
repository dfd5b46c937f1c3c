"""Counterfactual accuracy of predicted responses (issue 13): for one replayed start, every candidate robot path's
predicted response against the simulated truth of the same herd under that path.

Protocol (docs/metrics.md, "Counterfactual accuracy"), per start and path p, over the start's targets i and the
predicted steps t, with the model's mean roll-out mu (mean feedback: deterministic) and the truth x:
- `cf_ade`, `cf_fde`: mean over i (and t) of |mu_p,i,t - x_p,i,t|, the ordinary ADE/FDE of that path's future.
- disturbance of a path: D_p = mean_i |y_p,i,T - y_ref,i,T| with y the final positions under p and under the
  reference path (keep course), for the truth (`true_disturbance`) and the prediction (`pred_disturbance`); `trajkit
  plan`'s disturbance term is the same distance summed over the agents (the same ranking within a start).
- `response_error`: mean_i |(mu_p - mu_ref) - (x_p - x_ref)| at T, the error in the predicted CHANGE the path causes,
  free of the error both futures share.
Per start, over the paths other than the reference: `spearman`, the rank correlation of predicted and true
disturbance (0 where the prediction does not change with the path: a model that cannot respond cannot rank;
undefined starts whose truth does not change are left out and counted), and `top1`, the share of the paths the
model predicts least disturbing (ties included) that are truly (one of) the least disturbing: 1 for a model that
picks right, and the chance rate for one whose prediction does not change with the path (every path ties).
Disturbances are ranked at RESOLUTION_M.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

from trajkit.core.errors import TrajkitError
from trajkit.models.base import TrajectoryModel
from trajkit.planning.scoring import predict_paths
from trajkit.table.batch import Batch

RESOLUTION_M = 1e-4
"""Disturbances are ranked at this resolution (0.1 mm), so paths that disturb equally (a left and a right turn in a
symmetric scene) tie instead of being ordered by float rounding; a prediction that varies by less across the paths
is constant."""


def predict_means(model: TrajectoryModel, batch: Batch, paths: np.ndarray) -> np.ndarray:
    """Mean-feedback predicted positions [P, A, pred_len, 2] of the one-window `batch`'s targets (slot order)
    under each robot path of `paths` [P, pred_len, 2]: `trajkit plan`'s one batched prediction (`predict_paths`)."""
    return predict_paths(model, batch, paths)[..., :2]


@dataclass
class StartScore:
    """One start's per-path table (`paths`: one row per path) and its ranking figures (None where undefined)."""

    paths: pd.DataFrame
    spearman: float | None
    top1: float | None


def score_start(pred: np.ndarray, truth: np.ndarray, names: list[str], ref: str) -> StartScore:
    """The counterfactual figures of one start from predicted means and truths [P, A, pred_len, 2] (module doc)."""
    if pred.shape != truth.shape:
        raise TrajkitError(f"predictions {pred.shape} and truths {truth.shape} differ in shape")
    if len(names) != pred.shape[0] or ref not in names:
        raise TrajkitError(f"path names {names} do not match {pred.shape[0]} paths with reference {ref!r}")
    r = names.index(ref)
    err = np.hypot(*(pred - truth).transpose(3, 0, 1, 2))  # [P, A, T]
    d_true = np.hypot(*(truth[:, :, -1] - truth[r, :, -1]).transpose(2, 0, 1)).mean(axis=1)
    d_pred = np.hypot(*(pred[:, :, -1] - pred[r, :, -1]).transpose(2, 0, 1)).mean(axis=1)
    change = (pred[:, :, -1] - pred[r, :, -1]) - (truth[:, :, -1] - truth[r, :, -1])
    table = pd.DataFrame({"path": names, "reference": np.arange(len(names)) == r,
                          "cf_ade": err.mean(axis=(1, 2)), "cf_fde": err[:, :, -1].mean(axis=1),
                          "true_disturbance": d_true, "pred_disturbance": d_pred,
                          "response_error": np.hypot(*change.transpose(2, 0, 1)).mean(axis=1)})
    others = [i for i in range(len(names)) if i != r]
    rho: float | None = None
    top1: float | None = None
    q_true, q_pred = np.round(d_true[others] / RESOLUTION_M), np.round(d_pred[others] / RESOLUTION_M)
    if len(others) >= 2 and np.ptp(q_true) > 0:
        rho = 0.0 if np.ptp(q_pred) == 0 else float(spearmanr(q_pred, q_true).statistic)
        picked = q_pred == q_pred.min()
        top1 = float((q_true[picked] == q_true.min()).mean())
    return StartScore(paths=table, spearman=rho, top1=top1)


def summarise_starts(model: str, scores: list[StartScore]) -> dict[str, float | int | str]:
    """One row per model: the per-path figures averaged over the starts and the non-reference paths (the keep-course
    reference's disturbance is 0 by construction), and the ranking figures averaged over the starts where they are
    defined."""
    if not scores:
        raise TrajkitError(f"{model}: no starts to summarise")
    rows = pd.concat([s.paths.assign(start=i) for i, s in enumerate(scores)], ignore_index=True)
    moved = rows[~rows["reference"]]
    rhos = [s.spearman for s in scores if s.spearman is not None]
    tops = [s.top1 for s in scores if s.top1 is not None]
    return {"model": model, "starts": len(scores), "cf_ade": float(moved["cf_ade"].mean()),
            "cf_fde": float(moved["cf_fde"].mean()),
            "response_error": float(moved["response_error"].mean()) if len(moved) else 0.0,
            "true_disturbance": float(moved["true_disturbance"].mean()) if len(moved) else 0.0,
            "pred_disturbance": float(moved["pred_disturbance"].mean()) if len(moved) else 0.0,
            "spearman": float(np.mean(rhos)) if rhos else float("nan"), "ranked_starts": len(rhos),
            "top1": float(np.mean(tops)) if tops else float("nan")}
