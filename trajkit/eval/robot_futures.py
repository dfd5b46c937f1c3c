"""The robot future a model is scored with (`--robot-future` of `trajkit evaluate` and `trajkit bench`): the robot's
actual future, or one built from what it knows at the last observed step, to measure how much a model's accuracy
owes to the robot's real plan (docs/metrics.md).

- `actual`: the window's own future of the controlled agent (the default; nothing is replaced);
- `cv`: constant velocity: the robot's last observed velocity (from its last two present observed steps)
  extrapolated from its last observed position;
- `goal`: a straight line at constant speed from its last observed position to its actual position at the end of
  the horizon (the goal is known; the way there is not).

A window keeps its actual future where the replacement is not defined: no robot at the last observed step (no
robot, or one absent there), for `cv` no other present observed step, for `goal` no robot at the final step. The
replaced futures are complete (present at every future step).
"""

from __future__ import annotations

import torch

from trajkit.core.errors import TrajkitError
from trajkit.table.batch import Batch

ROBOT_FUTURES = ("actual", "cv", "goal")
"""The choices of `--robot-future`."""


def check_robot_future(kind: str) -> str:
    """`kind` if it is one of ROBOT_FUTURES, else a TrajkitError listing them."""
    if kind not in ROBOT_FUTURES:
        raise TrajkitError(f"unknown robot future {kind!r}; known: {', '.join(ROBOT_FUTURES)}")
    return kind


def constant_velocity(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """The constant-velocity future [B, pred_len, 2] of each window's robot and where it is defined [B]: robot present
    at the last observed step t and at an earlier observed step s (the latest such), velocity (r_t - r_s) / (t - s)
    per step, future step j at r_t + j * velocity."""
    obs, p = batch.obs_len, batch.pred_len
    rp = batch.robot_pos[:, :obs].double()
    present = batch.robot_mask[:, :obs]
    earlier = torch.full(present.shape[:1], -1, dtype=torch.long, device=present.device)
    if obs > 1:
        steps = torch.arange(obs - 1, device=present.device)
        earlier = torch.where(present[:, : obs - 1], steps, torch.full_like(steps, -1)).amax(dim=1)
    defined = present[:, obs - 1] & (earlier >= 0)
    s = earlier.clamp(min=0)
    last = rp[:, obs - 1]
    gap = (obs - 1 - s).clamp(min=1).to(rp.dtype)[:, None]
    vel = (last - rp[torch.arange(rp.shape[0], device=rp.device), s]) / gap
    j = torch.arange(1, p + 1, dtype=rp.dtype, device=rp.device)[None, :, None]
    return (last[:, None] + j * vel[:, None]).to(batch.robot_pos.dtype), defined


def straight_to_goal(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """The straight-line future [B, pred_len, 2] of each window's robot and where it is defined [B]: from its last
    observed position r_t to its actual position g at the end of the horizon at constant speed, step j at
    r_t + (j / pred_len) (g - r_t); defined where the robot is present at both."""
    obs, p = batch.obs_len, batch.pred_len
    rp = batch.robot_pos.double()
    defined = batch.robot_mask[:, obs - 1] & batch.robot_mask[:, -1]
    start, goal = rp[:, obs - 1], rp[:, -1]
    frac = torch.arange(1, p + 1, dtype=rp.dtype, device=rp.device)[None, :, None] / p
    return (start[:, None] + frac * (goal - start)[:, None]).to(batch.robot_pos.dtype), defined


def robot_future(batch: Batch, kind: str) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The future of `kind` (ROBOT_FUTURES) [B, pred_len, 2] and the windows [B] it replaces; (None, none) for
    `actual`."""
    check_robot_future(kind)
    if kind == "actual":
        return None, torch.zeros(batch.size, dtype=torch.bool, device=batch.robot_mask.device)
    return constant_velocity(batch) if kind == "cv" else straight_to_goal(batch)


def with_robot_future(batch: Batch, kind: str) -> tuple[Batch, torch.Tensor]:
    """The batch whose robot follows the future of `kind` in the windows where it is defined (present at every
    future step there: `Batch.with_robot_future(..., where=...)`), every other window as it is, so no robot is put
    into a window that has none; and which windows [B] were replaced."""
    future, replaced = robot_future(batch, kind)
    if future is None or not bool(replaced.any()):
        return batch, replaced
    return batch.with_robot_future(future, where=replaced), replaced
