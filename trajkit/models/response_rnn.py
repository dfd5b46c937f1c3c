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
from typing import Any

import torch

from trajkit.batch import Batch
from trajkit.models.grouped import GroupedLinear, GroupedLSTMCell, Groups, uniform_
from trajkit.schema import AGENT_TYPES

ROBOT = "robot"
"""Name of the controlled agent's own type in the graph (the last type slot)."""


@dataclass
class GraphPlan:
    """The graph of one batch, fixed for the whole forward pass; rows sorted by group.

    Slots: every window has N + 1 node slots (its agents, then the controlled agent), flat index b * (N + 1) + i.
    Edge bank rows: spatial edges (sorted by type pair) then one temporal edge per node (in node order).
    """

    n_slots: int
    node_slot: torch.Tensor  # [Nn] slot of each node, nodes sorted by type
    nodes: Groups  # node rows grouped by type
    spatial_src: torch.Tensor  # [Es] slot of the edge's source (the node that attends over it)
    spatial_dst: torch.Tensor  # [Es] slot of the edge's target (an agent or the robot)
    to_robot: torch.Tensor  # [Es] bool: the target is the controlled agent
    bank: Groups  # edge bank rows (Es spatial + Nn temporal) grouped by edge type
    in_a: torch.Tensor  # [E] index into cat(P_t, P_{t-1}) of the minuend of each edge input
    in_b: torch.Tensor  # [E] index of the subtrahend
    nbr: torch.Tensor  # [Nn, D] spatial-edge row of each node's outgoing edges (Es = padding)
    robot_slot: torch.Tensor  # [B] slot of each window's controlled agent

    @property
    def n_spatial(self) -> int:
        """Number of spatial edges Es."""
        return int(self.spatial_src.shape[0])

    @property
    def n_nodes(self) -> int:
        """Number of nodes Nn."""
        return int(self.node_slot.shape[0])


def build_plan(type_slot: torch.Tensor, node_any: torch.Tensor, robot_any: torch.Tensor, n_types: int,
               pair_ok: torch.Tensor | None = None) -> GraphPlan:
    """The graph of a batch: nodes that are ever active, and every ordered pair of them plus node -> robot.

    type_slot [B, N] type slot per agent; node_any [B, N] / robot_any [B] active at some step of the pass;
    pair_ok [B, N, N + 1] optional further restriction of the spatial edges (e.g. within the radius at some step).
    """
    dev = type_slot.device
    b, n = type_slot.shape
    m = n + 1
    k = n_types
    nb, ni = node_any.nonzero(as_tuple=True)
    nt = type_slot[nb, ni]
    order = torch.argsort(nt, stable=True)
    nb, ni, nt = nb[order], ni[order], nt[order]
    node_slot = nb * m + ni
    node_of_slot = torch.full((b * m,), -1, dtype=torch.long, device=dev)
    node_of_slot[node_slot] = torch.arange(len(node_slot), device=dev)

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
    src, dst = eb * m + ei, eb * m + ej
    n_spatial_groups = k * (k + 1)
    bank_group = torch.cat([g, n_spatial_groups + nt])
    bank = Groups.from_sorted(bank_group, n_spatial_groups + k)
    s = b * m
    in_a = torch.cat([dst, node_slot])
    in_b = torch.cat([src, s + node_slot])

    es, nn_ = len(src), len(node_slot)
    src_node = node_of_slot[src]
    by_src = torch.argsort(src_node, stable=True)
    deg = torch.bincount(src_node, minlength=nn_)
    d = int(deg.max()) if es else 0
    start = torch.cumsum(deg, 0) - deg
    rank = torch.arange(es, device=dev) - start[src_node[by_src]]
    nbr = torch.full((nn_, max(d, 1)), es, dtype=torch.long, device=dev)
    nbr[src_node[by_src], rank] = by_src
    return GraphPlan(n_slots=s, node_slot=node_slot, nodes=Groups.from_sorted(nt, k), spatial_src=src,
                     spatial_dst=dst, to_robot=ej == n, bank=bank, in_a=in_a, in_b=in_b, nbr=nbr,
                     robot_slot=torch.arange(b, device=dev) * m + n)


def gaussian_params(raw: torch.Tensor) -> torch.Tensor:
    """Raw outputs [..., 5] -> (mu_x, mu_y, sigma_x, sigma_y, rho): exp for the sigmas, tanh for rho."""
    return torch.cat([raw[..., :2], torch.exp(raw[..., 2:4].clamp(-10.0, 10.0)), torch.tanh(raw[..., 4:5])], dim=-1)


def draw(params: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """One draw per row from bivariate Gaussians params [..., 5] -> [..., 2]."""
    z = torch.randn((*params.shape[:-1], 2), generator=generator, dtype=params.dtype).to(params.device)
    rho = params[..., 4]
    x = params[..., 0] + params[..., 2] * z[..., 0]
    y = params[..., 1] + params[..., 3] * (rho * z[..., 0] + torch.sqrt((1 - rho**2).clamp(min=0)) * z[..., 1])
    return torch.stack([x, y], dim=-1)


class ResponseRNNNet(torch.nn.Module):
    """The ResponseRNN network over standardised coordinates (see the module docstring for the graph)."""

    def __init__(self, n_types: int, embed: int = 64, edge_hidden: int = 128, node_hidden: int = 64,
                 att_dim: int = 64, velocity: bool = False, impl: str = "grouped"):
        super().__init__()
        self.n_types = n_types
        self.velocity = velocity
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

    def run(self, plan: GraphPlan, pos: torch.Tensor, act_bank: torch.Tensor, in_keep: torch.Tensor,
            n_roll: int = 0, robot_roll: torch.Tensor | None = None, act_roll: torch.Tensor | None = None,
            outputs_from: int = 0, sample: bool = False, generator: torch.Generator | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the graph over T0 given steps, then `n_roll` steps fed with its own predictions.

        pos [T0, S, 2] standardised slot positions (robot slots hold R^{t+1}); act_bank [T0, E] edge-bank row active;
        in_keep [T0, E] multiplier of each edge input (0 for an invalid displacement or an ablated robot input).
        Roll-out steps use robot_roll [n_roll, B, 2] (R^{t+1}), act_roll [E] (spatial+temporal, fixed) and feed
        back the predicted mean (or a draw when `sample`). Returns raw outputs [T0 - outputs_from + n_roll, Nn, 5]
        for the next step after each of the given steps from `outputs_from` on and each roll-out step, and the
        positions fed back [n_roll, Nn, 2] (standardised).
        """
        t0, s, _ = pos.shape
        nn_, es = plan.n_nodes, plan.n_spatial
        he, hn = self.edge_hidden, self.node_hidden
        bank, nodes, impl = plan.bank, plan.nodes, self.impl
        e_rows = bank.rows
        # inputs of every given step, vectorised over time
        prev = torch.cat([pos[:1], pos[:-1]], dim=0)
        both = torch.cat([pos, prev], dim=1)  # [T0, 2S, 2]
        e_in = (both[:, plan.in_a] - both[:, plan.in_b]) * in_keep[..., None]  # [T0, E, 2]
        e_emb = torch.relu(self.edge_embed.tiny(e_in.reshape(t0 * e_rows, 2), bank.group.repeat(t0)))
        e_gi = self._time_gates(self.edge_cell, e_emb.view(t0, e_rows, -1), bank)  # [E, T0, 4He]
        x_nodes = pos[:, plan.node_slot]  # [T0, Nn, 2]
        n_emb_x = torch.relu(self.node_embed_x.tiny(x_nodes.reshape(t0 * nn_, 2), nodes.group.repeat(t0)))
        n_emb_x = n_emb_x.view(t0, nn_, -1)
        act_nodes = act_bank[:, es:]

        h_e = pos.new_zeros(e_rows, he)
        c_e = pos.new_zeros(e_rows, he)
        h_n = pos.new_zeros(nn_, hn)
        c_n = pos.new_zeros(nn_, hn)
        outs: list[torch.Tensor] = []
        fed: list[torch.Tensor] = []
        head_w, head_b = self.head.weight[nodes.group], self.head.bias[nodes.group]
        scale = 1.0 / math.sqrt(self.att_dim)
        zero_row = pos.new_zeros(1, he)

        def node_step(gi_e: torch.Tensor, a_bank: torch.Tensor, emb_x: torch.Tensor, a_nodes: torch.Tensor,
                      h_e: torch.Tensor, c_e: torch.Tensor, h_n: torch.Tensor, c_n: torch.Tensor):
            h_new, c_new = self.edge_cell.step(gi_e, h_e, c_e, bank, impl)
            keep = a_bank[:, None]
            h_e = torch.where(keep, h_new, h_e)
            c_e = torch.where(keep, c_new, c_e)
            # attention of each node over its active outgoing spatial edges
            h_sp = torch.cat([h_e[:es], zero_row], dim=0)
            a_nbr = torch.cat([a_bank[:es], a_bank.new_zeros(1)])[plan.nbr]  # [Nn, D]
            keys = (h_sp @ self.att_spatial)[plan.nbr]  # [Nn, D, d]
            h_t = h_e[es:]
            q = h_t @ self.att_temporal  # [Nn, d]
            m = a_nbr.sum(dim=1, keepdim=True)
            scores = torch.bmm(keys, q[:, :, None]).squeeze(-1) * (m * scale)
            w = torch.softmax(scores.masked_fill(~a_nbr, -1e30), dim=1) * a_nbr
            attended = torch.bmm(w[:, None, :], h_sp[plan.nbr]).squeeze(1)  # [Nn, He]
            emb_h = torch.relu(self.node_embed_h(torch.cat([h_t, attended], dim=1), nodes, impl))
            gi_n = self.node_cell.input_gates(torch.cat([emb_x, emb_h], dim=1), nodes, impl)
            hn_new, cn_new = self.node_cell.step(gi_n, h_n, c_n, nodes, impl)
            keep_n = a_nodes[:, None]
            h_n = torch.where(keep_n, hn_new, h_n)
            c_n = torch.where(keep_n, cn_new, c_n)
            return h_e, c_e, h_n, c_n

        def head(h_n: torch.Tensor) -> torch.Tensor:
            return torch.baddbmm(head_b[:, None, :], h_n[:, None, :], head_w).squeeze(1)

        for t in range(t0):
            h_e, c_e, h_n, c_n = node_step(e_gi[:, t], act_bank[t], n_emb_x[t], act_nodes[t], h_e, c_e, h_n, c_n)
            if t >= outputs_from:
                outs.append(head(h_n))
        if n_roll:
            assert robot_roll is not None and act_roll is not None
            a_nodes = act_roll[es:]
            # persisting nodes always have a previous position during the roll-out: displacements are valid
            keep_roll = torch.cat([in_keep[-1, :es], in_keep.new_ones(nn_)])[:, None]
            p_prev, p_cur = pos[-1], None
            for r in range(n_roll):
                params = gaussian_params(outs[-1])
                step = draw(params, generator) if sample else params[:, :2]
                x_cur = p_prev[plan.node_slot]
                new = x_cur + step if self.velocity else step
                p_cur = p_prev.index_copy(0, plan.node_slot, new).index_copy(0, plan.robot_slot, robot_roll[r])
                both = torch.cat([p_cur, p_prev], dim=0)
                e_in = (both[plan.in_a] - both[plan.in_b]) * keep_roll
                emb = torch.relu(self.edge_embed.tiny(e_in, bank.group))
                gi_e = self.edge_cell.input_gates(emb, bank, impl)
                emb_x = torch.relu(self.node_embed_x.tiny(new, nodes.group))
                h_e, c_e, h_n, c_n = node_step(gi_e, act_roll, emb_x, a_nodes, h_e, c_e, h_n, c_n)
                outs.append(head(h_n))
                fed.append(new)
                p_prev = p_cur
        raw = torch.stack(outs) if outs else pos.new_zeros(0, nn_, 5)
        return raw, (torch.stack(fed) if fed else pos.new_zeros(0, nn_, 2))

    def _time_gates(self, cell: GroupedLSTMCell, emb: torch.Tensor, groups: Groups) -> torch.Tensor:
        """Input gates of every step at once: emb [T0, R, I] -> [R, T0, 4H] (rows stay grouped, time inside)."""
        t0, r, i = emb.shape
        flat = emb.transpose(0, 1).reshape(r * t0, i)
        tg = Groups(group=groups.group.repeat_interleave(t0), offs=groups.offs * t0,
                    bounds=[(g, a * t0, b * t0) for g, a, b in groups.bounds])
        return cell.input_gates(flat, tg, self.impl).view(r, t0, -1)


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
    pos: torch.Tensor  # [T0, S, 2]
    act_bank: torch.Tensor  # [T0, E] edge-bank rows active (spatial edges, then temporal edges = nodes)
    in_keep: torch.Tensor  # [T0, E]

    def run(self, net: ResponseRNNNet, **kw: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """net.run on these inputs; a roll-out keeps the activity of the last given step (persisting graph)."""
        if kw.get("n_roll"):
            kw.setdefault("act_roll", self.act_bank[-1])
        return net.run(self.plan, self.pos, self.act_bank, self.in_keep, **kw)


def graph_inputs(pos_m: torch.Tensor, mask: torch.Tensor, type_slot: torch.Tensor, robot_next_m: torch.Tensor,
                 robot_next_mask: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                 radius: float | None = None, zero_robot: bool = False) -> GraphInputs:
    """Slot tensors for T0 given steps: agent positions pos_m [B, N, T0, 2] (metres) with mask [B, N, T0], and the
    robot's next planned position robot_next_m [B, T0, 2] (R^{t+1} for step t) with robot_next_mask [B, T0]."""
    b, n, t0, _ = pos_m.shape
    m = n + 1
    slots_m = torch.cat([pos_m, robot_next_m[:, None]], dim=1)  # [B, N+1, T0, 2]
    act3 = torch.cat([mask, robot_next_mask[:, None]], dim=1)  # [B, N+1, T0]
    pair_ok = None
    d_ok = None
    if radius is not None:
        d = torch.linalg.vector_norm(slots_m[:, None, :, :] - pos_m[:, :, None], dim=-1)  # [B, N, N+1, T0]
        d_ok = (d <= radius) & act3[:, None] & mask[:, :, None]
        pair_ok = d_ok.any(dim=-1)
    plan = build_plan(type_slot, mask.any(dim=-1), robot_next_mask.any(dim=-1), n_types, pair_ok)
    pos = ((slots_m - mean) / std).permute(2, 0, 1, 3).reshape(t0, b * m, 2)
    act = act3.permute(2, 0, 1).reshape(t0, b * m)
    prev_act = torch.cat([torch.zeros_like(act[:1]), act[:-1]], dim=0)
    disp_ok = act[:, plan.node_slot] & prev_act[:, plan.node_slot]  # [T0, Nn]
    keep_sp = torch.ones(t0, plan.n_spatial, dtype=pos.dtype, device=pos.device)
    if zero_robot:
        keep_sp = keep_sp * (~plan.to_robot).to(pos.dtype)
    in_keep = torch.cat([keep_sp, disp_ok.to(pos.dtype)], dim=1)
    act_sp = act[:, plan.spatial_src] & act[:, plan.spatial_dst]
    if d_ok is not None:
        es_b, es_i = plan.spatial_src // m, plan.spatial_src % m
        es_j = plan.spatial_dst % m
        act_sp = act_sp & d_ok[es_b, es_i, es_j].T
    act_bank = torch.cat([act_sp, act[:, plan.node_slot]], dim=1)
    return GraphInputs(plan=plan, pos=pos, act_bank=act_bank, in_keep=in_keep)


def batch_graph(batch: Batch, lookup: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                steps: int, radius: float | None = None, zero_robot: bool = False) -> GraphInputs:
    """Graph inputs for the first `steps` steps of a batch (the robot's node at step t holds R^{t+1})."""
    return graph_inputs(batch.pos[:, :, :steps], batch.mask[:, :, :steps], lookup.to(batch.types.device)[batch.types],
                        batch.robot_pos[:, 1 : steps + 1], batch.robot_mask[:, 1 : steps + 1], n_types, mean, std,
                        radius, zero_robot)


def node_index(plan: GraphPlan, n_agents: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(window, agent) index of every node of the plan."""
    m = n_agents + 1
    return plan.node_slot // m, plan.node_slot % m


def rollout(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
            radius: float | None = None, zero_robot: bool = False, sample: bool = False,
            generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Predict batch.pred_len steps from the observed steps and the robot's plan: (Prediction params [B, N, P, 5]
    in metres, and the fed-back trajectory [B, N, P, 2] in metres: the means, or one draw when `sample`)."""
    obs, pred = batch.obs_len, batch.pred_len
    b, n = batch.types.shape
    gi = batch_graph(batch, lookup, net.n_types, mean, std, obs, radius, zero_robot)
    robot_roll = ((batch.robot_pos[:, obs + 1 : obs + pred] - mean) / std).transpose(0, 1)
    raw, fed = gi.run(net, n_roll=pred - 1, robot_roll=robot_roll, outputs_from=obs - 1, sample=sample,
                      generator=generator)
    p = gaussian_params(raw)  # [P, Nn, 5] standardised
    wb, wi = node_index(gi.plan, n)
    last_obs = (batch.pos[wb, wi, obs - 1] - mean) / std  # [Nn, 2]
    final = draw(p[-1], generator) if sample else p[-1, :, :2]
    if net.velocity:
        final = (fed[-1] if len(fed) else last_obs) + final
    path = torch.cat([fed, final[None]], dim=0)  # [P, Nn, 2] standardised
    sig = p[..., 2:4] * std
    if net.velocity:
        cov = cumulative_gaussian(p[..., :2] * std, sig, p[..., 4])  # over the time axis 0
        params_m = torch.cat([path * std + mean, cov[..., 2:]], dim=-1)
    else:
        params_m = torch.cat([p[..., :2] * std + mean, sig, p[..., 4:5]], dim=-1)
    out = default_params(b, n, pred, batch.pos)
    out[wb, wi] = params_m.transpose(0, 1)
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


def cumulative_gaussian(mu_d: torch.Tensor, sig_d: torch.Tensor, rho_d: torch.Tensor) -> torch.Tensor:
    """Per-step displacement Gaussians over time axis 0 ([P, R, ...]) -> Gaussians of the summed displacement after
    each step (independent steps: means and covariances add) [P, R, 5]."""
    cxx = torch.cumsum(sig_d[..., 0] ** 2, dim=0)
    cyy = torch.cumsum(sig_d[..., 1] ** 2, dim=0)
    cxy = torch.cumsum(rho_d * sig_d[..., 0] * sig_d[..., 1], dim=0)
    sx, sy = torch.sqrt(cxx), torch.sqrt(cyy)
    rho = (cxy / (sx * sy)).clamp(-0.999, 0.999)
    return torch.stack([torch.cumsum(mu_d[..., 0], 0), torch.cumsum(mu_d[..., 1], 0), sx, sy, rho], dim=-1)


def bivariate_nll(params: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood (nats) of points xy [..., 2] under bivariate Gaussians params [..., 5]."""
    dx = (xy[..., 0] - params[..., 0]) / params[..., 2]
    dy = (xy[..., 1] - params[..., 1]) / params[..., 3]
    rho = params[..., 4]
    one_m = torch.clamp(1 - rho**2, min=1e-6)
    z = (dx**2 + dy**2 - 2 * rho * dx * dy) / one_m
    return 0.5 * z + torch.log(2 * torch.pi * params[..., 2] * params[..., 3] * torch.sqrt(one_m))


def teacher_forced_loss(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor,
                        std: torch.Tensor, radius: float | None = None, zero_robot: bool = False,
                        slow_speed: float = 0.1, slow_weight: float = 0.2, hz: float = 15.0) -> torch.Tensor:
    """Training loss: each step t of the window predicts step t+1 from the true positions up to t (teacher forcing).

    NLL of positions (RRNN-Pos) or of displacements weighted by alpha = 1 above `slow_speed` m/s and `slow_weight`
    below (RRNN-Vel); only agents present in at least 50% of the observed steps count.
    """
    t = batch.pos.shape[2]
    n = batch.types.shape[1]
    gi = batch_graph(batch, lookup, net.n_types, mean, std, t - 1, radius, zero_robot)
    raw, _ = gi.run(net)  # [T-1, Nn, 5]
    p = gaussian_params(raw)
    wb, wi = node_index(gi.plan, n)
    x_m = batch.pos[wb, wi].transpose(0, 1)  # [T, Nn, 2]
    present = batch.mask[wb, wi].transpose(0, 1)  # [T, Nn]
    counted = batch.mask[wb, wi, : batch.obs_len].float().mean(dim=1) >= 0.5  # [Nn]
    valid = present[:-1] & present[1:] & counted[None]
    x = (x_m - mean) / std
    if net.velocity:
        nll = bivariate_nll(p, x[1:] - x[:-1])
        speed = torch.linalg.vector_norm(x_m[1:] - x_m[:-1], dim=-1) * hz
        weight = torch.where(speed > slow_speed, 1.0, slow_weight) * valid
    else:
        nll = bivariate_nll(p, x[1:])
        weight = valid.to(p.dtype)
    return (nll * weight).sum() / valid.sum().clamp(min=1)
