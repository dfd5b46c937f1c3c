"""RED: an RNN encoder-decoder on standardised relative motion, after the Seq2Seq baseline of the TrajNet study.

Each target agent alone (no interaction): its observed displacements, divided by the per-axis displacement std
fitted on the training windows (`extra["motion_std"]`), go through a 2-layer LSTM encoder (64 units); a 2-layer
LSTM decoder started from the encoder's state and fed the encoder's last output at every step (one LSTM call, no
autoregression, so it is fast) gives a bivariate Gaussian per future step over the displacement; positions are
their cumulative sum (means and covariances add). Loss: NLL of the true future positions.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from trajkit import zoo
from trajkit.batch import Batch, Prediction, gaussian_samples
from trajkit.models.base import TorchTrajectoryModel
from trajkit.models.motion import bivariate_nll, cumulative_gaussian, fill_observed

MIN_SIGMA = 1e-3


class _REDNet(nn.Module):
    """Encoder LSTM -> decoder LSTM -> per-step (mu, log sigma, rho) of the standardised displacement."""

    def __init__(self, hidden: int, layers: int, embed: int):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(2, embed), nn.ReLU())
        self.encoder = nn.LSTM(embed, hidden, num_layers=layers, batch_first=True)
        self.decoder = nn.LSTM(hidden, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, 5)

    def forward(self, disp: torch.Tensor, pred_len: int) -> torch.Tensor:
        """disp [M, obs-1, 2] standardised displacements -> [M, pred_len, 5] raw outputs."""
        out, state = self.encoder(self.embed(disp))
        ctx = out[:, -1:].expand(-1, pred_len, -1)
        dec, _ = self.decoder(ctx, state)
        return self.head(dec)


@zoo.register("red")
class RED(TorchTrajectoryModel):
    """RNN encoder-decoder (2 LSTM layers x 64 units) over standardised relative motion; bivariate Gaussian output."""

    display_name = "RED"
    default_config: ClassVar[dict[str, Any]] = {"hidden": 64, "layers": 2, "embed": 32}

    def build(self) -> nn.Module:
        return _REDNet(int(self.config["hidden"]), int(self.config["layers"]), int(self.config["embed"]))

    def prepare(self, train: Any) -> None:
        """Fit the per-axis std of observed per-step displacements of targets on (up to 4000) training windows."""
        sub = train.limit(4000, seed=0)
        disps = []
        for batch in sub.batches(512):
            obs = batch.obs_len
            m = batch.mask[:, :, :obs]
            both = m[..., 1:] & m[..., :-1] & batch.target[..., None]
            d = batch.pos[:, :, 1:obs] - batch.pos[:, :, : obs - 1]
            disps.append(d[both].numpy())
        d = np.concatenate(disps) if disps else np.zeros((0, 2))
        std = np.sqrt((d**2).mean(axis=0)) if len(d) else np.ones(2)
        self.extra["motion_std"] = [float(max(s, 1e-3)) for s in std]

    def _scale(self) -> torch.Tensor:
        return torch.tensor(self.extra.get("motion_std", [1.0, 1.0]), dtype=torch.float32, device=self.device)

    def _steps(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor, pred_len: int) -> torch.Tensor:
        """Observed tracks [M, obs, 2] (metres) -> per-step displacement Gaussians [M, pred_len, 5], standardised."""
        filled = fill_observed(obs_pos, obs_mask)
        disp = (filled[:, 1:] - filled[:, :-1]) / self._scale()
        raw = self.net(disp, pred_len)
        sig = torch.exp(raw[..., 2:4]) + MIN_SIGMA
        return torch.cat([raw[..., :2], sig, torch.tanh(raw[..., 4:5])], dim=-1)

    def _forward(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor, pred_len: int) -> torch.Tensor:
        """Observed tracks [M, obs, 2] (metres) -> offset Gaussians [M, pred_len, 5] in standardised units."""
        st = self._steps(obs_pos, obs_mask, pred_len)
        return cumulative_gaussian(st[..., :2], st[..., 2:4], st[..., 4])

    def loss(self, batch: Batch) -> torch.Tensor:
        """Mean NLL of targets' present future positions (offsets from the last observed position, standardised)."""
        obs = batch.obs_len
        sel = batch.target
        pos = batch.pos[sel]
        mask = batch.mask[sel]
        params = self._forward(pos[:, :obs], mask[:, :obs], batch.pred_len)
        last = pos[:, obs - 1 : obs]
        fut = (pos[:, obs:] - last) / self._scale()
        fmask = mask[:, obs:]
        nll = bivariate_nll(params, fut)
        return (nll * fmask).sum() / fmask.sum().clamp(min=1)

    @torch.inference_mode()
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Gaussians in metres for every agent present in an observed step (RED ignores the robot's plan)."""
        self.net.eval()
        obs, pred_len = batch.obs_len, batch.pred_len
        b, n = batch.pos.shape[:2]
        omask = batch.mask[:, :, :obs].to(self.device)
        opos = batch.pos[:, :, :obs].to(self.device)
        present = omask.any(dim=-1)
        params = torch.zeros(b, n, pred_len, 5, device=self.device)
        params[..., 2:4] = 1.0
        if present.any():
            sel_pos, sel_mask = opos[present], omask[present]
            off = self._forward(sel_pos, sel_mask, pred_len)
            scale = self._scale()
            last = fill_observed(sel_pos, sel_mask)[:, -1:]
            out = torch.empty_like(off)
            out[..., :2] = last + off[..., :2] * scale
            out[..., 2:4] = off[..., 2:4] * scale
            out[..., 4] = off[..., 4]
            params[present] = out
        return Prediction(params=params)

    @torch.inference_mode()
    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0) -> torch.Tensor:
        """k trajectories [k, B, N, P, 2]: a draw from each step's displacement Gaussian, summed along the path."""
        self.net.eval()
        obs, pred_len = batch.obs_len, batch.pred_len
        b, n = batch.pos.shape[:2]
        omask = batch.mask[:, :, :obs].to(self.device)
        opos = batch.pos[:, :, :obs].to(self.device)
        present = omask.any(dim=-1)
        out = torch.zeros(k, b, n, pred_len, 2, device=self.device)
        if present.any():
            sel_pos, sel_mask = opos[present], omask[present]
            st = self._steps(sel_pos, sel_mask, pred_len)
            d = gaussian_samples(st.cpu(), k, torch.Generator().manual_seed(seed)).to(self.device)
            last = fill_observed(sel_pos, sel_mask)[:, -1:]
            out[:, present] = last + torch.cumsum(d, dim=-2) * self._scale()
        return out
