"""Shared motion helpers for models: filling absent observed steps, and the velocity unit of a training set."""

from __future__ import annotations

import torch


def fill_observed(pos: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Fill absent steps of observed tracks [..., T, 2] from the nearest earlier present step (the first present
    step before it), using only the given steps, so no value is taken from outside them."""
    t = pos.shape[-2]
    idx = torch.arange(t, device=pos.device).expand(mask.shape)
    last = torch.where(mask, idx, torch.full_like(idx, -1)).cummax(dim=-1).values
    first = torch.where(mask, idx, torch.full_like(idx, t)).min(dim=-1, keepdim=True).values.clamp(max=t - 1)
    src = torch.where(last >= 0, last, first.expand_as(last))
    return torch.gather(pos, -2, src.unsqueeze(-1).expand(*src.shape, 2))


def displacement_scale(train: object, max_windows: int = 4000, seed: int = 0) -> list[float]:
    """Per-axis RMS (metres) of the observed per-step displacements of targets in (up to `max_windows` of) the
    training windows: the unit models use for velocities, since the table's position std (whole-scene extent) is
    far larger than one grid step."""
    import numpy as np

    sub = train.limit(max_windows, seed=seed)
    parts = []
    for batch in sub.batches(512):
        obs = batch.obs_len
        m = batch.mask[:, :, :obs]
        both = m[..., 1:] & m[..., :-1] & batch.target[..., None]
        d = batch.pos[:, :, 1:obs] - batch.pos[:, :, : obs - 1]
        parts.append(d[both].cpu().numpy())
    d = np.concatenate(parts) if parts else np.zeros((0, 2))
    rms = np.sqrt((d**2).mean(axis=0)) if len(d) else np.ones(2)
    return [float(max(s, 1e-3)) for s in rms]


NEAR_FIELD_M = 5.0
"""Offsets shorter than this (metres) set the units of ResponseRNN's fitted edge inputs: the range of responses."""


def edge_offset_scale(train: object, max_windows: int = 2000, seed: int = 0, near_m: float = NEAR_FIELD_M
                      ) -> tuple[list[float], list[float]]:
    """The RMS (metres, one for both axes) of the near-field offsets a spatial edge of ResponseRNN reads (those
    shorter than `near_m`, where responses happen; all of them where none is), in (up to `max_windows` of) the
    training windows' observed steps: (from each target to every other present agent, from each target to the
    robot's next position R^{t+1}); the units of `edge_scale = "fitted"`, where the table's position std (the scene's
    extent) would make a metre of robot plan a few hundredths of an input unit."""
    import numpy as np

    sub = train.limit(max_windows, seed=seed)
    agents, robot = [], []
    for batch in sub.batches(256):
        obs = batch.obs_len
        pos, m = batch.pos[:, :, :obs], batch.mask[:, :, :obs] & batch.target[..., None]  # [B, N, T, 2], [B, N, T]
        pair = m[:, :, None] & batch.mask[:, None, :, :obs]
        pair &= ~torch.eye(pos.shape[1], dtype=torch.bool)[None, :, :, None]
        agents.append((pos[:, None] - pos[:, :, None])[pair].cpu().numpy())
        r_next, r_ok = batch.robot_pos[:, 1 : obs + 1], batch.robot_mask[:, 1 : obs + 1]
        robot.append((r_next[:, None] - pos)[m & r_ok[:, None]].cpu().numpy())

    def rms(parts: list) -> list[float]:
        d = np.concatenate(parts) if parts else np.zeros((0, 2))
        near = d[np.hypot(d[:, 0], d[:, 1]) <= near_m]
        d = near if len(near) else d
        v = float(np.sqrt((d**2).mean())) if len(d) else 1.0  # one for both axes: a narrow scene's short axis
        return [max(v, 1e-3)] * 2  # would otherwise blow its inputs up

    return rms(agents), rms(robot) if any(len(r) for r in robot) else rms(agents)
