"""Trajectory metrics in metres, per agent (the protocol is in docs/metrics.md).

Every function takes predictions and ground truth for M agents over P future steps with a presence mask [M, P]
(a target may leave the scene before the horizon ends) and returns one value per agent; NaN where a metric is not
defined for that agent (no present future step; for FDE, absent at the final step). Aggregation (mean over agents)
is done by the caller, so any breakdown (dataset, agent type, close range) is a group-by. The collision metrics
compare agents of one window with each other, so they take whole windows [B, N, P, 2] and return [B, N].
"""

from __future__ import annotations

import torch

from trajkit.core.ranges import check_range

# the per-agent ADE / FDE / NLL live one layer down, where the training loop's roll-out validation scores with them:
# one copy, re-exported here for the scorers
from trajkit.models.rollout_val import ade, displacement, fde, masked_mean, nll, scored  # noqa: F401

CLOSE_RANGES_M = (5.0, 2.0)
"""The close-range radii reported beside the overall figures (issue 11: within 5 m and within 2 m of the vehicle at
the last observed step)."""
CLOSE_RANGE_M = CLOSE_RANGES_M[0]
"""The record flag `close_range`: within this distance of the controlled agent at the last observed step."""
PERSON_RADIUS_M = 0.1
"""Trajnet++'s person radius (trajnetplusplustools `collision`): two people collide when their centres come within
2 x 0.1 m of each other (Col-I, Col-II)."""
ROBOT_RADIUS_M = 0.5
"""Default of `--robot-radius`: an agent collides with the robot when its centre comes within this distance of the
robot's (the robot's clearance, the agent a point)."""
COLLISION_CHUNK = 1 << 22
"""Pair-steps (windows x agents x others x steps) compared at once by `nearest_approach` (bounded memory)."""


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


def check_robot_radius(radius: float) -> float:
    """`radius` (m) if it is a positive distance, else the one-line TrajkitError of --robot-radius."""
    return check_range("robot_radius", radius)


def robot_distance(pos_last: torch.Tensor, robot_last: torch.Tensor, robot_present: torch.Tensor) -> torch.Tensor:
    """[B, N] distance (m) of each agent to the controlled agent at the last observed step; +inf without one.

    pos_last [B, N, 2], robot_last [B, 2], robot_present [B]."""
    d = displacement(pos_last, robot_last[:, None, :])
    return torch.where(robot_present[:, None], d, torch.full_like(d, float("inf")))


def min_separation(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """[...] smallest distance (m) between two paths a, b [..., P, 2] at the same times, as Trajnet++ samples it: at
    every step where `mask` [..., P] holds and at the midpoint of every pair of consecutive such steps (both paths
    interpolated linearly); +inf where no step is present."""
    inf = torch.full_like(a[..., 0], float("inf"))
    d = torch.where(mask, displacement(a, b), inf)
    mid = displacement(a[..., 1:, :] + a[..., :-1, :], b[..., 1:, :] + b[..., :-1, :]) / 2
    d_mid = torch.where(mask[..., 1:] & mask[..., :-1], mid, inf[..., 1:])
    return torch.cat([d, d_mid], dim=-1).amin(dim=-1)


def nearest_approach(paths: torch.Tensor, others: torch.Tensor, others_mask: torch.Tensor, exclude_self: bool
                     ) -> torch.Tensor:
    """[B, N] smallest `min_separation` (m) of each path paths [B, N, P, 2] from any of the window's other paths
    others [B, M, P, 2], compared where others_mask [B, M, P] holds; with `exclude_self` (M = N, the same agents)
    agent n is not compared with itself. +inf where there is nothing to compare with."""
    b, n, p = paths.shape[:3]
    m = others.shape[1]
    out = torch.full((b, n), float("inf"), dtype=paths.dtype, device=paths.device)
    if m == 0:
        return out
    step = max(1, COLLISION_CHUNK // max(n * m * p, 1))
    for s in range(0, b, step):
        sl = slice(s, s + step)
        mask = others_mask[sl, None].expand(-1, n, -1, -1)  # [b', N, M, P]
        if exclude_self:
            mask = mask & ~torch.eye(n, dtype=torch.bool, device=mask.device)[None, :, :, None]
        out[sl] = min_separation(paths[sl, :, None], others[sl, None], mask).amin(dim=-1)  # over the M others
    return out


def collisions(pred: torch.Tensor, predicted: torch.Tensor, gt: torch.Tensor, gt_mask: torch.Tensor,
               robot: torch.Tensor, robot_mask: torch.Tensor, person_radius: float = PERSON_RADIUS_M,
               robot_radius: float = ROBOT_RADIUS_M) -> dict[str, torch.Tensor]:
    """Per agent [B, N] (1.0 collides, 0.0 does not), of the predicted paths pred [B, N, P, 2] (metres):

    - `col_i` (Trajnet++ Col-I): within 2 x `person_radius` of another agent's predicted path (the agents
      `predicted` [B, N]: every future step of theirs), at the same step or step midpoint;
    - `col_ii` (Col-II): within 2 x `person_radius` of another agent's true path gt [B, N, P, 2], where it is present
      (gt_mask [B, N, P]);
    - `col_robot`: within `robot_radius` of the robot's actual path robot [B, P, 2] where present (robot_mask
      [B, P]); NaN in a window with no present robot step."""
    p = pred.shape[2]
    both = 2.0 * person_radius
    d_i = nearest_approach(pred, pred, predicted[..., None].expand(-1, -1, p), exclude_self=True)
    d_ii = nearest_approach(pred, gt, gt_mask, exclude_self=True)
    d_r = nearest_approach(pred, robot[:, None], robot_mask[:, None], exclude_self=False)
    has = robot_mask.any(dim=-1)[:, None].expand_as(d_r)
    col_r = torch.where(has, (d_r <= robot_radius).to(pred.dtype), torch.full_like(d_r, float("nan")))
    return {"col_i": (d_i <= both).to(pred.dtype), "col_ii": (d_ii <= both).to(pred.dtype), "col_robot": col_r}
