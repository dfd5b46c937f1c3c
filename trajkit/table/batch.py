"""The batch object every model consumes: padded windows with masks, agent types and the robot's path as fields.

Positions are world-frame metres; models standardise internally with the statistics they were trained with
(kept in the model and saved with it). Time index 0..obs_len-1 is observed, obs_len..T-1 is the future.
A model may read the future only of `robot_pos` (the controlled agent's known plan), never of `pos`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from trajkit.core.errors import TrajkitError
from trajkit.table.schema import AGENT_TYPES, GRID_HZ

TYPE_INDEX = {name: i for i, name in enumerate(AGENT_TYPES)}
"""Agent-type id used in `Batch.types`: the position of the type in schema.AGENT_TYPES."""

TARGET_MIN_OBS_FRACTION = 0.5
"""A prediction target is present at the last observed step and in at least this fraction of observed steps."""


def min_target_steps(obs_len: int) -> int:
    """Observed steps an agent must be present in to be a prediction target (the paper's 50 % rule)."""
    return math.ceil(TARGET_MIN_OBS_FRACTION * obs_len)


def target_rule(n_observed: Any, present_last: Any, obs_len: int) -> Any:
    """The one target rule, on numpy arrays or tensors alike: present at the last observed step and in at least
    `min_target_steps(obs_len)` of the observed steps (`n_observed`: count of observed steps present)."""
    return (n_observed >= min_target_steps(obs_len)) & present_last


def choose_controlled(wid: np.ndarray, step: np.ndarray, agent: np.ndarray, ctrl: np.ndarray, xy: np.ndarray,
                       b: int, obs: int) -> np.ndarray:
    """[b] agent code of each window's controlled agent (the robot input; -1 where none): of the controlled agents
    present at the last observed step, the one nearest to any other agent present there (ties: the lowest code);
    in a window with none there, the lowest code present at any step (its future is its plan, known by design; no
    pedestrian's future is read)."""
    chosen = np.full(b, np.iinfo(np.int64).max)
    np.minimum.at(chosen, wid[ctrl], agent[ctrl])
    last = step == obs - 1
    cand, ppl = np.flatnonzero(ctrl & last), np.flatnonzero(~ctrl & last)
    if len(cand):
        # pairs (candidate, person) of the same window: candidates and people sorted by window
        cand = cand[np.argsort(wid[cand], kind="stable")]
        ppl = ppl[np.argsort(wid[ppl], kind="stable")]
        p_start = np.searchsorted(wid[ppl], wid[cand], "left")
        n_p = np.searchsorted(wid[ppl], wid[cand], "right") - p_start
        dist = np.full(len(cand), np.inf)
        if n_p.sum():
            ci = np.repeat(np.arange(len(cand)), n_p)
            pj = ppl[np.arange(int(n_p.sum())) - np.repeat(np.cumsum(n_p) - n_p, n_p) + np.repeat(p_start, n_p)]
            d = np.hypot(*(xy[cand[ci]] - xy[pj]).T)
            np.minimum.at(dist, ci, d)
        order = np.lexsort((agent[cand], dist, wid[cand]))
        first = order[np.r_[True, wid[cand][order][1:] != wid[cand][order][:-1]]]
        chosen[wid[cand[first]]] = agent[cand[first]]
    return np.where(chosen == np.iinfo(np.int64).max, -1, chosen)


@dataclass
class Batch:
    """B windows of T = obs_len + pred_len steps, padded to N agents.

    pos         [B, N, T, 2] float  world-frame metres of the non-controlled agents (0 where absent)
    mask        [B, N, T]    bool   agent present at that step
    types       [B, N]       long   TYPE_INDEX of each agent (0 for padding)
    target      [B, N]       bool   agent is a prediction target (`target_rule`: present at the last observed
                                    step and in at least 50% of observed steps)
    robot_pos   [B, T, 2]    float  the controlled agent's past and planned future path (0 where absent)
    robot_mask  [B, T]       bool   controlled agent present at that step (all False when there is none)
    hz                       float  the grid rate: consecutive steps are 1 / hz seconds apart
    """

    pos: torch.Tensor
    mask: torch.Tensor
    types: torch.Tensor
    target: torch.Tensor
    robot_pos: torch.Tensor
    robot_mask: torch.Tensor
    obs_len: int
    pred_len: int
    scene: list[str] = field(default_factory=list)
    dataset: list[str] = field(default_factory=list)
    start_frame: torch.Tensor | None = None
    agent_id: torch.Tensor | None = None
    hz: float = GRID_HZ

    @property
    def size(self) -> int:
        """Number of windows B."""
        return int(self.pos.shape[0])

    @property
    def has_robot(self) -> torch.Tensor:
        """[B] bool: the window has a controlled agent at its last observed step."""
        return self.robot_mask[:, self.obs_len - 1]

    def observed(self) -> Batch:
        """A copy with every future position of the non-controlled agents zeroed and masked out."""
        pos = self.pos.clone()
        mask = self.mask.clone()
        pos[:, :, self.obs_len :] = 0
        mask[:, :, self.obs_len :] = False
        return replace(self, pos=pos, mask=mask)

    def with_robot_future(self, robot_future: torch.Tensor | None, where: torch.Tensor | None = None) -> Batch:
        """A copy whose controlled agent follows `robot_future` [B, pred_len, 2] after the last observed step, present
        at every future step; with `where` [B] bool only in those windows (the others keep their own future, and a
        window without a robot stays without one)."""
        if robot_future is None:
            return self
        obs = self.obs_len
        rp = self.robot_pos.clone()
        rm = self.robot_mask.clone()
        if where is None:
            rp[:, obs:] = robot_future.to(rp)
            rm[:, obs:] = True
        else:
            rp[:, obs:] = torch.where(where[:, None, None], robot_future.to(rp), rp[:, obs:])
            rm[:, obs:] |= where[:, None]
        return replace(self, robot_pos=rp, robot_mask=rm)

    def to(self, device: torch.device | str) -> Batch:
        """Move every tensor field to `device`."""
        kw = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in self.__dict__.items()}
        return Batch(**kw)


@dataclass
class Prediction:
    """A bivariate Gaussian per agent per future step, in world-frame metres.

    params [B, N, pred_len, 5] = (mu_x, mu_y, sigma_x, sigma_y, rho), sigmas > 0, |rho| < 1.
    """

    params: torch.Tensor

    @property
    def mean(self) -> torch.Tensor:
        """[B, N, pred_len, 2] predicted mean positions."""
        return self.params[..., :2]

    @property
    def sigma(self) -> torch.Tensor:
        """[B, N, pred_len, 2] standard deviations."""
        return self.params[..., 2:4]

    @property
    def rho(self) -> torch.Tensor:
        """[B, N, pred_len] correlation coefficients."""
        return self.params[..., 4]


def window_chunks(batch: Batch, budget: int) -> list[slice]:
    """Consecutive window ranges whose graphs hold at most `budget` edges each (at least one window per range),
    sized from the observed steps only (so the split cannot depend on the future)."""
    n = batch.mask[:, :, : batch.obs_len].any(dim=-1).sum(dim=1) + batch.robot_mask.any(dim=1).long()
    edges = (n * n).tolist()
    out, start, total = [], 0, 0
    for i, e in enumerate(edges):
        if i > start and total + e > budget:
            out.append(slice(start, i))
            start, total = i, 0
        total += e
    out.append(slice(start, len(edges)))
    return out


def slice_batch(batch: Batch, sl: slice) -> Batch:
    """The windows `sl` of a batch."""
    kw = {}
    for name, v in batch.__dict__.items():
        if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == batch.size:
            kw[name] = v[sl]
        elif isinstance(v, list) and len(v) == batch.size:
            kw[name] = v[sl]
        else:
            kw[name] = v
    return Batch(**kw)


def repeat_batch(batch: Batch, k: int) -> Batch:
    """The batch with its windows repeated k times (window index r * B + b), for k samples in one pass."""
    kw = {}
    for name, v in batch.__dict__.items():
        if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == batch.size:
            kw[name] = v.repeat(k, *([1] * (v.dim() - 1)))
        elif isinstance(v, list):
            kw[name] = v * k
        else:
            kw[name] = v
    return Batch(**kw)


def _first_bad(bad: torch.Tensor, values: torch.Tensor, what: str, field: str) -> None:
    """Raise for the first True of `bad` (the entries of `values` [..., 2] that must be finite and are not)."""
    if not bool(bad.any()):
        return
    idx = [int(i) for i in bad.nonzero()[0]]
    value = ", ".join(f"{float(v):g}" for v in values[tuple(idx)].reshape(-1))
    n = int(bad.sum())
    more = f"; {n - 1} more such entr{'y' if n == 2 else 'ies'}" if n > 1 else ""
    raise TrajkitError(f"non-finite {what} ({field}[{', '.join(map(str, idx))}] = ({value}){more}): "
                       "positions must be finite where the agent is present")


def require_finite(batch: Batch, robot_future: torch.Tensor | None = None) -> Batch:
    """The batch a prediction may use, or a TrajkitError naming the field and the entry of a non-finite input: the
    positions of present agents at observed steps (batch.pos where batch.mask, t < obs_len), the robot's path where
    it is present (batch.robot_pos where batch.robot_mask; only its observed steps when `robot_future` replaces the
    plan) and a planned `robot_future` [B, pred_len, 2]. Both the fused kernels and the torch path would otherwise
    return garbage or NaN.

    Absent steps may hold anything, and so may the batch's future positions (the ground truth, never read by a
    prediction): non-finite values there are returned as 0 (the Batch's convention for absent steps), since the
    models' masking multiplies by 0 and NaN * 0 is NaN. A finite batch is returned as it is (two checks)."""
    if robot_future is not None:
        _first_bad(~torch.isfinite(robot_future).all(-1), robot_future, "planned robot position", "robot_future")
    pos_ok = torch.isfinite(batch.pos).all(-1)  # [B, N, T]
    robot_ok = torch.isfinite(batch.robot_pos).all(-1)  # [B, T]
    if bool(pos_ok.all()) and bool(robot_ok.all()):
        return batch
    obs = batch.obs_len
    _first_bad(batch.mask[:, :, :obs] & ~pos_ok[:, :, :obs], batch.pos, "observed position in the batch", "pos")
    robot_read = batch.robot_mask if robot_future is None else batch.robot_mask[:, :obs]
    _first_bad(robot_read & ~robot_ok[:, : robot_read.shape[1]], batch.robot_pos, "robot position in the batch",
               "robot_pos")
    return replace(batch, pos=torch.where(pos_ok[..., None], batch.pos, 0.0),
                   robot_pos=torch.where(robot_ok[..., None], batch.robot_pos, 0.0))
