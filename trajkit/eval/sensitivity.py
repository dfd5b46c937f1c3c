"""How far a model's predictions move per metre of change in the robot's plan (issue 22, item 3): the robot's
planned future shifted sideways (perpendicular to its heading at the last observed step) by +-`shift_m`, every
target's predicted final position compared with the prediction under the actual plan. A model that ignores the
plan scores 0; one whose agents move with the robot's plan metre for metre scores 1."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from trajkit.core.progress import progress
from trajkit.eval import metrics
from trajkit.models.base import TrajectoryModel
from trajkit.table.windows import WindowSet


def lateral_shift(batch: Any, shift_m: float) -> torch.Tensor:
    """[B, pred_len, 2] the robot's actual future moved by `shift_m` metres to its left (heading from its last two
    observed positions; +x where it stood still)."""
    obs = batch.obs_len
    head = batch.robot_pos[:, obs - 1] - batch.robot_pos[:, obs - 2]
    norm = torch.linalg.vector_norm(head, dim=-1, keepdim=True)
    head = torch.where(norm > 1e-6, head / norm.clamp(min=1e-6), torch.tensor([1.0, 0.0]))
    left = torch.stack([-head[:, 1], head[:, 0]], dim=-1)
    return batch.robot_pos[:, obs:] + shift_m * left[:, None]


def plan_sensitivity(model: TrajectoryModel, windows: WindowSet, shift_m: float = 1.0, batch_size: int = 64,
                     radii: tuple[float, ...] = metrics.CLOSE_RANGES_M) -> dict[str, Any]:
    """Mean metres of predicted final-position change per metre of sideways plan shift (both sides averaged), over
    the targets of windows whose robot is present at its last two observed steps and through the whole horizon:
    overall and within each of `radii` of the robot at the last observed step; with the target counts. The targets
    are those `evaluate` scores (present at the final predicted step)."""
    moved, dist = [], []
    for batch in progress(windows.batches(batch_size), desc=f"plan sensitivity {model.name}",
                          total=windows.n_batches(batch_size)):
        obs = batch.obs_len
        ok = batch.robot_mask[:, obs - 2 :].all(dim=1)
        if not bool(ok.any()):
            continue
        sel = metrics.scored(batch) & ok[:, None]  # the targets evaluate scores
        with torch.no_grad():
            base = model.predict(batch).mean[:, :, -1]
            per = [(model.predict(batch, lateral_shift(batch, s)).mean[:, :, -1] - base).norm(dim=-1)
                   for s in (shift_m, -shift_m)]
        moved.append(((per[0] + per[1]) / (2 * shift_m))[sel].numpy())
        d = metrics.robot_distance(batch.pos[:, :, obs - 1], batch.robot_pos[:, obs - 1], batch.has_robot)
        dist.append(d[sel].numpy())
    m = np.concatenate(moved) if moved else np.zeros(0)
    d = np.concatenate(dist) if dist else np.zeros(0)
    out: dict[str, Any] = {"shift_m": shift_m, "all": _mean(m), "targets": int(len(m))}
    for r in radii:
        out[f"within {r:g} m"] = _mean(m[d <= r])
        out[f"targets within {r:g} m"] = int((d <= r).sum())
    return out


def _mean(v: np.ndarray) -> float:
    return float(v.mean()) if len(v) else float("nan")
