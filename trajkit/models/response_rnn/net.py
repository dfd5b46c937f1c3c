"""The ResponseRNN network over standardised coordinates: node, spatial-edge and temporal-edge LSTMs grouped by
type, attention over a node's edges, and the observed steps then the fed-back roll-out in one `run`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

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
from trajkit.models.response_rnn.graph import GraphInputs, GraphPlan, incidence, incidence_index

Step = Callable[[torch.Tensor, int, torch.Tensor, list[torch.Tensor]], None]
"""One step of the torch path: step(edge embeddings [Rb, E], activity index t, node embeddings [Rn, E], state)."""


@dataclass(frozen=True)
class RollOut:
    """The roll-out after the given steps: `steps` steps, each fed with the network's own prediction."""

    steps: int
    robot: torch.Tensor  # [steps, B, 2] the robot's standardised planned positions fed at each step (R^{t+1})
    sample: bool = False  # feed back a draw from each predicted Gaussian (else its mean)
    generator: torch.Generator | None = None  # the draws' random stream


@dataclass(frozen=True)
class Start:
    """A state [h_e, c_e, h_n, c_n] computed elsewhere that a pass starts from.

    With `out` (the last output [Rn, 5]) it is the state after every given step, which are skipped (e.g. computed
    once for k samples: model.shared_start). Without, it is the state after the given steps before `step`, and the
    given steps from `step` on run from it (e.g. computed once for every candidate robot path: model.branch_state)."""

    state: list[torch.Tensor]
    step: int = 0
    out: torch.Tensor | None = None


class _Pass(NamedTuple):
    """What the steps of one pass read, computed once before them (ResponseRNNNet._prepare)."""

    w_e: torch.Tensor  # the present groups' weights with bias rows and the attention's form (_weights)
    w_n: torch.Tensor
    w_nh: torch.Tensor
    hd_w: torch.Tensor
    att: torch.Tensor
    ew_in: torch.Tensor  # per-row weights and biases of the 2-wide edge and node embeddings, and the head's bias
    eb_in: torch.Tensor
    nx_w: torch.Tensor
    nx_b: torch.Tensor
    hd_b: torch.Tensor
    e_in: torch.Tensor  # [T0, Rb, 2] edge inputs of the given steps
    x_nodes: torch.Tensor  # [T0, Rn, 2] node inputs of the given steps
    act: torch.Tensor  # [T0 (+ R), Rb] edge activity of the given steps (and the roll-out's own, after them)
    act_nodes: torch.Tensor  # [T0 (+ R), Rn] node activity
    a_nbr: torch.Tensor  # [T0 (+ R), Rn, D] each node's active outgoing spatial edges
    m_scale: torch.Tensor  # [T0 (+ R), Rn, 1] their number
    noise: torch.Tensor | None  # [R, Rn, 2] the roll-out's standard normal draws (roll_noise), or None
    t_from: int  # the first given step run here (a Start's `step`)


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

    def run(self, gi: GraphInputs, outputs_from: int = 0, roll: RollOut | None = None, start: Start | None = None,
            keep_state: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the graph over the T0 given steps of `gi` (graph.GraphInputs), then `roll.steps` steps fed with its
        own predictions.

        The roll-out steps keep the activity of the last given step (the graph persists) except where `gi.roll_act`
        [R, Rb] gives each roll-out step's (the robot's edges follow its per-step presence: graph.roll_activity).
        `start` begins the pass from a state computed elsewhere (see Start); `keep_state` stores the final (state
        [h_e, c_e, h_n, c_n], last output [Rn, 5]) in `self.last_state`. Returns raw outputs
        [T0 - outputs_from + R, Rn, 5] (the next step after each given step from `outputs_from` on and after each
        roll-out step) and the positions fed back [R, Rn, 2] (standardised).

        Steps: the weights and inputs of every step at once (`_prepare`), then either the fused C++ pass
        (`_fused_pass`, inference on the CPU) or the torch given-step loop (`_given_steps`) and roll-out loop
        (`_roll_out`), both over one step function (`_stepper`).
        """
        if roll is not None and not roll.steps:
            roll = None
        p = self._prepare(gi, roll, start)
        if self.fused and not (keep_state and roll is not None) and fused.applies(gi.pos, self):
            return self._fused_pass(gi, p, roll, start, outputs_from, keep_state)
        rn = gi.plan.node.n_rows
        head = self._head_fn(gi.plan, p)
        step = self._stepper(gi, p)
        state, outs = self._given_steps(step, head, gi, p, start, outputs_from)
        if keep_state:
            self.last_state = ([x for x in state], outs[0][-1] if outs else head(state[2]))
        fed = [] if roll is None else self._roll_out(step, head, gi, p, roll, state, outs)
        raw = torch.cat(outs, dim=0) if outs else gi.pos.new_zeros(0, rn, 5)
        return raw, (torch.stack(fed) if fed else gi.pos.new_zeros(0, rn, 2))

    def _prepare(self, gi: GraphInputs, roll: RollOut | None, start: Start | None) -> _Pass:
        """What every step of a pass reads, computed once before the steps (see _Pass)."""
        plan, pos = gi.plan, gi.pos
        bank, node = plan.bank, plan.node
        w_e, w_n, w_nh, hd_w, att = self._weights(bank, node)
        # inputs of every given step at once
        prev = torch.cat([pos[:1], pos[:-1]], dim=0)
        both = torch.cat([pos, prev], dim=1)  # [T0, 2(S+1), 2]
        e_in = (both[:, plan.in_a] - both[:, plan.in_b]) * (gi.in_keep[..., None] * gi.in_scale)
        act = gi.act
        if roll is not None and gi.roll_act is not None:  # the roll-out steps' own activity after the given steps
            act = torch.cat([act, gi.roll_act], dim=0)  # (index t0 + r); without it every one reads the last given's
        a_nbr = act[:, plan.nbr] & plan.nbr_valid  # [T0, Rn, D]
        return _Pass(
            w_e=w_e, w_n=w_n, w_nh=w_nh, hd_w=hd_w, att=att,
            # per-row weights of the 2-wide embeddings, once per pass
            ew_in=bank.rows_of(self.edge_embed.weight), eb_in=bank.rows_of(self.edge_embed.bias),
            nx_w=node.rows_of(self.node_embed_x.weight), nx_b=node.rows_of(self.node_embed_x.bias),
            hd_b=node.rows_of(self.head.bias),
            e_in=e_in, x_nodes=pos[:, plan.node_slot], act=act, act_nodes=act[:, plan.temporal_row] & node.real,
            a_nbr=a_nbr, m_scale=a_nbr.sum(dim=-1, keepdim=True).to(pos.dtype),  # m, number of active neighbours
            noise=None if roll is None else roll_noise((roll.steps, node.n_rows), roll.sample, roll.generator, pos),
            t_from=0 if start is None or start.out is not None else start.step)

    def _head_fn(self, plan: GraphPlan, p: _Pass) -> Callable[[torch.Tensor], torch.Tensor]:
        """The output layer of each node's type: h [Rn, Hn] or [T, Rn, Hn] -> [..., 5]."""
        node, hd_w, hd_b = plan.node, p.hd_w, p.hd_b

        def head(h: torch.Tensor) -> torch.Tensor:
            if h.dim() == 3:
                if node.padded:
                    return node.mm_time(h, hd_w, hd_b)
                return torch.einsum("tri,rio->tro", h, node.rows_of(self.head.weight)) + hd_b
            if node.padded:
                return node.mm(h, hd_w, hd_b)
            return torch.baddbmm(hd_b[:, None], h[:, None], node.rows_of(self.head.weight)).squeeze(1)

        return head

    def _fused_pass(self, gi: GraphInputs, p: _Pass, roll: RollOut | None, start: Start | None, outputs_from: int,
                    keep_state: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """The whole pass in one call of the fused C++ roll-out (trajkit.models.kernels.fused): what the torch path
        computes, without autograd."""
        plan, pos = gi.plan, gi.pos
        bank, node = plan.bank, plan.node
        t0, n_given, last = pos.shape[0], gi.act.shape[0], pos.shape[0] - 1
        rolled: list[torch.Tensor] = []
        if roll is not None:
            rolled = [roll.robot, *incidence_index(plan, node.n_rows), _roll_weights(gi, p), p.x_nodes[last],
                      pos[last][plan.robot_slot], gi.vscale, pos.new_zeros(0) if p.noise is None else p.noise]
            if gi.roll_act is not None:  # per-step activity of the roll-out (edges to the robot)
                rolled += [p.act[t0:], p.a_nbr[t0:], p.m_scale[t0:, :, 0]]
        t_from = p.t_from
        begin = [] if start is None else list(start.state) if start.out is None else [*start.state, start.out]
        raw, fed_k, *final = fused.ops().rrnn_rollout(
            [p.w_e, p.w_n, p.w_nh, p.hd_w, p.att],
            [bank.segments(), node.segments(), plan.temporal_row, plan.nbr, p.hd_b, p.ew_in, p.eb_in, p.nx_w, p.nx_b],
            [x[t_from:n_given] for x in (p.e_in, p.x_nodes, p.act, p.act_nodes, p.a_nbr, p.m_scale[..., 0])], rolled,
            begin, max(outputs_from - t_from, 0), 0 if roll is None else roll.steps, self.incremental, self.bf16)
        if keep_state:
            self.last_state = (final, raw[-1] if raw.shape[0] else self._head_fn(plan, p)(final[2]))
        return raw, fed_k

    def _stepper(self, gi: GraphInputs, p: _Pass) -> Step:
        """The torch path's step function step(emb_e, t, emb_x, state): one step of the edge LSTMs, the attention
        and the node LSTMs, updating state [h_e, c_e, h_n, c_n] in place; t indexes the activity of `p`. Everything
        it reads per step is computed here once (masks, ones columns, Python lists of the per-step all-active
        flags)."""
        plan, pos = gi.plan, gi.pos
        bank, node = plan.bank, plan.node
        he, hn = self.edge_hidden, self.node_hidden
        rn = node.n_rows
        w_e, w_n, w_nh, att = p.w_e, p.w_n, p.w_nh, p.att
        act, act_nodes, a_nbr, m_scale = p.act, p.act_nodes, p.a_nbr, p.m_scale
        inplace, fused_pointwise = not torch.is_grad_enabled(), self.fused
        ones_e = bias_columns(bank.n_rows, w_e.shape[1] - self.edge_cell.w_ih.shape[1] - he, pos)
        ones_n = bias_columns(rn, w_n.shape[1] - self.node_cell.w_ih.shape[1] - hn, pos)
        ones_nh = bias_columns(rn, w_nh.shape[1] - 2 * he, pos)
        neg = torch.zeros_like(a_nbr, dtype=pos.dtype).masked_fill(~a_nbr, -1e30)
        a_f = a_nbr.to(pos.dtype)
        full_e = act.all(dim=1).tolist()
        full_n = (act_nodes | ~node.real).all(dim=1).tolist()
        some_nbr = (a_nbr.any(dim=-1) | ~act_nodes).all(dim=1).tolist()
        all_nbr = a_nbr.flatten(1).all(dim=1).tolist()
        temporal_row, nbr_flat, d_nbr = plan.temporal_row, plan.nbr.flatten(), plan.nbr.shape[1]

        def step(emb_e: torch.Tensor, t: int, emb_x: torch.Tensor, state: list[torch.Tensor]) -> None:
            h_e, c_e, h_n, c_n = state
            h1, c1 = lstm_pointwise(bank.mm(torch.cat([emb_e, h_e, ones_e], dim=1), w_e), c_e, he, inplace,
                                    fused_pointwise)
            h_e, c_e = _kept(full_e[t], act[t], (h1, c1), (h_e, c_e))
            # attention of each node over its active outgoing spatial edges (scores scaled by m / sqrt(d_e))
            h_t = h_e.index_select(0, temporal_row)
            vals = h_e.index_select(0, nbr_flat).view(rn, d_nbr, he)  # [Rn, D, He]
            u = (h_t @ att) * m_scale[t]
            scores = torch.bmm(vals, u[:, :, None]).squeeze(-1)
            w = torch.softmax(scores if all_nbr[t] else scores + neg[t], dim=1)
            if not some_nbr[t]:
                w = w * a_f[t]
            attended = torch.bmm(w[:, None], vals).squeeze(1)
            emb_h = torch.relu(node.mm(torch.cat([h_t, attended, ones_nh], dim=1), w_nh))
            h2, c2 = lstm_pointwise(node.mm(torch.cat([emb_x, emb_h, h_n, ones_n], dim=1), w_n), c_n, hn, inplace,
                                    fused_pointwise)
            h_n, c_n = _kept(full_n[t], act_nodes[t], (h2, c2), (h_n, c_n))
            state[:] = [h_e, c_e, h_n, c_n]

        return step

    def _given_steps(self, step: Step, head: Callable[[torch.Tensor], torch.Tensor], gi: GraphInputs, p: _Pass,
                     start: Start | None, outputs_from: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The torch path's given-step loop from step `p.t_from` (zero state, or `start`'s): (the state after the
        given steps, [the stacked outputs of the steps from `outputs_from` on] or [] when none); a `start` that
        skips every given step gives its state and [start.out[None]]."""
        if start is not None and start.out is not None:
            return list(start.state), [start.out[None]]
        t_from, pos = p.t_from, gi.pos
        emb_e_all = torch.relu(_tiny(p.e_in[t_from:], p.ew_in, p.eb_in))  # [T0 - t_from, Rb, E]
        emb_x_all = torch.relu(_tiny(p.x_nodes[t_from:], p.nx_w, p.nx_b))  # [T0 - t_from, Rn, E]
        if start is None:
            rb, rn, he, hn = gi.plan.bank.n_rows, gi.plan.node.n_rows, self.edge_hidden, self.node_hidden
            state = [pos.new_zeros(rb, he), pos.new_zeros(rb, he), pos.new_zeros(rn, hn), pos.new_zeros(rn, hn)]
        else:
            state = [x.clone() for x in start.state]
        hs: list[torch.Tensor] = []
        emb_e_steps, emb_x_steps = emb_e_all.unbind(0), emb_x_all.unbind(0)  # one backward node, not one per step
        for t in range(t_from, pos.shape[0]):
            step(emb_e_steps[t - t_from], t, emb_x_steps[t - t_from], state)
            if t >= outputs_from:
                hs.append(state[2])
        return state, ([head(torch.stack(hs))] if hs else [])

    def _roll_out(self, step: Step, head: Callable[[torch.Tensor], torch.Tensor], gi: GraphInputs, p: _Pass,
                  roll: RollOut, state: list[torch.Tensor], outs: list[torch.Tensor]) -> list[torch.Tensor]:
        """The torch path's roll-out loop: each step feeds back the predicted mean (or a draw when `roll.sample`)
        with the robot's planned position; appends each step's output to `outs` and returns the positions fed
        back."""
        plan, pos = gi.plan, gi.pos
        t0 = pos.shape[0]
        last = t0 - 1
        ew_roll, eb_in, nx_w, nx_b = _roll_weights(gi, p), p.eb_in, p.nx_w, p.nx_b
        inc = incidence(plan, plan.node.n_rows)  # edge inputs = inc @ [nodes now, robots now, nodes before, ...]
        robot_roll, generator, noise, vscale = roll.robot, roll.generator, p.noise, gi.vscale
        incremental, per_step_act = self.incremental, gi.roll_act is not None
        out = outs[0][-1] if outs else head(state[2])
        x_prev, r_prev = p.x_nodes[last], pos[last][plan.robot_slot]
        fed: list[torch.Tensor] = []
        for r in range(roll.steps):
            mu = draw(params_from_raw(out), generator, noise[r]) if noise is not None else out[:, :2]
            new = torch.addcmul(x_prev, mu, vscale) if incremental else mu
            z = torch.cat([new, robot_roll[r], x_prev, r_prev], dim=0)
            e_in = inc @ z if isinstance(inc, torch.Tensor) else z[inc[0]] - z[inc[1]]
            step(torch.relu(_tiny(e_in, ew_roll, eb_in)), t0 + r if per_step_act else last,
                 torch.relu(_tiny(new, nx_w, nx_b)), state)
            out = head(state[2])
            outs.append(out[None])
            fed.append(new)
            x_prev, r_prev = new, robot_roll[r]
        return fed


def _roll_weights(gi: GraphInputs, p: _Pass) -> torch.Tensor:
    """The edge-input embedding weights of the roll-out, input masks and scales folded in (persisting nodes always
    have a previous position during the roll-out: displacements are valid)."""
    plan, last = gi.plan, gi.pos.shape[0] - 1
    keep_in = torch.where(plan.spatial, gi.in_keep[last], plan.bank.real.to(gi.pos.dtype))[:, None] * gi.in_scale
    return p.ew_in * keep_in[:, :, None]

