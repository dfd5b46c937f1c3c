"""The ResponseRNN network over standardised coordinates: node, spatial-edge and temporal-edge LSTMs grouped by
type, attention over a node's edges, and the observed steps then the fed-back roll-out in one `run`."""

from __future__ import annotations

import math

import torch

from trajkit.models.gaussian import draw, params_from_raw, roll_noise
from trajkit.models.kernels import fused
from trajkit.models.kernels.grouped import (
    GroupedLinear,
    GroupedLSTMCell,
    Layout,
    bias_columns,
    inference_cached,
    lstm_pointwise,
    uniform_,
    with_bias_row,
)
from trajkit.models.response_rnn.graph import GraphPlan, _incidence, _incidence_index


def _kept(full: bool, active: torch.Tensor, new: tuple[torch.Tensor, torch.Tensor],
          old: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The LSTM state (h, c): the new one on active rows, the old one elsewhere (inactive nodes and edges keep their
    state); `full` says every row is active (no masking needed)."""
    if full:
        return new
    keep = active[:, None]
    return torch.where(keep, new[0], old[0]), torch.where(keep, new[1], old[1])


def _tiny(x: torch.Tensor, w_rows: torch.Tensor, b_rows: torch.Tensor) -> torch.Tensor:
    """Per-row affine map of a 2-wide input: x [..., R, 2], w_rows [R, 2, O], b_rows [R, O] -> [..., R, O]."""
    return torch.addcmul(torch.addcmul(b_rows, x[..., 0:1], w_rows[:, 0]), x[..., 1:2], w_rows[:, 1])


class ResponseRNNNet(torch.nn.Module):
    """The ResponseRNN network over standardised coordinates (see the module docstring for the graph)."""

    def __init__(self, n_types: int, embed: int = 64, edge_hidden: int = 128, node_hidden: int = 64,
                 att_dim: int = 64, velocity: bool = False, impl: str = "grouped", residual: bool = False,
                 fused: bool = True):
        super().__init__()
        self.fused = fused  # inference on the CPU through the fused C++ roll-out (trajkit.models.kernels.fused)
        self.bf16 = False  # the fused roll-out's large products in bfloat16 (ResponseRNN.set_precision; inference only)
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
            keep_state: bool = False, resume: tuple[int, list[torch.Tensor]] | None = None,
            roll_act: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the graph over T0 given steps, then `n_roll` steps fed with its own predictions.

        `start` = (state [h_e, c_e, h_n, c_n], last output [Rn, 5]) skips the given steps (their states were computed
        elsewhere, e.g. once for k samples); `keep_state` stores the final (state, output) in `self.last_state`.
        `resume` = (t, state [h_e, c_e, h_n, c_n]): the state after the given steps before t, computed elsewhere (e.g.
        once for every candidate robot path, `model.branch_state`); the given steps from t on run from it.

        pos [T0, S + 1, 2] standardised slot positions (robot slots hold R^{t+1}); act [T0, Rb] bank rows active;
        in_keep [T0, Rb] multiplier of each edge input (0 for an invalid displacement or an ablated robot input);
        in_scale [Rb, 2] per-row input scale (1 / vscale for temporal edges: displacements in velocity units);
        vscale [2] the velocity unit in standardised position units (RRNN-Vel and residual RRNN-Pos outputs are steps
        in it).
        Roll-out steps use robot_roll [n_roll, B, 2] (R^{t+1}), keep the activity of the last given step (the graph
        persists) except where `roll_act` [n_roll, Rb] gives each roll-out step's (the robot's edges follow its
        per-step presence: graph.roll_activity), and feed back the predicted mean (or a draw when `sample`).
        Returns raw outputs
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
        n_given = act.shape[0]
        if n_roll and roll_act is not None:  # the roll-out steps' own activity after the given steps (index t0 + r);
            act = torch.cat([act, roll_act], dim=0)  # without it every roll-out step reads the last given step's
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

        t_from = 0 if resume is None or start is not None else resume[0]
        if self.fused and not (keep_state and n_roll) and fused.applies(pos, self):
            roll = []
            if n_roll:
                assert robot_roll is not None
                roll = [robot_roll, *_incidence_index(plan, rn), roll_weights(), x_nodes[last],
                        pos[last][plan.robot_slot], vscale, pos.new_zeros(0) if noise is None else noise]
                if roll_act is not None:  # per-step activity of the roll-out (edges to the robot)
                    roll += [act[t0:], a_nbr[t0:], m_scale[t0:, :, 0]]
            raw, fed_k, *final = fused.ops().rrnn_rollout(
                [w_e, w_n, w_nh, hd_w, att],
                [bank.segments(), node.segments(), plan.temporal_row, plan.nbr, hd_b, ew_in, eb_in, nx_w, nx_b],
                [x[t_from:n_given] for x in (e_in, x_nodes, act, act_nodes, a_nbr, m_scale[..., 0])], roll,
                [*start[0], start[1]] if start is not None else [] if resume is None else list(resume[1]),
                max(outputs_from - t_from, 0), n_roll, self.incremental, self.bf16)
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
            h_e, c_e = _kept(full_e[t], act[t], (h1, c1), (h_e, c_e))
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
            h_n, c_n = _kept(full_n[t], act_nodes[t], (h2, c2), (h_n, c_n))
            state[:] = [h_e, c_e, h_n, c_n]

        if start is None:
            emb_e_all = torch.relu(_tiny(e_in[t_from:], ew_in, eb_in))  # [T0 - t_from, Rb, E]
            emb_x_all = torch.relu(_tiny(x_nodes[t_from:], nx_w, nx_b))  # [T0 - t_from, Rn, E]
        state = [pos.new_zeros(rb, he), pos.new_zeros(rb, he), pos.new_zeros(rn, hn), pos.new_zeros(rn, hn)]
        if resume is not None and start is None:
            state = [x.clone() for x in resume[1]]
        hs: list[torch.Tensor] = []
        if start is None:
            emb_e_steps, emb_x_steps = emb_e_all.unbind(0), emb_x_all.unbind(0)  # one backward node, not one per step
            for t in range(t_from, t0):
                step(emb_e_steps[t - t_from], t, emb_x_steps[t - t_from], state)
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
                mu = draw(params_from_raw(out), generator, noise[r]) if noise is not None else out[:, :2]
                new = torch.addcmul(x_prev, mu, vscale) if self.incremental else mu
                z = torch.cat([new, robot_roll[r], x_prev, r_prev], dim=0)
                e_in = inc @ z if isinstance(inc, torch.Tensor) else z[inc[0]] - z[inc[1]]
                step(torch.relu(_tiny(e_in, ew_roll, eb_in)), last if roll_act is None else t0 + r,
                     torch.relu(_tiny(new, nx_w, nx_b)), state)
                out = head(state[2])
                outs.append(out[None])
                fed.append(new)
                x_prev, r_prev = new, robot_roll[r]
        raw = torch.cat(outs, dim=0) if outs else pos.new_zeros(0, rn, 5)
        return raw, (torch.stack(fed) if fed else pos.new_zeros(0, rn, 2))


