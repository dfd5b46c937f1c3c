"""RED: an RNN encoder-decoder on standardised relative motion, after the Seq2Seq baseline of the TrajNet study.

Each target agent alone (no interaction): its observed displacements, divided by the per-axis displacement std
fitted on the training windows (`extra["motion_std"]`), go through a 2-layer LSTM encoder (64 units); a 2-layer
LSTM decoder started from the encoder's state and fed the encoder's last output at every step (one LSTM call, no
autoregression, so it is fast) gives a bivariate Gaussian per future step: by default (`output = "position"`, the
paper's section 4.2: "using position as output, as performed in SLSTM and RED") over that step's position itself,
relative to the last observed position (the frame RED's displacement input lives in: it never sees where the agent
is), in displacement units; with `output = "displacement"` (the variant red_disp) over each step's displacement,
positions being the cumulative sum (means and covariances add). Loss: NLL of the true future positions.
Deterministic (`generative = False`), as the paper's RED (Becker et al.'s Seq2Seq baseline): scored on its means,
one forecast per agent; `red_sampled` is the labelled variant that draws from its Gaussians.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

import torch
from torch import nn

from trajkit.models import registry
from trajkit.models.base import OUTPUTS, TorchTrajectoryModel, check_choice, point_samples
from trajkit.models.gaussian import bivariate_nll, cumulative_gaussian, params_from_raw, samples
from trajkit.models.motion import displacement_scale, fill_observed
from trajkit.table.batch import Batch, Prediction


class _FixedHorizon(nn.Module):
    """The network with its horizon fixed, so it can be traced (TorchScript) for fast inference."""

    def __init__(self, net: nn.Module, pred_len: int):
        super().__init__()
        self.net, self.pred_len = net, pred_len

    def forward(self, disp: torch.Tensor) -> torch.Tensor:
        return self.net(disp, self.pred_len)


class _REDNet(nn.Module):
    """Encoder LSTM -> decoder LSTM -> per-step (mu, log sigma, rho): of the offset from the last observed position
    (position output) or of the step (displacement output), in displacement units."""

    def __init__(self, hidden: int, layers: int, embed: int):
        super().__init__()
        self.embed = nn.Linear(2, embed)
        self.encoder = nn.LSTM(embed, hidden, num_layers=layers, batch_first=True)
        self.decoder = nn.LSTM(hidden, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, 5)

    def forward(self, disp: torch.Tensor, pred_len: int) -> torch.Tensor:
        """disp [M, obs-1, 2] standardised displacements -> [M, pred_len, 5] raw outputs."""
        out, state = self.encoder(torch.relu(self.embed(disp)))
        ctx = out[:, -1:].expand(-1, pred_len, -1)
        dec, _ = self.decoder(ctx, state)
        return self.head(dec)


@registry.register("red")
class RED(TorchTrajectoryModel):
    """RNN encoder-decoder (2 LSTM layers x 64 units) over standardised relative motion; bivariate Gaussian output."""

    display_name = "RED"
    generative = False  # the paper's RED: one forecast per agent (red_sampled draws from the Gaussians)
    default_config: ClassVar[dict[str, Any]] = {"hidden": 64, "layers": 2, "embed": 32, "output": "position"}
    legacy_config: ClassVar[dict[str, Any]] = {"output": "displacement"}  # before issue 12

    def build(self) -> nn.Module:
        check_choice(self.name, self.config, "output", OUTPUTS)
        return _REDNet(int(self.config["hidden"]), int(self.config["layers"]), int(self.config["embed"]))

    def prepare(self, train: Any) -> None:
        """Fit the per-axis std of observed per-step displacements of targets on (up to 4000) training windows."""
        self.extra["motion_std"] = displacement_scale(train, max_windows=4000, seed=0)

    def _scale(self) -> torch.Tensor:
        """Per-axis displacement std [2] (metres per step) as a tensor, cached per value and device."""
        key = (tuple(self.extra.get("motion_std", [1.0, 1.0])), str(self.device))
        if getattr(self, "_scale_key", None) != key:
            self._scale_key = key
            self._scale_t = torch.tensor(key[0], dtype=torch.float32, device=self.device)
        return self._scale_t

    def optimise_inference(self, enable: bool = True) -> RED:
        """Predict through a frozen TorchScript copy of the network (torch.jit.optimize_for_inference: no Python
        overhead per LSTM call, weights pre-packed), built on the first call (about 2 s) and rebuilt whenever the
        weights, device or horizon change. For a control loop calling predict many times; outputs equal eager's."""
        self._optimised = enable
        self._fast_key = None
        return self

    def _inference_net(self, pred_len: int) -> Any:
        """The optimised network for `pred_len` (see optimise_inference); the eager one when tracing fails."""
        key = (pred_len, str(self.device), id(self.net), tuple(p._version for p in self.net.parameters()))
        if getattr(self, "_fast_key", None) != key:
            self._fast_key = key
            try:
                example = torch.zeros(2, 4, 2, device=self.device)
                with warnings.catch_warnings(), torch.no_grad():
                    warnings.simplefilter("ignore")
                    traced = torch.jit.trace(_FixedHorizon(self.net, pred_len).eval(), (example,))
                    self._fast = torch.jit.optimize_for_inference(traced)
            except Exception:  # pragma: no cover - depends on the torch build
                self._fast = None
        if self._fast is None:
            return lambda d: self.net(d, pred_len)
        return self._fast

    def _raw(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor | None, pred_len: int
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Observed tracks [M, obs, 2] (metres; mask None = all present) -> the network's per-step Gaussians in
        displacement units (offsets from the last observed position, or steps: see `output`): means [M, P, 2],
        sigmas [M, P, 2], rho [M, P]."""
        filled = obs_pos if obs_mask is None else fill_observed(obs_pos, obs_mask)
        disp = (filled[:, 1:] - filled[:, :-1]) / self._scale()
        fast = getattr(self, "_optimised", False) and not torch.is_grad_enabled() and not self.net.training
        raw = self._inference_net(pred_len)(disp) if fast else self.net(disp, pred_len)
        p = params_from_raw(raw)
        return p[..., :2], p[..., 2:4], p[..., 4]

    def _steps(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor | None, pred_len: int) -> torch.Tensor:
        """The network's per-step Gaussians [M, pred_len, 5] in displacement units (see `_raw`)."""
        mu, sig, rho = self._raw(obs_pos, obs_mask, pred_len)
        return torch.cat([mu, sig, rho.unsqueeze(-1)], dim=-1)

    @property
    def _position_output(self) -> bool:
        return self.config["output"] == "position"

    def _forward(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor, pred_len: int) -> torch.Tensor:
        """Observed tracks [M, obs, 2] (metres) -> Gaussians [M, pred_len, 5] of the future positions' offsets from
        the last observed position, in displacement units: the outputs themselves (position output), or the
        cumulative sums of per-step displacement Gaussians."""
        if self._position_output:
            return self._steps(obs_pos, obs_mask, pred_len)
        return cumulative_gaussian(*self._raw(obs_pos, obs_mask, pred_len))

    def _metres(self, obs_pos: torch.Tensor, obs_mask: torch.Tensor | None, pred_len: int) -> torch.Tensor:
        """Gaussians [M, pred_len, 5] of the future positions in metres."""
        mu, sig, rho = self._raw(obs_pos, obs_mask, pred_len)
        scale = self._scale()
        out = (torch.cat([mu * scale, sig * scale, rho[..., None]], dim=-1) if self._position_output
               else cumulative_gaussian(mu * scale, sig * scale, rho))
        last = obs_pos[:, -1:] if obs_mask is None else fill_observed(obs_pos, obs_mask)[:, -1:]
        out[..., :2] += last
        return out

    def _observed(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Observed positions [M, obs, 2] and mask (None when all present) of the agents seen in an observed step,
        and which of the B*N slots they are (None when all are)."""
        obs = batch.obs_len
        b, n = batch.pos.shape[:2]
        opos = batch.pos[:, :, :obs].reshape(b * n, obs, 2).to(self.device)
        omask = batch.mask[:, :, :obs].reshape(b * n, obs).to(self.device)
        if bool(omask.all()):
            return opos, None, None
        present = omask.any(dim=-1)
        return opos[present], omask[present], present

    def loss_terms(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """NLL of targets' present future positions (offsets from the last observed position, standardised):
        (sum, count)."""
        obs = batch.obs_len
        sel = batch.target
        pos = batch.pos[sel]
        mask = batch.mask[sel]
        params = self._forward(pos[:, :obs], mask[:, :obs], batch.pred_len)
        fut = (pos[:, obs:] - pos[:, obs - 1 : obs]) / self._scale()
        fmask = mask[:, obs:]
        nll = bivariate_nll(params, fut)
        return (nll * fmask).sum(), fmask.sum()

    @torch.inference_mode()
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Gaussians in metres for every agent present in an observed step (RED ignores the robot's plan)."""
        batch = self.prepared(batch, robot_future)
        b, n = batch.pos.shape[:2]
        pos, mask, present = self._observed(batch)
        out = self._metres(pos, mask, batch.pred_len)
        if present is None:
            return Prediction(params=out.reshape(b, n, batch.pred_len, 5))
        params = torch.zeros(b * n, batch.pred_len, 5, device=self.device)
        params[..., 2:4] = 1.0
        params[present] = out
        return Prediction(params=params.reshape(b, n, batch.pred_len, 5))

    @torch.inference_mode()
    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0) -> torch.Tensor:
        """k trajectories [k, B, N, P, 2]: deterministic (`red`, `red_disp`), k copies of the means; generative
        (`red_sampled`), a draw from each step's position Gaussian (position output), or from each step's
        displacement Gaussian summed along the path (displacement output)."""
        if not self.generative:
            return point_samples(self.predict(batch, robot_future), k)
        batch = self.prepared(batch, robot_future)
        b, n = batch.pos.shape[:2]
        pos, mask, present = self._observed(batch)
        g = torch.Generator().manual_seed(seed)
        if self._position_output:
            paths = samples(self._metres(pos, mask, batch.pred_len).cpu(), k, g).to(self.device)
        else:
            st = self._steps(pos, mask, batch.pred_len)
            d = samples(st.cpu(), k, g).to(self.device)
            last = pos[:, -1:] if mask is None else fill_observed(pos, mask)[:, -1:]
            paths = last + torch.cumsum(d, dim=-2) * self._scale()
        if present is None:
            return paths.reshape(k, b, n, batch.pred_len, 2)
        out = torch.zeros(k, b * n, batch.pred_len, 2, device=self.device)
        out[:, present] = paths
        return out.reshape(k, b, n, batch.pred_len, 2)


@registry.register("red_disp")
class REDDisplacement(RED):
    """Variant: RED whose Gaussians are over the per-step displacement (positions are the cumulative sum), our earlier
    default, instead of the paper's position output (zoo/red_disp.toml)."""

    display_name = "RED (displacement output)"
    default_config: ClassVar[dict[str, Any]] = {**RED.default_config, "output": "displacement"}
    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        "output": ("displacement", "the displacement-output variant", "red for the paper's position output")}


@registry.register("red_sampled")
class REDSampled(RED):
    """Variant: RED scored as a sampler, its k roll-outs drawn from its per-step Gaussians (the scoring of every RED
    row before issue 22), instead of the paper's deterministic RED (zoo/red_sampled.toml)."""

    display_name = "RED (sampled)"
    generative = True
