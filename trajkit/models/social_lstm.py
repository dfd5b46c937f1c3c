"""Social-LSTM (Alahi et al. 2016): one LSTM per agent with shared weights, and a social pooling layer that sums
the neighbours' hidden states on an occupancy grid around each agent.

Vectorised over all agents of all windows: one LSTM-cell call per time step for the whole batch; the pooling is a
one-hot grid-cell tensor [B, N, N, G*G] contracted with the hidden states (einsum). Per step each agent's input is
the ReLU embedding (64) of its standardised position (`input = "displacement"`: of its last displacement),
concatenated with the ReLU embedding (64) of its pooled social tensor [G*G*128]; the output is a bivariate Gaussian
over its next standardised position, the paper's form (`output = "displacement"`, the Trajnet++ form: over its next
displacement, positions their cumulative sum, covariances add). Conventions match ResponseRNN: teacher forcing in
training with the loss over the predicted steps (`loss_steps = "all"`: every step), states held while an agent is
absent, agents present at the last observed step persist through prediction (fed their predicted means, or draws
in `sample`). The controlled agent is not used: S-LSTM is the baseline without the robot's plan.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn

from trajkit.models import registry
from trajkit.models.base import OUTPUTS, TorchTrajectoryModel, check_choice, check_loss_steps, chunked_samples
from trajkit.models.gaussian import (
    bivariate_nll,
    cumulative_gaussian,
    default_params,
    draw,
    params_from_raw,
    roll_noise,
)
from trajkit.models.kernels import fused
from trajkit.models.kernels.grouped import inference_cached, with_bias_row
from trajkit.models.motion import displacement_scale
from trajkit.table.batch import Batch, Prediction, min_target_steps, repeat_batch, slice_batch, window_chunks

INPUTS = ("position", "displacement")
"""What each step embeds: the standardised position (the paper's S-LSTM, Alahi et al.) or the last displacement."""
MAX_PAIRS_PER_PASS = 60000
"""Prediction and sampling run in passes of at most about this many agent pairs (the pooling is O(N^2))."""


def pair_mask(active: torch.Tensor) -> torch.Tensor:
    """[..., N, N] bool: both agents active and i != j (the pairs that may share a grid)."""
    n = active.shape[-1]
    eye = torch.eye(n, dtype=torch.bool, device=active.device)
    return active[..., :, None] & active[..., None, :] & ~eye


def grid_cells(pos_m: torch.Tensor, active: torch.Tensor | None, grid: int, extent: float,
               pairs: torch.Tensor | None = None) -> torch.Tensor:
    """One-hot occupancy [..., N, N, G*G]: entry (i, j, c) = 1 when agent j (active, j != i) lies in cell c of the
    G x G grid of width `extent` metres centred on agent i (active). pos_m [..., N, 2] metres, active [..., N];
    or `pairs` = pair_mask(active), when the same agents are active at many steps (the roll-out)."""
    ok = pair_mask(active) if pairs is None else pairs
    off = pos_m[..., None, :, :] - pos_m[..., :, None, :]  # [..., i, j, 2] = x_j - x_i
    cell = off.mul_(grid / extent).add_(grid / 2).floor_()  # cell coordinates, float
    inner = cell.clamp(0, grid - 1)
    ok = ok & (inner == cell).all(dim=-1)  # inside the grid
    idx = inner[..., 1].add(inner[..., 0], alpha=grid).long()  # cell x * G + cell y
    onehot = pos_m.new_zeros(*idx.shape, grid * grid)
    return onehot.scatter_(-1, idx[..., None], ok[..., None].to(pos_m.dtype))


class SocialLSTMNet(nn.Module):
    """Position embedding + social-tensor embedding -> shared LSTM cell -> Gaussian head."""

    def __init__(self, hidden: int = 128, embed: int = 64, social_embed: int = 64, grid: int = 4, fused: bool = True,
                 displacement: bool = False, position_output: bool = False):
        super().__init__()
        self.hidden, self.grid = hidden, grid
        # the embedded input: the standardised position (Alahi et al.), or the last displacement in velocity units
        self.displacement = displacement
        # the head's Gaussian: the next standardised position (Alahi et al.), or the next displacement (velocity units)
        self.position_output = position_output
        # inference on the CPU through the fused C++ roll-out (trajkit.models.kernels.fused), written for position
        # input and displacement output; other forms take the torch path
        self.fused = fused and not displacement and not position_output
        self.embed = nn.Linear(2, embed)
        self.social = nn.Linear(grid * grid * hidden, social_embed)
        self.cell = nn.LSTMCell(embed + social_embed, hidden)
        self.head = nn.Linear(hidden, 5)

    def pool_weight(self) -> torch.Tensor:
        """The social embedding's weight rearranged [H, C * D] for `pool` (once per pass; cached for inference)."""
        c = self.grid * self.grid
        return inference_cached(self, "pool", lambda: self.social.weight.view(-1, c, self.hidden).permute(2, 1, 0)
                                .reshape(self.hidden, -1))

    def fused_weights(self) -> list[torch.Tensor]:
        """The weights in the fused kernel's layout (see slstm_rollout in fused_rollout.cpp); cached for inference.
        The LSTM's input and hidden weights and both biases become one [E + D + H + 1 + pad, 4H] matrix with the
        gates reordered from torch's (i, f, g, o) to (i, f, o, g)."""
        def build() -> list[torch.Tensor]:
            cell, h = self.cell, self.hidden
            order = torch.cat([torch.arange(0, 2 * h), torch.arange(3 * h, 4 * h), torch.arange(2 * h, 3 * h)])
            w = with_bias_row(torch.cat([cell.weight_ih.T, cell.weight_hh.T])[None],
                              (cell.bias_ih + cell.bias_hh)[None])[0][:, order.to(cell.weight_ih.device)]
            return [w.contiguous(), self.pool_weight().contiguous(), self.social.bias, self.head.weight.T.contiguous(),
                    self.head.bias, self.embed.weight.T.contiguous(), self.embed.bias]
        return inference_cached(self, "fused", build)

    def embed_metres(self, mean: torch.Tensor, std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The position embedding applied to metres instead of standardised positions: (W / std, b - W (mean / std)),
        so that the roll-out feeds back metres without re-standardising every step."""
        w_m = self.embed.weight / std
        return w_m, self.embed.bias - w_m @ mean

    def pool(self, onehot: torch.Tensor, h: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Social tensor of every agent, embedded: onehot [B, N, N, C], h [B, N, H] -> [B, N, social_embed].

        relu(W . H_i + b) with H_i[c] = sum_j onehot[i, j, c] h_j, computed as sum_{j, c} onehot[i, j, c] (W_c h_j):
        one matmul for every agent's per-cell projections and one bmm, never the [N, C * H] social tensor."""
        b, n, _, c = onehot.shape
        proj = (h.reshape(b * n, self.hidden) @ w).view(b, n * c, -1)
        return torch.relu(torch.baddbmm(self.social.bias, onehot.reshape(b, n, n * c), proj))

    def run(self, pos_std: torch.Tensor, pos_m: torch.Tensor, active: torch.Tensor, extent: float, n_roll: int = 0,
            roll_active: torch.Tensor | None = None, unit: torch.Tensor | None = None,
            std: torch.Tensor | None = None, mean: torch.Tensor | None = None, outputs_from: int = 0,
            sample: bool = False, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """T0 given steps (pos_std/pos_m [B, N, T0, 2], active [B, N, T0]), then `n_roll` steps fed back with the
        predicted means (or draws); outputs are next displacements in velocity units (`unit` [2]: metres per unit;
        `mean`, `std` [2]: the standardisation, pos_std = (pos_m - mean) / std). With displacement input, `pos_std`
        holds each step's displacement in velocity units instead (SocialLSTM._inputs), and the roll-out feeds back
        the predicted displacement; with position output, outputs are next standardised positions.
        Returns raw outputs [B, N, steps, 5] from step `outputs_from` on and the positions fed back [B, N, n_roll, 2]
        (metres)."""
        b, n, t0, _ = pos_std.shape
        noise = roll_noise((n_roll, b, n), sample, generator, pos_std)
        if self.fused and fused.applies(pos_std, self):
            return self._run_fused(pos_std, pos_m, active, extent, n_roll, roll_active, unit, std, mean, outputs_from,
                                   noise)
        cells = grid_cells(pos_m.transpose(1, 2), active.transpose(1, 2), self.grid, extent)  # [B, T0, N, N, C]
        emb_all = torch.relu(self.embed(pos_std))  # [B, N, T0, E]
        h = pos_std.new_zeros(b * n, self.hidden)
        c = pos_std.new_zeros(b * n, self.hidden)
        hs: list[torch.Tensor] = []
        act_list = active.all(dim=1).all(dim=0).tolist()
        w_pool = self.pool_weight()

        def step(emb: torch.Tensor, onehot: torch.Tensor, act: torch.Tensor | None, h: torch.Tensor, c: torch.Tensor):
            soc = self.pool(onehot, h.view(b, n, -1), w_pool)
            h1, c1 = self.cell(torch.cat([emb, soc], dim=-1).view(b * n, -1), (h, c))
            if act is None:
                return h1, c1
            keep = act.reshape(b * n, 1)
            return torch.where(keep, h1, h), torch.where(keep, c1, c)

        for t in range(t0):
            h, c = step(emb_all[:, :, t], cells[:, t], None if act_list[t] else active[:, :, t], h, c)
            if t >= outputs_from:
                hs.append(h)
        outs = [self.head(torch.stack(hs, dim=1)).view(b, n, len(hs), 5)] if hs else []
        fed: list[torch.Tensor] = []
        if n_roll:
            assert roll_active is not None and unit is not None and std is not None and mean is not None
            x_m = pos_m[:, :, -1]
            out = outs[0][:, :, -1] if outs else self.head(h).view(b, n, 5)
            persist = None if bool(roll_active.all()) else roll_active
            pairs = pair_mask(roll_active)
            w_m, b_m = self.embed_metres(mean, std)
            for r in range(n_roll):
                mu = draw(params_from_raw(out), generator, noise[r]) if noise is not None else out[..., :2]
                if self.position_output:  # mu is the next standardised position
                    x_new = torch.addcmul(mean, mu, std)
                    step_in = (x_new - x_m) / unit if self.displacement else None
                else:  # mu is the next step in velocity units
                    x_new, step_in = torch.addcmul(x_m, mu, unit), mu
                x_m = x_new  # metres
                onehot = grid_cells(x_m, None, self.grid, extent, pairs)
                emb = torch.relu(self.embed(step_in) if self.displacement
                                 else torch.nn.functional.linear(x_m, w_m, b_m))
                h, c = step(emb, onehot, persist, h, c)
                out = self.head(h).view(b, n, 5)
                outs.append(out[:, :, None])
                fed.append(x_m)
        raw = torch.cat(outs, dim=2) if outs else pos_std.new_zeros(b, n, 0, 5)
        return raw, (torch.stack(fed, dim=2) if fed else pos_std.new_zeros(b, n, 0, 2))

    def _run_fused(self, pos_std: torch.Tensor, pos_m: torch.Tensor, active: torch.Tensor, extent: float, n_roll: int,
                   roll_active: torch.Tensor | None, unit: torch.Tensor | None, std: torch.Tensor | None,
                   mean: torch.Tensor | None, outputs_from: int, noise: torch.Tensor | None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """`run` as one call of the fused C++ roll-out (same inputs and outputs; no autograd)."""
        b, n, t0, _ = pos_std.shape
        weights = self.fused_weights()
        roll = []
        if n_roll:
            assert roll_active is not None and unit is not None and std is not None and mean is not None
            w_m, b_m = self.embed_metres(mean, std)
            weights = [*weights, w_m.T.contiguous(), b_m]
            roll = [roll_active.reshape(b * n), unit,
                    pos_std.new_zeros(0) if noise is None else noise.reshape(n_roll, b * n, 2)]

        def flat(x: torch.Tensor) -> torch.Tensor:  # [B, N, T, ...] -> [T, B * N, ...]
            return x.movedim(2, 0).reshape(t0, b * n, *x.shape[3:])

        raw, fed = fused.ops().slstm_rollout(weights, [flat(pos_std), flat(pos_m), flat(active)], roll, n, self.grid,
                                             float(extent), outputs_from, n_roll)
        return (raw.view(-1, b, n, 5).permute(1, 2, 0, 3), fed.view(n_roll, b, n, 2).permute(1, 2, 0, 3))


@registry.register("slstm")
class SocialLSTM(TorchTrajectoryModel):
    """Social-LSTM: shared per-agent LSTM (128) with occupancy-grid social pooling; bivariate Gaussian output."""

    display_name = "SLSTM"
    generative = True  # the paper samples its Gaussians, feeding each draw back (docs/metrics.md)
    default_config: ClassVar[dict[str, Any]] = {
        "hidden": 128,  # LSTM size
        "embed": 64,  # ReLU embedding of the position
        "social_embed": 64,  # ReLU embedding of the pooled social tensor
        "grid": 4,  # G: the pooling grid is G x G cells ...
        "neighbourhood": 4.0,  # ... over this many metres, centred on the agent
        "fused": True,  # predictions on the CPU run the fused C++ roll-out (same numbers, fewer calls)
        "input": "position",  # the embedded input: "position" (standardised, Alahi et al.) or "displacement"
        "output": "position",  # the Gaussian: of the next "position" (the paper, section 4.2) or "displacement"
        "loss_steps": "future",  # "future" (the paper): the loss spans t_obs+1 .. t_pred; "all": every step
    }
    legacy_config: ClassVar[dict[str, Any]] = {"input": "position", "output": "displacement", "loss_steps": "all"}

    def build(self) -> nn.Module:
        c = self.config
        check_choice(self.name, c, "input", INPUTS)
        check_choice(self.name, c, "output", OUTPUTS)
        check_loss_steps(self.name, c)
        return SocialLSTMNet(int(c["hidden"]), int(c["embed"]), int(c["social_embed"]), int(c["grid"]),
                             fused=bool(c["fused"]), displacement=c["input"] == "displacement",
                             position_output=c["output"] == "position")

    def _inputs(self, pos: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """What each step embeds [B, N, T, 2]: the standardised position, or the displacement since the previous
        step in velocity units (0 at an agent's first step and after an absence)."""
        if self.config["input"] == "position":
            return (pos - self.mean_t) / self.std_t
        d = (pos[:, :, 1:] - pos[:, :, :-1]) / self._unit()
        d = torch.where((mask[:, :, 1:] & mask[:, :, :-1])[..., None], d, torch.zeros_like(d))
        return torch.cat([torch.zeros_like(pos[:, :, :1]), d], dim=2)

    def _unit(self) -> torch.Tensor:
        """Metres per velocity unit (the training windows' per-step displacement RMS)."""
        return torch.tensor(self.extra.get("motion_std", self.stats["std"]), dtype=torch.float32, device=self.device)

    def prepare(self, train: Any) -> None:
        """Fit the velocity unit on the training windows."""
        self.extra["motion_std"] = displacement_scale(train)

    def loss_terms(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced NLL of each next position (or displacement, with output = "displacement") of agents
        present in >= 50% of the observed steps, over the future steps (every step with loss_steps = "all"):
        (sum, count)."""
        t = batch.pos.shape[2]
        inp = self._inputs(batch.pos, batch.mask)
        raw, _ = self.net.run(inp[:, :, : t - 1], batch.pos[:, :, : t - 1], batch.mask[:, :, : t - 1],
                              float(self.config["neighbourhood"]))
        p = params_from_raw(raw)
        counted = batch.mask[:, :, : batch.obs_len].sum(dim=-1) >= min_target_steps(batch.obs_len)
        valid = batch.mask[:, :, :-1] & batch.mask[:, :, 1:] & counted[..., None]
        if self.config["loss_steps"] == "future":  # output t predicts step t + 1: the future is t + 1 >= obs_len
            valid[:, :, : batch.obs_len - 1] = False
        if self.config["output"] == "position":
            target = (batch.pos[:, :, 1:] - self.mean_t) / self.std_t
        else:
            target = (batch.pos[:, :, 1:] - batch.pos[:, :, :-1]) / self._unit()
        nll = bivariate_nll(p, target)
        return (nll * valid).sum(), valid.sum()

    def _rollout(self, batch: Batch, sample: bool = False, generator: torch.Generator | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        obs, pred = batch.obs_len, batch.pred_len
        b, n = batch.types.shape
        pos_m = batch.pos[:, :, :obs]
        mask = batch.mask[:, :, :obs]
        last = mask[:, :, -1]
        raw, fed = self.net.run(self._inputs(pos_m, mask), pos_m, mask, float(self.config["neighbourhood"]),
                                n_roll=pred - 1, roll_active=last, unit=self._unit(), std=self.std_t, mean=self.mean_t,
                                outputs_from=obs - 1,
                                sample=sample, generator=generator)
        p = params_from_raw(raw)  # [B, N, P, 5] next-position (standardised) or displacement (velocity units)
        step = draw(p[:, :, -1], generator) if sample else p[:, :, -1, :2]
        if self.config["output"] == "position":
            final = step * self.std_t + self.mean_t
            path = torch.cat([fed, final[:, :, None]], dim=2)  # [B, N, P, 2] metres
            params = torch.cat([path, p[..., 2:4] * self.std_t, p[..., 4:]], dim=-1)
        else:
            unit = self._unit()
            final = (fed[:, :, -1] if pred > 1 else pos_m[:, :, -1]) + step * unit
            path = torch.cat([fed, final[:, :, None]], dim=2)  # [B, N, P, 2] metres
            cov = cumulative_gaussian(p[..., :2] * unit, p[..., 2:4] * unit, p[..., 4])
            params = torch.cat([path, cov[..., 2:]], dim=-1)
        params = torch.where(last[..., None, None], params, default_params(b, n, pred, batch.pos))
        return params, path * last[..., None, None]

    @torch.inference_mode()
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Roll out batch.pred_len steps feeding back the predicted means (the robot's plan is not used)."""
        batch = self.prepared(batch, robot_future)  # (the plan is applied, and not read)
        parts = [self._rollout(slice_batch(batch, sl))[0] for sl in window_chunks(batch, MAX_PAIRS_PER_PASS)]
        return Prediction(params=torch.cat(parts, dim=0))

    @torch.inference_mode()
    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0
               ) -> torch.Tensor:
        """k roll-outs per window, each feeding back draws: [k, B, N, P, 2] metres."""
        batch = self.prepared(batch, robot_future)
        g = torch.Generator().manual_seed(seed)
        return chunked_samples(batch, k, MAX_PAIRS_PER_PASS,
                               lambda sub: self._rollout(repeat_batch(sub, k), sample=True, generator=g)[1])


@registry.register("slstm_disp")
class SocialLSTMDisplacementOutput(SocialLSTM):
    """Variant: Social-LSTM whose Gaussian is over the next displacement (positions are the cumulative sum,
    covariances add), as the Trajnet++ implementation, instead of the next position (zoo/slstm_disp.toml)."""

    display_name = "SLSTM (displacement output)"
    default_config: ClassVar[dict[str, Any]] = {**SocialLSTM.default_config, "output": "displacement"}
    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        "output": ("displacement", "the displacement-output variant", "slstm for the paper's position output")}


@registry.register("slstm_dispin")
class SocialLSTMDisplacement(SocialLSTMDisplacementOutput):
    """Variant: slstm_disp embedding each step's displacement instead of its position: displacement in and out, the
    Trajnet++ S-LSTM's form (zoo/slstm_dispin.toml, card zoo/slstm_dispin.md)."""

    display_name = "SLSTM (displacement in and out)"
    default_config: ClassVar[dict[str, Any]] = {**SocialLSTMDisplacementOutput.default_config,
                                                "input": "displacement", "fused": False}
    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        **SocialLSTMDisplacementOutput.fixed_config,
        "input": ("displacement", "the displacement-input variant", "slstm_disp for the position input")}
