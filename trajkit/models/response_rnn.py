"""ResponseRNN (Eiffert & Sukkarieh): a structural RNN over a spatio-temporal graph with attention, whose input
includes the robot's next planned position, so it predicts how agents respond to the robot's motion.

Graph per window: a node per non-controlled agent; spatial edges v -> w between every pair of non-controlled agents
(both directions) and v -> robot; a temporal edge per node. Parameters are shared by type: one node RNN per agent
type, one edge RNN per ordered type pair (the controlled agent is its own type, `robot`), one temporal edge RNN per
agent type. All edges of all type pairs of the whole batch go through one grouped LSTM call per time step
(trajkit.models.grouped); attention is a masked batched operation; the only Python loop is over time steps.

Conventions (documented in zoo/response_rnn_*.md):
- Positions are standardised with the training table's statistics; the Prediction is in metres.
- Node features x_v^t: the standardised position. The robot's node feature at step t is its next planned position
  R^{t+1}, during observation and prediction alike.
- Spatial edge input: x_w^t - x_v^t; temporal edge input: x_v^t - x_v^{t-1} (zero when the node was absent at t-1).
- A node/edge is active at step t when its agents are present (and, with `radius`, closer than `radius` metres);
  an inactive one keeps its state (states start at zero). During prediction the nodes and edges active at the last
  observed step persist.
- Agent types never seen in training use the node/edge RNNs of `fallback_type` (the most frequent training type).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from trajkit import zoo
from trajkit.batch import Batch, Prediction
from trajkit.errors import TrajkitError
from trajkit.models import fused
from trajkit.models.base import TorchTrajectoryModel
from trajkit.models.grouped import (
    GroupedLinear,
    GroupedLSTMCell,
    Layout,
    bias_columns,
    inference_cached,
    lstm_pointwise,
    uniform_,
    with_bias_row,
)
from trajkit.models.motion import bivariate_nll, cumulative_gaussian, displacement_scale
from trajkit.schema import AGENT_TYPES

ROBOT = "robot"
"""Name of the controlled agent's own type in the graph (the last type slot)."""


@dataclass
class GraphPlan:
    """The graph of one batch, fixed for the whole forward pass.

    Slots: every window has N + 1 node slots (its agents, then the controlled agent), flat index b * (N + 1) + i,
    plus one trash slot S = B * (N + 1) for dummy rows. Node rows (one per agent that is ever active, grouped by
    type) and edge-bank rows (spatial edges grouped by ordered type pair, then one temporal edge per node grouped by
    type) live in grouped Layouts (trajkit.models.grouped), possibly with inactive dummy rows.
    """

    n_slots: int  # S (without the trash slot)
    n_agents: int  # N
    node: Layout
    node_slot: torch.Tensor  # [Rn] slot of each node row (dummies: trash slot)
    bank: Layout
    slot_a: torch.Tensor  # [Rb] the edge's target slot (spatial) or the node's slot (temporal); dummies: trash
    slot_b: torch.Tensor  # [Rb] the edge's source slot (both kinds); dummies: trash
    spatial: torch.Tensor  # [Rb] bool: a spatial edge row
    to_robot: torch.Tensor  # [Rb] bool: a spatial edge to the controlled agent
    temporal_row: torch.Tensor  # [Rn] bank row of each node's temporal edge (dummies: 0)
    nbr: torch.Tensor  # [Rn, D] bank rows of each node's outgoing spatial edges (padding: 0)
    nbr_valid: torch.Tensor  # [Rn, D] bool
    robot_slot: torch.Tensor  # [B]

    @property
    def in_a(self) -> torch.Tensor:
        """Index into cat(P_t, P_{t-1}) of the minuend of each edge input (target at t, or the node at t)."""
        return self.slot_a

    @property
    def in_b(self) -> torch.Tensor:
        """Index of the subtrahend (the source at t, or the node at t - 1)."""
        s1 = self.n_slots + 1
        return torch.where(self.spatial | ~self.bank.real, self.slot_b, self.slot_b + s1)


def build_plan(type_slot: torch.Tensor, node_any: torch.Tensor, robot_any: torch.Tensor, n_types: int,
               pair_ok: torch.Tensor | None = None, impl: str = "grouped") -> GraphPlan:
    """The graph of a batch: nodes that are ever active, and every ordered pair of them plus node -> robot.

    type_slot [B, N] type slot per agent; node_any [B, N] / robot_any [B] active at some step of the pass;
    pair_ok [B, N, N + 1] optional further restriction of the spatial edges (e.g. within the radius at some step).
    """
    dev = type_slot.device
    b, n = type_slot.shape
    m, k = n + 1, n_types
    trash = b * m
    nb, ni = node_any.nonzero(as_tuple=True)
    nt = type_slot[nb, ni]
    order = torch.argsort(nt, stable=True)
    nb, ni, nt = nb[order], ni[order], nt[order]
    node_layout, node_where = Layout.build(nt, k, impl)
    node_slot = torch.full((node_layout.n_rows,), trash, dtype=torch.long, device=dev)
    node_slot[node_where] = nb * m + ni
    row_of_slot = torch.full((trash + 1,), -1, dtype=torch.long, device=dev)
    row_of_slot[node_slot[node_where]] = node_where

    tgt_any = torch.cat([node_any, robot_any[:, None]], dim=1)  # [B, N+1]
    pair = node_any[:, :, None] & tgt_any[:, None, :]
    eye = torch.zeros(n, m, dtype=torch.bool, device=dev)
    eye[:, :n] = torch.eye(n, dtype=torch.bool, device=dev)
    pair &= ~eye
    if pair_ok is not None:
        pair &= pair_ok
    eb, ei, ej = pair.nonzero(as_tuple=True)
    dst_type = torch.where(ej == n, torch.full_like(ej, k), type_slot[eb, ej.clamp(max=max(n - 1, 0))])
    g = type_slot[eb, ei] * (k + 1) + dst_type
    order = torch.argsort(g, stable=True)
    eb, ei, ej, g = eb[order], ei[order], ej[order], g[order]
    n_spatial_groups = k * (k + 1)
    bank_layout, bank_where = Layout.build(torch.cat([g, n_spatial_groups + nt]), n_spatial_groups + k, impl)
    es = len(g)
    rb = bank_layout.n_rows
    slot_a = torch.full((rb,), trash, dtype=torch.long, device=dev)
    slot_b = torch.full((rb,), trash, dtype=torch.long, device=dev)
    slot_a[bank_where] = torch.cat([eb * m + ej, nb * m + ni])
    slot_b[bank_where] = torch.cat([eb * m + ei, nb * m + ni])
    spatial = torch.zeros(rb, dtype=torch.bool, device=dev)
    spatial[bank_where[:es]] = True
    to_robot = torch.zeros(rb, dtype=torch.bool, device=dev)
    to_robot[bank_where[:es]] = ej == n
    temporal_row = torch.zeros(node_layout.n_rows, dtype=torch.long, device=dev)
    temporal_row[node_where] = bank_where[es:]

    src_row = row_of_slot[eb * m + ei]  # node row of each spatial edge's source
    by_src = torch.argsort(src_row, stable=True)
    deg = torch.bincount(src_row, minlength=node_layout.n_rows)
    d = max(int(deg.max()) if es else 0, 1)
    start = torch.cumsum(deg, 0) - deg
    rank = torch.arange(es, device=dev) - start[src_row[by_src]]
    nbr = torch.zeros((node_layout.n_rows, d), dtype=torch.long, device=dev)
    nbr_valid = torch.zeros((node_layout.n_rows, d), dtype=torch.bool, device=dev)
    nbr[src_row[by_src], rank] = bank_where[:es][by_src]
    nbr_valid[src_row[by_src], rank] = True
    return GraphPlan(n_slots=trash, n_agents=n, node=node_layout, node_slot=node_slot, bank=bank_layout,
                     slot_a=slot_a, slot_b=slot_b, spatial=spatial, to_robot=to_robot, temporal_row=temporal_row,
                     nbr=nbr, nbr_valid=nbr_valid, robot_slot=torch.arange(b, device=dev) * m + n)


def gaussian_params(raw: torch.Tensor) -> torch.Tensor:
    """Raw outputs [..., 5] -> (mu_x, mu_y, sigma_x, sigma_y, rho): exp for the sigmas, tanh for rho."""
    return torch.cat([raw[..., :2], torch.exp(raw[..., 2:4].clamp(-10.0, 10.0)), torch.tanh(raw[..., 4:5])], dim=-1)


def draw(params: torch.Tensor, generator: torch.Generator | None, z: torch.Tensor | None = None) -> torch.Tensor:
    """One draw per row from bivariate Gaussians params [..., 5] -> [..., 2]; `z` [..., 2]: standard normal noise
    drawn beforehand (else drawn here from `generator`)."""
    if z is None:
        z = torch.randn((*params.shape[:-1], 2), generator=generator, dtype=params.dtype).to(params.device)
    rho = params[..., 4]
    x = params[..., 0] + params[..., 2] * z[..., 0]
    y = params[..., 1] + params[..., 3] * (rho * z[..., 0] + torch.sqrt((1 - rho**2).clamp(min=0)) * z[..., 1])
    return torch.stack([x, y], dim=-1)


def roll_noise(shape: tuple[int, ...], sample: bool, generator: torch.Generator | None, like: torch.Tensor
               ) -> torch.Tensor | None:
    """Standard normal noise [*shape, 2] for every draw of a sampled roll-out, drawn up front so that the torch path
    and the fused kernel consume one stream; None when not sampling or nothing is rolled out."""
    if not sample or not shape[0]:
        return None
    return torch.randn((*shape, 2), generator=generator, dtype=like.dtype).to(like.device)


def _tiny(x: torch.Tensor, w_rows: torch.Tensor, b_rows: torch.Tensor) -> torch.Tensor:
    """Per-row affine map of a 2-wide input: x [..., R, 2], w_rows [R, 2, O], b_rows [R, O] -> [..., R, O]."""
    return torch.addcmul(torch.addcmul(b_rows, x[..., 0:1], w_rows[:, 0]), x[..., 1:2], w_rows[:, 1])


class ResponseRNNNet(torch.nn.Module):
    """The ResponseRNN network over standardised coordinates (see the module docstring for the graph)."""

    def __init__(self, n_types: int, embed: int = 64, edge_hidden: int = 128, node_hidden: int = 64,
                 att_dim: int = 64, velocity: bool = False, impl: str = "grouped", residual: bool = False,
                 fused: bool = True):
        super().__init__()
        self.fused = fused  # inference on the CPU through the fused C++ roll-out (trajkit.models.fused)
        self.n_types = n_types
        self.velocity = velocity
        self.residual = residual and not velocity  # RRNN-Pos: mean = current position + output
        self.incremental = velocity or self.residual  # the output is a step from the current position
        self.impl = impl
        self.edge_hidden, self.node_hidden, self.att_dim = edge_hidden, node_hidden, att_dim
        n_edge_groups = n_types * (n_types + 1) + n_types
        self.edge_embed = GroupedLinear(n_edge_groups, 2, embed)
        self.edge_cell = GroupedLSTMCell(n_edge_groups, embed, edge_hidden)
        self.att_temporal = torch.nn.Parameter(uniform_(torch.empty(edge_hidden, att_dim), edge_hidden))
        self.att_spatial = torch.nn.Parameter(uniform_(torch.empty(edge_hidden, att_dim), edge_hidden))
        self.node_embed_x = GroupedLinear(n_types, 2, embed)
        self.node_embed_h = GroupedLinear(n_types, 2 * edge_hidden, embed)
        self.node_cell = GroupedLSTMCell(n_types, 2 * embed, node_hidden)
        self.head = GroupedLinear(n_types, node_hidden, 5)

    def _weights(self, bank: Layout, node: Layout) -> tuple[torch.Tensor, ...]:
        """The present groups' weights, each with its bias appended as an extra input row (the inputs get a ones
        column, so a step is one matmul with no separate bias pass), and the attention's bilinear form
        A = W_t W_s^T / sqrt(d_e).

        Without autograd they are cached per set of present groups, and recomputed when any parameter changed
        (its version counter moved), so repeated predictions do not copy weights again."""
        ec, nc = self.edge_cell, self.node_cell
        return inference_cached(self, (bank.key(), node.key()), lambda: (
            bank.select(with_bias_row(torch.cat([ec.w_ih, ec.w_hh], dim=1), ec.bias)),
            node.select(with_bias_row(torch.cat([nc.w_ih, nc.w_hh], dim=1), nc.bias)),
            node.select(with_bias_row(self.node_embed_h.weight, self.node_embed_h.bias)),
            node.select(self.head.weight),
            (self.att_temporal @ self.att_spatial.T) * (1.0 / math.sqrt(self.att_dim))))

    def run(self, plan: GraphPlan, pos: torch.Tensor, act: torch.Tensor, in_keep: torch.Tensor,
            in_scale: torch.Tensor, vscale: torch.Tensor, n_roll: int = 0, robot_roll: torch.Tensor | None = None,
            outputs_from: int = 0, sample: bool = False,
            generator: torch.Generator | None = None, start: tuple[list[torch.Tensor], torch.Tensor] | None = None,
            keep_state: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the graph over T0 given steps, then `n_roll` steps fed with its own predictions.

        `start` = (state [h_e, c_e, h_n, c_n], last output [Rn, 5]) skips the given steps (their states were computed
        elsewhere, e.g. once for k samples); `keep_state` stores the final (state, output) in `self.last_state`.

        pos [T0, S + 1, 2] standardised slot positions (robot slots hold R^{t+1}); act [T0, Rb] bank rows active;
        in_keep [T0, Rb] multiplier of each edge input (0 for an invalid displacement or an ablated robot input);
        in_scale [Rb, 2] per-row input scale (1 / vscale for temporal edges: displacements in velocity units);
        vscale [2] the velocity unit in standardised position units (RRNN-Vel and residual RRNN-Pos outputs are steps
        in it).
        Roll-out steps use robot_roll [n_roll, B, 2] (R^{t+1}), keep the activity of the last given step (the graph
        persists) and feed back the predicted mean (or a draw when `sample`). Returns raw outputs
        [T0 - outputs_from + n_roll, Rn, 5] (the next step after each given step from `outputs_from` on and after each
        roll-out step) and the positions fed back [n_roll, Rn, 2] (standardised).
        """
        t0 = pos.shape[0]
        bank, node = plan.bank, plan.node
        he, hn = self.edge_hidden, self.node_hidden
        rb, rn = bank.n_rows, node.n_rows
        w_e, w_n, w_nh, hd_w, att = self._weights(bank, node)
        # per-row weights of the 2-wide embeddings, once per pass
        ew_in, eb_in = bank.rows_of(self.edge_embed.weight), bank.rows_of(self.edge_embed.bias)
        nx_w, nx_b = node.rows_of(self.node_embed_x.weight), node.rows_of(self.node_embed_x.bias)
        hd_b = node.rows_of(self.head.bias)
        inplace = not torch.is_grad_enabled()

        def head(h: torch.Tensor) -> torch.Tensor:
            """Output layer of each node's type: h [Rn, Hn] or [T, Rn, Hn] -> [..., 5]."""
            if h.dim() == 3:
                if node.padded:
                    return node.mm_time(h, hd_w, hd_b)
                return torch.einsum("tri,rio->tro", h, node.rows_of(self.head.weight)) + hd_b
            if node.padded:
                return node.mm(h, hd_w, hd_b)
            return torch.baddbmm(hd_b[:, None], h[:, None], node.rows_of(self.head.weight)).squeeze(1)

        # inputs of every given step at once
        prev = torch.cat([pos[:1], pos[:-1]], dim=0)
        both = torch.cat([pos, prev], dim=1)  # [T0, 2(S+1), 2]
        in_a, in_b = plan.in_a, plan.in_b
        e_in = (both[:, in_a] - both[:, in_b]) * (in_keep[..., None] * in_scale)
        x_nodes = pos[:, plan.node_slot]
        act_nodes = act[:, plan.temporal_row] & node.real
        a_nbr = act[:, plan.nbr] & plan.nbr_valid  # [T0, Rn, D]
        m_scale = a_nbr.sum(dim=-1, keepdim=True).to(pos.dtype)  # m, number of active neighbours
        noise = roll_noise((n_roll, rn), sample, generator, pos)
        last = t0 - 1

        def roll_weights() -> torch.Tensor:
            """The edge-input embedding weights of the roll-out, input masks and scales folded in (persisting nodes
            always have a previous position during the roll-out: displacements are valid)."""
            keep_in = torch.where(plan.spatial, in_keep[last], bank.real.to(pos.dtype))[:, None] * in_scale
            return ew_in * keep_in[:, :, None]

        if self.fused and not (keep_state and n_roll) and fused.applies(pos):
            roll = []
            if n_roll:
                assert robot_roll is not None
                roll = [robot_roll, *_incidence_index(plan, rn), roll_weights(), x_nodes[last],
                        pos[last][plan.robot_slot], vscale, pos.new_zeros(0) if noise is None else noise]
            raw, fed_k, *final = fused.ops().rrnn_rollout(
                [w_e, w_n, w_nh, hd_w, att],
                [bank.segments(), node.segments(), plan.temporal_row, plan.nbr, hd_b, ew_in, eb_in, nx_w, nx_b],
                [e_in, x_nodes, act, act_nodes, a_nbr, m_scale[..., 0]], roll,
                [] if start is None else [*start[0], start[1]], outputs_from, n_roll, self.incremental)
            if keep_state:
                self.last_state = (final, raw[-1] if raw.shape[0] else head(final[2]))
            return raw, fed_k

        ones_e = bias_columns(rb, w_e.shape[1] - self.edge_cell.w_ih.shape[1] - he, pos)
        ones_n = bias_columns(rn, w_n.shape[1] - self.node_cell.w_ih.shape[1] - hn, pos)
        ones_nh = bias_columns(rn, w_nh.shape[1] - 2 * he, pos)
        neg = torch.zeros_like(a_nbr, dtype=pos.dtype).masked_fill(~a_nbr, -1e30)
        a_f = a_nbr.to(pos.dtype)
        full_e = act.all(dim=1).tolist()
        full_n = (act_nodes | ~node.real).all(dim=1).tolist()
        some_nbr = (a_nbr.any(dim=-1) | ~act_nodes).all(dim=1).tolist()
        all_nbr = a_nbr.flatten(1).all(dim=1).tolist()

        nbr_flat, d_nbr = plan.nbr.flatten(), plan.nbr.shape[1]

        def step(emb_e: torch.Tensor, t: int, emb_x: torch.Tensor, state: list[torch.Tensor]) -> None:
            h_e, c_e, h_n, c_n = state
            h1, c1 = lstm_pointwise(bank.mm(torch.cat([emb_e, h_e, ones_e], dim=1), w_e), c_e, he, inplace,
                                    self.fused)
            if full_e[t]:
                h_e, c_e = h1, c1
            else:
                keep = act[t][:, None]
                h_e, c_e = torch.where(keep, h1, h_e), torch.where(keep, c1, c_e)
            # attention of each node over its active outgoing spatial edges (scores scaled by m / sqrt(d_e))
            h_t = h_e.index_select(0, plan.temporal_row)
            vals = h_e.index_select(0, nbr_flat).view(rn, d_nbr, he)  # [Rn, D, He]
            u = (h_t @ att) * m_scale[t]
            scores = torch.bmm(vals, u[:, :, None]).squeeze(-1)
            w = torch.softmax(scores if all_nbr[t] else scores + neg[t], dim=1)
            if not some_nbr[t]:
                w = w * a_f[t]
            attended = torch.bmm(w[:, None], vals).squeeze(1)
            emb_h = torch.relu(node.mm(torch.cat([h_t, attended, ones_nh], dim=1), w_nh))
            h2, c2 = lstm_pointwise(node.mm(torch.cat([emb_x, emb_h, h_n, ones_n], dim=1), w_n), c_n, hn, inplace,
                                    self.fused)
            if full_n[t]:
                h_n, c_n = h2, c2
            else:
                keep_n = act_nodes[t][:, None]
                h_n, c_n = torch.where(keep_n, h2, h_n), torch.where(keep_n, c2, c_n)
            state[:] = [h_e, c_e, h_n, c_n]

        if start is None:
            emb_e_all = torch.relu(_tiny(e_in, ew_in, eb_in))  # [T0, Rb, E]
            emb_x_all = torch.relu(_tiny(x_nodes, nx_w, nx_b))  # [T0, Rn, E]
        state = [pos.new_zeros(rb, he), pos.new_zeros(rb, he), pos.new_zeros(rn, hn), pos.new_zeros(rn, hn)]
        hs: list[torch.Tensor] = []
        if start is None:
            emb_e_steps, emb_x_steps = emb_e_all.unbind(0), emb_x_all.unbind(0)  # one backward node, not one per step
            for t in range(t0):
                step(emb_e_steps[t], t, emb_x_steps[t], state)
                if t >= outputs_from:
                    hs.append(state[2])
            outs = [head(torch.stack(hs))] if hs else []
        else:
            state = list(start[0])
            outs = [start[1][None]]
        if keep_state:
            self.last_state = ([x for x in state], outs[0][-1] if outs else head(state[2]))
        fed: list[torch.Tensor] = []
        if n_roll:
            assert robot_roll is not None
            ew_roll = roll_weights()
            inc = _incidence(plan, rn)  # edge inputs = inc @ [nodes now, robots now, nodes before, robots before]
            out = outs[0][-1] if outs else head(state[2])
            x_prev, r_prev = x_nodes[last], pos[last][plan.robot_slot]
            for r in range(n_roll):
                mu = draw(gaussian_params(out), generator, noise[r]) if noise is not None else out[:, :2]
                new = torch.addcmul(x_prev, mu, vscale) if self.incremental else mu
                z = torch.cat([new, robot_roll[r], x_prev, r_prev], dim=0)
                e_in = inc @ z if isinstance(inc, torch.Tensor) else z[inc[0]] - z[inc[1]]
                step(torch.relu(_tiny(e_in, ew_roll, eb_in)), last, torch.relu(_tiny(new, nx_w, nx_b)), state)
                out = head(state[2])
                outs.append(out[None])
                fed.append(new)
                x_prev, r_prev = new, robot_roll[r]
        raw = torch.cat(outs, dim=0) if outs else pos.new_zeros(0, rn, 5)
        return raw, (torch.stack(fed) if fed else pos.new_zeros(0, rn, 2))


INCIDENCE_DENSE_LIMIT = 1 << 22
"""Largest dense edge-input matrix (entries) used in a roll-out; beyond it, two index lookups per step."""


def _incidence_index(plan: GraphPlan, n_node_rows: int) -> tuple[torch.Tensor, torch.Tensor]:
    """How each edge-bank row's input is made from z = [node rows now, robots now, node rows before, robots before]:
    z[plus] - z[minus] (dummy rows: some difference; they are never active)."""
    dev = plan.slot_a.device
    b = int(plan.robot_slot.shape[0])
    width = n_node_rows + b
    col = torch.zeros(plan.n_slots + 1, dtype=torch.long, device=dev)  # slot -> column of z (trash: 0)
    real = plan.node.real.nonzero().squeeze(1)
    col[plan.node_slot[real]] = real
    col[plan.robot_slot] = n_node_rows + torch.arange(b, device=dev)
    plus = col[plan.slot_a]
    minus = torch.where(plan.spatial, col[plan.slot_b], col[plan.slot_b] + width)
    return plus, minus


def _incidence(plan: GraphPlan, n_node_rows: int) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """The same as a dense +1/-1 matrix [Rb, len(z)] for small graphs (one matmul per step), else the indices."""
    dev = plan.slot_a.device
    plus, minus = _incidence_index(plan, n_node_rows)
    width = n_node_rows + int(plan.robot_slot.shape[0])
    real_e = plan.bank.real
    rb = int(plan.slot_a.shape[0])
    if rb * 2 * width > INCIDENCE_DENSE_LIMIT:
        return plus, minus
    inc = torch.zeros(rb, 2 * width, device=dev)
    rows = torch.arange(rb, device=dev)
    inc[rows[real_e], plus[real_e]] += 1.0
    inc[rows[real_e], minus[real_e]] -= 1.0
    return inc


# --- glue between Batch objects and the network --------------------------------------------------------------


def type_lookup(types: list[str], fallback: str) -> torch.Tensor:
    """[len(AGENT_TYPES)] long: the type slot of every schema type; an unseen type maps to `fallback`'s slot."""
    slot = {name: i for i, name in enumerate(types)}
    fb = slot[fallback]
    return torch.tensor([slot.get(name, fb) for name in AGENT_TYPES], dtype=torch.long)


@dataclass
class GraphInputs:
    """Standardised network inputs built from a Batch (see `graph_inputs`)."""

    plan: GraphPlan
    pos: torch.Tensor  # [T0, S + 1, 2]
    act: torch.Tensor  # [T0, Rb] edge-bank rows active
    in_keep: torch.Tensor  # [T0, Rb]
    in_scale: torch.Tensor  # [Rb, 2]
    vscale: torch.Tensor  # [2]

    def run(self, net: ResponseRNNNet, **kw: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """net.run on these inputs."""
        return net.run(self.plan, self.pos, self.act, self.in_keep, self.in_scale, self.vscale, **kw)


def graph_inputs(pos_m: torch.Tensor, mask: torch.Tensor, type_slot: torch.Tensor, robot_next_m: torch.Tensor,
                 robot_next_mask: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                 radius: float | None = None, zero_robot: bool = False, impl: str = "grouped",
                 vscale: torch.Tensor | None = None) -> GraphInputs:
    """Slot tensors for T0 given steps: agent positions pos_m [B, N, T0, 2] (metres) with mask [B, N, T0], and the
    robot's next planned position robot_next_m [B, T0, 2] (R^{t+1} for step t) with robot_next_mask [B, T0].
    vscale [2]: the velocity unit (per-step displacement scale) in standardised units; default 1."""
    b, n, t0, _ = pos_m.shape
    m = n + 1
    slots_m = torch.cat([pos_m, robot_next_m[:, None]], dim=1)  # [B, N+1, T0, 2]
    act3 = torch.cat([mask, robot_next_mask[:, None]], dim=1)  # [B, N+1, T0]
    pair_ok = None
    if radius is not None:
        d = torch.linalg.vector_norm(slots_m[:, None, :, :] - pos_m[:, :, None], dim=-1)  # [B, N, N+1, T0]
        pair_ok = ((d <= radius) & act3[:, None] & mask[:, :, None]).any(dim=-1)
    plan = build_plan(type_slot, mask.any(dim=-1), robot_next_mask.any(dim=-1), n_types, pair_ok, impl)
    s = b * m
    zeros = pos_m.new_zeros(t0, 1, 2)
    flat_m = torch.cat([slots_m.permute(2, 0, 1, 3).reshape(t0, s, 2), zeros], dim=1)  # [T0, S+1, 2]
    pos = (flat_m - mean) / std
    act_s = torch.cat([act3.permute(2, 0, 1).reshape(t0, s), act3.new_zeros(t0, 1)], dim=1)  # [T0, S+1]
    act = act_s[:, plan.slot_a] & act_s[:, plan.slot_b] & plan.bank.real
    if radius is not None:
        d_e = torch.linalg.vector_norm(flat_m[:, plan.slot_a] - flat_m[:, plan.slot_b], dim=-1)
        act &= (d_e <= radius) | ~plan.spatial
    prev_act = torch.cat([torch.zeros_like(act_s[:1]), act_s[:-1]], dim=0)
    disp_ok = act_s[:, plan.slot_a] & prev_act[:, plan.slot_a] & ~plan.spatial & plan.bank.real
    keep = plan.spatial & ~(plan.to_robot & zero_robot)
    in_keep = (keep | disp_ok).to(pos.dtype)
    vscale = torch.ones(2, dtype=pos.dtype, device=pos.device) if vscale is None else vscale.to(pos)
    in_scale = torch.where(plan.spatial[:, None], torch.ones_like(vscale), 1.0 / vscale)
    return GraphInputs(plan=plan, pos=pos, act=act, in_keep=in_keep, in_scale=in_scale, vscale=vscale)


def batch_graph(batch: Batch, lookup: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                steps: int, radius: float | None = None, zero_robot: bool = False, impl: str = "grouped",
                vscale: torch.Tensor | None = None) -> GraphInputs:
    """Graph inputs for the first `steps` steps of a batch (the robot's node at step t holds R^{t+1})."""
    return graph_inputs(batch.pos[:, :, :steps], batch.mask[:, :, :steps], lookup.to(batch.types.device)[batch.types],
                        batch.robot_pos[:, 1 : steps + 1], batch.robot_mask[:, 1 : steps + 1], n_types, mean, std,
                        radius, zero_robot, impl, vscale)


def node_index(plan: GraphPlan) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The real node rows of the plan, and their (window, agent) index."""
    rows = plan.node.real.nonzero().squeeze(1)
    slot = plan.node_slot[rows]
    m = plan.n_agents + 1
    return rows, slot // m, slot % m


def shared_start(net: ResponseRNNNet, batch: Batch, k: int, gi_k: GraphInputs, **graph_kw: Any
                 ) -> tuple[list[torch.Tensor], torch.Tensor]:
    """The states after the observed steps for `repeat_batch(batch, k)` (whose graph inputs are `gi_k`), computed
    once on `batch` and copied to the k copies' rows: the observation is the same for every sample."""
    obs = batch.obs_len
    gi = batch_graph(batch, steps=obs, impl=net.impl, n_types=net.n_types, **graph_kw)
    gi.run(net, outputs_from=obs - 1, keep_state=True)
    (h_e, c_e, h_n, c_n), out = net.last_state
    p1, pk = gi.plan, gi_k.plan
    s1 = p1.n_slots
    dev = h_e.device

    def orig(slot: torch.Tensor) -> torch.Tensor:  # a copy's slot -> the original slot (trash -> trash)
        return torch.where(slot == pk.n_slots, torch.full_like(slot, s1), slot % s1)

    row_of_slot = torch.zeros(s1 + 1, dtype=torch.long, device=dev)
    real_n = p1.node.real.nonzero().squeeze(1)
    row_of_slot[p1.node_slot[real_n]] = real_n
    node_map = torch.where(pk.node.real, row_of_slot[orig(pk.node_slot)], 0)
    real_b = p1.bank.real.nonzero().squeeze(1)
    keys = p1.slot_a[real_b] * (s1 + 1) + p1.slot_b[real_b]
    order = torch.argsort(keys)
    keys_k = orig(pk.slot_a) * (s1 + 1) + orig(pk.slot_b)
    pos_k = torch.searchsorted(keys[order], keys_k).clamp(max=max(len(keys) - 1, 0))
    bank_map = torch.where(pk.bank.real, real_b[order][pos_k] if len(keys) else torch.zeros_like(pos_k), 0)
    return [h_e[bank_map], c_e[bank_map], h_n[node_map], c_n[node_map]], out[node_map]


def rollout(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
            radius: float | None = None, zero_robot: bool = False, vscale: torch.Tensor | None = None,
            sample: bool = False, generator: torch.Generator | None = None, shared: tuple[Batch, int] | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Predict batch.pred_len steps from the observed steps and the robot's plan: (Prediction params [B, N, P, 5]
    in metres, and the fed-back trajectory [B, N, P, 2] in metres: the means, or one draw when `sample`).
    vscale [2]: the velocity unit in standardised units (RRNN-Vel outputs are in it)."""
    obs, pred = batch.obs_len, batch.pred_len
    b, n = batch.types.shape
    gi = batch_graph(batch, lookup, net.n_types, mean, std, obs, radius, zero_robot, net.impl, vscale)
    start = None
    if shared is not None:  # batch = repeat_batch(shared[0], shared[1]): run the observed steps once
        start = shared_start(net, shared[0], shared[1], gi, lookup=lookup, mean=mean, std=std, radius=radius,
                             zero_robot=zero_robot, vscale=vscale)
    vscale = gi.vscale
    robot_roll = ((batch.robot_pos[:, obs + 1 : obs + pred] - mean) / std).transpose(0, 1)
    raw, fed = gi.run(net, n_roll=pred - 1, robot_roll=robot_roll, outputs_from=obs - 1, sample=sample,
                      generator=generator, start=start)
    rows, wb, wi = node_index(gi.plan)
    p = gaussian_params(raw[:, rows])  # [P, Nn, 5] standardised
    fed = fed[:, rows]
    last_obs = (batch.pos[wb, wi, obs - 1] - mean) / std  # [Nn, 2]
    final = draw(p[-1], generator) if sample else p[-1, :, :2]
    if net.incremental:  # outputs are steps (velocity units) from the previous, fed-back position
        before = torch.cat([last_obs[None], fed], dim=0)  # [P, Nn, 2] the position each step starts from
        final = before[-1] + final * vscale
        if net.residual:  # RRNN-Pos: the Gaussians of the positions themselves
            p = torch.cat([torch.addcmul(before, p[..., :2], vscale), p[..., 2:4] * vscale, p[..., 4:]], dim=-1)
    path = torch.cat([fed, final[None]], dim=0)  # [P, Nn, 2] standardised
    p = p.transpose(0, 1)  # [Nn, P, 5]
    if net.velocity:  # one-step displacement Gaussians -> Gaussians of the position (covariances add)
        unit = vscale * std  # metres per velocity unit
        cov = cumulative_gaussian(p[..., :2] * unit, p[..., 2:4] * unit, p[..., 4])
        params_m = torch.cat([path.transpose(0, 1) * std + mean, cov[..., 2:]], dim=-1)
    else:
        sig = p[..., 2:4] * std
        params_m = torch.cat([p[..., :2] * std + mean, sig, p[..., 4:5]], dim=-1)
    out = default_params(b, n, pred, batch.pos)
    out[wb, wi] = params_m
    traj = torch.zeros(b, n, pred, 2, dtype=batch.pos.dtype, device=batch.pos.device)
    traj[wb, wi] = (path * std + mean).transpose(0, 1)
    # agents not present at the last observed step are not predicted (they keep the defaults)
    gone = ~batch.mask[:, :, obs - 1]
    out[gone] = default_params(1, 1, pred, batch.pos)[0, 0]
    traj[gone] = 0
    return out, traj


def default_params(b: int, n: int, pred: int, like: torch.Tensor) -> torch.Tensor:
    """Placeholder Gaussians [b, n, pred, 5] (mean 0, sigma 1 m, rho 0) for slots that are not predicted."""
    out = like.new_zeros(b, n, pred, 5)
    out[..., 2:4] = 1.0
    return out


def teacher_forced_loss(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor,
                        std: torch.Tensor, radius: float | None = None, zero_robot: bool = False,
                        vscale: torch.Tensor | None = None, slow_speed: float = 0.1, slow_weight: float = 0.2,
                        hz: float = 15.0) -> torch.Tensor:
    """Training loss: each step t of the window predicts step t+1 from the true positions up to t (teacher forcing).

    NLL of positions (RRNN-Pos) or of displacements weighted by alpha = 1 above `slow_speed` m/s and `slow_weight`
    below (RRNN-Vel); only agents present in at least 50% of the observed steps count.
    """
    t = batch.pos.shape[2]
    gi = batch_graph(batch, lookup, net.n_types, mean, std, t - 1, radius, zero_robot, net.impl, vscale)
    raw, _ = gi.run(net)  # [T-1, Rn, 5]
    rows, wb, wi = node_index(gi.plan)
    p = gaussian_params(raw[:, rows])
    x_m = batch.pos[wb, wi].transpose(0, 1)  # [T, Nn, 2]
    present = batch.mask[wb, wi].transpose(0, 1)  # [T, Nn]
    counted = batch.mask[wb, wi, : batch.obs_len].float().mean(dim=1) >= 0.5  # [Nn]
    valid = present[:-1] & present[1:] & counted[None]
    x = (x_m - mean) / std
    # outputs that are steps (RRNN-Vel, residual RRNN-Pos) are scored on the step in velocity units; for the residual
    # form that is the position NLL up to a constant
    nll = bivariate_nll(p, (x[1:] - x[:-1]) / gi.vscale if net.incremental else x[1:])
    if net.velocity:
        speed = torch.linalg.vector_norm(x_m[1:] - x_m[:-1], dim=-1) * hz
        weight = torch.where(speed > slow_speed, 1.0, slow_weight) * valid
    else:
        weight = valid.to(p.dtype)
    return (nll * weight).sum() / valid.sum().clamp(min=1)


# --- the zoo models ------------------------------------------------------------------------------------------


def training_types(train: Any, max_windows: int = 20000) -> dict[str, int]:
    """Row counts of the non-controlled agent types in (up to `max_windows` of) the training windows."""
    sub = train.limit(max_windows, seed=0)
    rows = sub.rows
    lengths = sub.row_end - sub.row_start
    if not len(lengths) or int(lengths.sum()) == 0:
        return {}
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    ridx = np.arange(int(lengths.sum()), dtype=np.int64) - first + np.repeat(sub.row_start, lengths)
    t = rows.types[ridx][~rows.controlled[ridx]]
    counts = np.bincount(t, minlength=len(AGENT_TYPES))
    return {AGENT_TYPES[i]: int(c) for i, c in enumerate(counts) if c > 0}


MAX_EDGES_PER_PASS = 60000
"""Prediction and sampling split a batch into passes of at most about this many edges (bounded memory)."""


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


class _ResponseRNNModel(TorchTrajectoryModel):
    """ResponseRNN as a zoo model; subclasses fix the output variant (positions or velocities)."""

    velocity: ClassVar[bool] = False
    default_config: ClassVar[dict[str, Any]] = {
        "embed": 64,  # ReLU embeddings of edge inputs and node inputs
        "edge_hidden": 128,  # edge LSTM size
        "node_hidden": 64,  # node LSTM size
        "att_dim": 64,  # attention dimension d_e
        "radius": 0.0,  # spatial edges only between agents closer than this (metres); 0 = every pair
        "types": [],  # node types (schema names); [] = the types of the training windows
        "fallback_type": "",  # type used for unseen types; "" = the most frequent training type
        "zero_robot": False,  # ablation: the robot's planned-position input is zeroed (edges to it get 0 offsets)
        "impl": "grouped",  # "grouped": one call for all type pairs per step; "loop": one call per type pair
        "fused": True,  # predictions on the CPU run the fused C++ roll-out (same numbers, fewer calls)
        "residual": True,  # RRNN-Pos: the mean is the current position + the output (False: absolute positions)
        "slow_speed": 0.1,  # RRNN-Vel loss weighting: agents slower than this (m/s) ...
        "slow_weight": 0.2,  # ... weigh this much
    }

    def _types(self) -> tuple[list[str], str]:
        types = list(self.config["types"]) or list(self.extra.get("types", [])) or ["pedestrian"]
        unknown = [t for t in types if t not in AGENT_TYPES]
        if unknown:
            raise TrajkitError(f"model {self.name!r}: unknown agent type(s) {unknown}; known: {', '.join(AGENT_TYPES)}")
        fb = self.config["fallback_type"] or self.extra.get("fallback_type") or types[0]
        if fb not in types:
            raise TrajkitError(f"model {self.name!r}: fallback_type {fb!r} is not one of its types {types}")
        return types, fb

    def build(self) -> torch.nn.Module:
        types, fb = self._types()
        self._lookup = type_lookup(types, fb)
        c = self.config
        return ResponseRNNNet(len(types), int(c["embed"]), int(c["edge_hidden"]), int(c["node_hidden"]),
                              int(c["att_dim"]), velocity=self.velocity, impl=str(c["impl"]),
                              residual=bool(c["residual"]), fused=bool(c["fused"]))

    def prepare(self, train: Any) -> None:
        """Take the node types (and the fallback for unseen ones) from the training windows; rebuild the network."""
        counts = training_types(train)
        if not self.config["types"]:
            self.extra["types"] = [t for t in AGENT_TYPES if t in counts] or ["pedestrian"]
        types = list(self.config["types"]) or self.extra["types"]
        seen = {t: counts.get(t, 0) for t in types}
        self.extra["fallback_type"] = max(seen, key=lambda t: (seen[t], -types.index(t)))
        self.extra["type_counts"] = counts
        self.extra["motion_std"] = displacement_scale(train)
        self.net = self.build()
        self.net.to(self.device)

    def load_state(self, state: dict[str, torch.Tensor], source: str) -> None:
        self.net = self.build()  # the types live in `extra`, which load sets before the weights
        self.net.to(self.device)
        super().load_state(state, source)

    @property
    def _radius(self) -> float | None:
        r = float(self.config["radius"])
        return r if r > 0 else None

    def _args(self) -> dict[str, Any]:
        motion = torch.tensor(self.extra.get("motion_std", self.stats["std"]), dtype=torch.float32, device=self.device)
        return {"lookup": self._lookup, "mean": self.mean_t, "std": self.std_t, "radius": self._radius,
                "vscale": motion / self.std_t,
                "zero_robot": bool(self.config["zero_robot"])}

    def loss(self, batch: Batch) -> torch.Tensor:
        """Teacher-forced NLL over every step of the window (see teacher_forced_loss)."""
        return teacher_forced_loss(self.net, batch, **self._args(), slow_speed=float(self.config["slow_speed"]),
                                   slow_weight=float(self.config["slow_weight"]))

    @torch.inference_mode()
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Roll the graph out over batch.pred_len steps, feeding back the predicted means and the robot's plan."""
        self.eval_mode()
        batch = batch.to(self.device).with_robot_future(robot_future)
        parts = [rollout(self.net, slice_batch(batch, sl), **self._args())[0]
                 for sl in window_chunks(batch, MAX_EDGES_PER_PASS)]
        return Prediction(params=torch.cat(parts, dim=0))

    @torch.inference_mode()
    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0
               ) -> torch.Tensor:
        """k roll-outs per window, each feeding back a draw from the predicted Gaussian: [k, B, N, P, 2] metres."""
        self.eval_mode()
        batch = batch.to(self.device).with_robot_future(robot_future)
        g = torch.Generator().manual_seed(seed)
        parts = []
        for sl in window_chunks(batch, max(MAX_EDGES_PER_PASS // max(k, 1), 1)):
            sub = slice_batch(batch, sl)
            _, traj = rollout(self.net, repeat_batch(sub, k), **self._args(), sample=True, generator=g,
                              shared=(sub, k))
            parts.append(traj.view(k, sub.size, *traj.shape[1:]))
        return torch.cat(parts, dim=1)


@zoo.register("rrnn_vel")
class RRNNVel(_ResponseRNNModel):
    """ResponseRNN predicting velocities (per-step displacements); speed-weighted NLL."""

    display_name = "RRNN-Vel"
    velocity = True


@zoo.register("rrnn_pos")
class RRNNPos(_ResponseRNNModel):
    """ResponseRNN predicting positions; NLL of positions."""

    display_name = "RRNN-Pos"
    velocity = False
