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
