"""The batch object every model consumes: padded windows with masks, agent types and the robot's path as fields.

Positions are world-frame metres; models standardise internally with the statistics they were trained with
(kept in the model and saved with it). Time index 0..obs_len-1 is observed, obs_len..T-1 is the future.
A model may read the future only of `robot_pos` (the controlled agent's known plan), never of `pos`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch

from trajkit.schema import AGENT_TYPES

TYPE_INDEX = {name: i for i, name in enumerate(AGENT_TYPES)}
"""Agent-type id used in `Batch.types`: the position of the type in schema.AGENT_TYPES."""


@dataclass
class Batch:
    """B windows of T = obs_len + pred_len steps, padded to N agents.

    pos         [B, N, T, 2] float  world-frame metres of the non-controlled agents (0 where absent)
    mask        [B, N, T]    bool   agent present at that step
    types       [B, N]       long   TYPE_INDEX of each agent (0 for padding)
    target      [B, N]       bool   agent is a prediction target (present at the last observed step and in
                                    at least 50% of observed steps)
    robot_pos   [B, T, 2]    float  the controlled agent's past and planned future path (0 where absent)
    robot_mask  [B, T]       bool   controlled agent present at that step (all False when there is none)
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

    def with_robot_future(self, robot_future: torch.Tensor | None) -> Batch:
        """A copy whose controlled agent follows `robot_future` [B, pred_len, 2] after the last observed step."""
        if robot_future is None:
            return self
        rp = self.robot_pos.clone()
        rm = self.robot_mask.clone()
        rp[:, self.obs_len :] = robot_future.to(rp)
        rm[:, self.obs_len :] = True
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


def gaussian_samples(params: torch.Tensor, k: int, generator: torch.Generator | None = None,
                     time_correlated: bool = False) -> torch.Tensor:
    """Draw k samples [k, *params.shape[:-1], 2] from per-step bivariate Gaussians `params` (..., 5).

    Independent across steps by default; `time_correlated` uses one standard-normal draw per trajectory for all
    steps (each sample then sits at the same Mahalanobis offset at every step: smooth paths, exact marginals).
    """
    mu, sig, rho = params[..., :2], params[..., 2:4], params[..., 4]
    shape = (k, *params.shape[:-1], 2)
    if time_correlated:
        z = torch.randn((k, *params.shape[:-2], 1, 2), generator=generator, dtype=params.dtype).expand(shape)
    else:
        z = torch.randn(shape, generator=generator, dtype=params.dtype)
    z = z.to(params.device)
    x = mu[..., 0] + sig[..., 0] * z[..., 0]
    y = mu[..., 1] + sig[..., 1] * (rho * z[..., 0] + torch.sqrt(torch.clamp(1 - rho**2, min=0.0)) * z[..., 1])
    return torch.stack([x, y], dim=-1)
