"""Bivariate Gaussians, one of each: the output convention (raw network outputs -> parameters), the NLL, the sum of
per-step Gaussians, and the one sampler (`draw`) every model and the batch-level sampling use. The C++ roll-out
kernel (kernels/fused_rollout.cpp) mirrors `params_from_raw` and `draw` for its fed-back draws; tests/test_fused.py
holds the two to 1e-5.

params [..., 5] = (mu_x, mu_y, sigma_x, sigma_y, rho), sigmas > 0, |rho| < 1.
"""

from __future__ import annotations

import torch

LOG_SIGMA_CLAMP = 10.0
"""Raw log-sigmas are clamped to +-this before exp (the one output convention of every network model)."""


def params_from_raw(raw: torch.Tensor) -> torch.Tensor:
    """Raw outputs [..., 5] -> (mu_x, mu_y, sigma_x, sigma_y, rho): exp of the clamped log-sigmas, tanh for rho."""
    sig = torch.exp(raw[..., 2:4].clamp(-LOG_SIGMA_CLAMP, LOG_SIGMA_CLAMP))
    return torch.cat([raw[..., :2], sig, torch.tanh(raw[..., 4:5])], dim=-1)


def draw(params: torch.Tensor, generator: torch.Generator | None, z: torch.Tensor | None = None) -> torch.Tensor:
    """One draw per row from bivariate Gaussians params [..., 5] -> [..., 2]; `z` [..., 2]: standard normal noise
    drawn beforehand (else drawn here from `generator`)."""
    if z is None:
        z = torch.randn((*params.shape[:-1], 2), generator=generator, dtype=params.dtype).to(params.device)
    rho = params[..., 4]
    x = params[..., 0] + params[..., 2] * z[..., 0]
    y = params[..., 1] + params[..., 3] * (rho * z[..., 0] + torch.sqrt((1 - rho**2).clamp(min=0)) * z[..., 1])
    return torch.stack([x, y], dim=-1)


def samples(params: torch.Tensor, k: int, generator: torch.Generator | None = None,
            time_correlated: bool = False) -> torch.Tensor:
    """k draws [k, *params.shape[:-1], 2] from per-step Gaussians `params` [..., 5].

    Independent across steps by default; `time_correlated` uses one standard-normal draw per trajectory for all
    steps (each sample then sits at the same Mahalanobis offset at every step: smooth paths, exact marginals).
    """
    shape = (k, *params.shape[:-1], 2)
    if time_correlated:
        z = torch.randn((k, *params.shape[:-2], 1, 2), generator=generator, dtype=params.dtype).expand(shape)
    else:
        z = torch.randn(shape, generator=generator, dtype=params.dtype)
    return draw(params.expand(k, *params.shape), None, z.to(params.device))


def roll_noise(shape: tuple[int, ...], sample: bool, generator: torch.Generator | None, like: torch.Tensor
               ) -> torch.Tensor | None:
    """Standard normal noise [*shape, 2] for every draw of a sampled roll-out, drawn up front so that the torch path
    and the fused kernel consume one stream; None when not sampling or nothing is rolled out."""
    if not sample or not shape[0]:
        return None
    return torch.randn((*shape, 2), generator=generator, dtype=like.dtype).to(like.device)


def default_params(b: int, n: int, pred: int, like: torch.Tensor) -> torch.Tensor:
    """Placeholder Gaussians [b, n, pred, 5] (mean 0, sigma 1 m, rho 0) for slots that are not predicted."""
    out = like.new_zeros(b, n, pred, 5)
    out[..., 2:4] = 1.0
    return out


def cumulative_gaussian(mu_d: torch.Tensor, sig_d: torch.Tensor, rho_d: torch.Tensor) -> torch.Tensor:
    """Per-step displacement Gaussians [..., P] -> Gaussians of the summed offset after each step [..., P, 5]
    (independent steps: means and covariances add)."""
    cxx = torch.cumsum(sig_d[..., 0] ** 2, dim=-1)
    cyy = torch.cumsum(sig_d[..., 1] ** 2, dim=-1)
    cxy = torch.cumsum(rho_d * sig_d[..., 0] * sig_d[..., 1], dim=-1)
    sx, sy = torch.sqrt(cxx), torch.sqrt(cyy)
    rho = (cxy / (sx * sy)).clamp(-0.999, 0.999)
    mu = torch.cumsum(mu_d, dim=-2)
    return torch.cat([mu, sx.unsqueeze(-1), sy.unsqueeze(-1), rho.unsqueeze(-1)], dim=-1)


def bivariate_nll(params: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood (nats) of points `xy` [..., 2] under bivariate Gaussians `params` [..., 5]."""
    dx = (xy[..., 0] - params[..., 0]) / params[..., 2]
    dy = (xy[..., 1] - params[..., 1]) / params[..., 3]
    rho = params[..., 4]
    one_m = torch.clamp(1 - rho**2, min=1e-6)
    z = (dx**2 + dy**2 - 2 * rho * dx * dy) / one_m
    return 0.5 * z + torch.log(2 * torch.pi * params[..., 2] * params[..., 3] * torch.sqrt(one_m))
