"""Trajectory metrics in metres, per agent (the protocol is in docs/metrics.md).

Every function takes predictions and ground truth for M agents over P future steps with a presence mask [M, P]
(a target may leave the scene before the horizon ends) and returns one value per agent; NaN where a metric is not
defined for that agent (no present future step; for FDE, absent at the final step). Aggregation (mean over agents)
is done by the caller, so any breakdown (dataset, agent type, close range) is a group-by.
"""

from __future__ import annotations

import torch

from trajkit.models.gaussian import bivariate_nll

CLOSE_RANGES_M = (5.0, 2.0)
"""The close-range radii reported beside the overall figures (issue 11: within 5 m and within 2 m of the vehicle at
the last observed step)."""
CLOSE_RANGE_M = CLOSE_RANGES_M[0]
"""The record flag `close_range`: within this distance of the controlled agent at the last observed step."""


def displacement(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Euclidean distance [..., P] between predicted and true positions [..., P, 2]."""
    return torch.linalg.vector_norm(pred - gt, dim=-1)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last axis of the present entries; NaN where none is present."""
    m = mask.to(values.dtype)
    n = m.sum(dim=-1)
    s = (values * m).nan_to_num(0.0).sum(dim=-1)
    return torch.where(n > 0, s / n.clamp(min=1), torch.full_like(s, float("nan")))


def ade(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Average displacement error [M]: mean distance of the mean prediction over the agent's present future steps."""
    return _masked_mean(displacement(pred, gt), mask)


def fde(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Final displacement error [M]: distance at the last future step; NaN for agents absent there."""
    d = displacement(pred[..., -1, :], gt[..., -1, :])
    return torch.where(mask[..., -1], d, torch.full_like(d, float("nan")))


def nll(params: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood [M] (nats, positions in metres) of the true positions under the per-step
    bivariate Gaussians params [M, P, 5], over present future steps."""
    return _masked_mean(bivariate_nll(params, gt), mask)


def mean_ade(samples: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """ADE [M] averaged over k sampled trajectories [k, M, P, 2]: the expected error of one stochastic roll-out
    (the paper's protocol: each roll-out feeds back draws)."""
    return torch.stack([ade(s, gt, mask) for s in samples]).mean(dim=0)


def mean_fde(samples: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """FDE [M] averaged over k sampled trajectories [k, M, P, 2]."""
    return torch.stack([fde(s, gt, mask) for s in samples]).mean(dim=0)


def min_ade(samples: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Best-of-k ADE [M] from samples [k, M, P, 2]: the smallest ADE of any one sampled trajectory."""
    per = torch.stack([ade(s, gt, mask) for s in samples])
    return per.min(dim=0).values


def min_fde(samples: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Best-of-k FDE [M] from samples [k, M, P, 2]: the smallest final error of any one sample."""
    per = torch.stack([fde(s, gt, mask) for s in samples])
    return per.min(dim=0).values


def robot_distance(pos_last: torch.Tensor, robot_last: torch.Tensor, robot_present: torch.Tensor) -> torch.Tensor:
    """[B, N] distance (m) of each agent to the controlled agent at the last observed step; +inf without one.

    pos_last [B, N, 2], robot_last [B, 2], robot_present [B]."""
    d = displacement(pos_last, robot_last[:, None, :])
    return torch.where(robot_present[:, None], d, torch.full_like(d, float("inf")))
