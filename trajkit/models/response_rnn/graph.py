"""ResponseRNN's spatio-temporal graph: which nodes and edges a batch has (GraphPlan), grouped by type and type
pair, and the standardised inputs the network reads from a Batch (GraphInputs)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from trajkit.models.kernels.grouped import Layout
from trajkit.table.batch import Batch
from trajkit.table.schema import AGENT_TYPES


@dataclass
class GraphPlan:
    """The graph of one batch, fixed for the whole forward pass.

    Slots: every window has N + 1 node slots (its agents, then the controlled agent), flat index b * (N + 1) + i,
    plus one trash slot S = B * (N + 1) for dummy rows. Node rows (one per agent that is ever active, grouped by
    type) and edge-bank rows (spatial edges grouped by ordered type pair, then one temporal edge per node grouped by
    type) live in grouped Layouts (trajkit.models.kernels.grouped), possibly with inactive dummy rows.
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


INCIDENCE_DENSE_LIMIT = 1 << 22
"""Largest dense edge-input matrix (entries) used in a roll-out; beyond it, two index lookups per step."""


def incidence_index(plan: GraphPlan, n_node_rows: int) -> tuple[torch.Tensor, torch.Tensor]:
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


def incidence(plan: GraphPlan, n_node_rows: int) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """The same as a dense +1/-1 matrix [Rb, len(z)] for small graphs (one matmul per step), else the indices."""
    dev = plan.slot_a.device
    plus, minus = incidence_index(plan, n_node_rows)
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


EdgeUnits = tuple[torch.Tensor, torch.Tensor] | None
"""Multipliers [2] of the standardised agent-agent and agent-robot edge inputs, or None (the table's units)."""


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
    roll_act: torch.Tensor | None = None  # [R, Rb] edge activity of the roll-out steps (None: the last given step's)

    def run(self, net: Any, **kw: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """net.run on these inputs (ResponseRNNNet.run: outputs_from, roll, start, keep_state)."""
        return net.run(self, **kw)


def graph_inputs(pos_m: torch.Tensor, mask: torch.Tensor, type_slot: torch.Tensor, robot_next_m: torch.Tensor,
                 robot_next_mask: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                 radius: float | None = None, zero_robot: bool = False, impl: str = "grouped",
                 vscale: torch.Tensor | None = None, plan_from: int = 0, radius_robot: bool = True,
                 robot_roll_m: torch.Tensor | None = None, robot_roll_mask: torch.Tensor | None = None,
                 edge_units: EdgeUnits = None) -> GraphInputs:
    """Slot tensors for T0 given steps: agent positions pos_m [B, N, T0, 2] (metres) with mask [B, N, T0], and the
    robot's next planned position robot_next_m [B, T0, 2] (R^{t+1} for step t) with robot_next_mask [B, T0].
    vscale [2]: the velocity unit (per-step displacement scale) in standardised units; default 1.
    plan_from: the graph's nodes and edges are those active at some step from this one on (0: every step; the
    earlier steps still give the inputs, e.g. the displacement into step plan_from).
    radius_robot: the radius limits the edges to the robot too (False: an agent always has its edge to the robot).
    robot_roll_m [B, R, 2] / robot_roll_mask [B, R]: the robot's planned positions fed at R roll-out steps (R^{t+1})
    and whether it is present there; they give `roll_act` (see `roll_activity`), and the graph holds the edges to a
    robot present only during the roll-out. edge_units: multipliers [2] of the agent-agent and agent-robot edge
    inputs (None: the standardised offsets as they are, the paper's)."""
    b, n, t0, _ = pos_m.shape
    m = n + 1
    if zero_robot:  # the ablation: no edge to the robot at all, so neither its plan nor its presence is seen
        robot_next_mask = torch.zeros_like(robot_next_mask)
        robot_roll_mask = None if robot_roll_mask is None else torch.zeros_like(robot_roll_mask)
    roll_near = None  # [B, N, R] agent present at the last given step and, with a radius, near the planned robot
    if robot_roll_mask is not None and robot_roll_m is not None:
        roll_near = mask[:, :, -1:] & robot_roll_mask[:, None]
        if radius is not None and radius_robot:
            last_m = pos_m[:, :, -1]  # [B, N, 2]
            roll_near &= torch.linalg.vector_norm(robot_roll_m[:, None] - last_m[:, :, None], dim=-1) <= radius
    slots_m = torch.cat([pos_m, robot_next_m[:, None]], dim=1)  # [B, N+1, T0, 2]
    act3 = torch.cat([mask, robot_next_mask[:, None]], dim=1)  # [B, N+1, T0]
    pair_ok = None
    if radius is not None:
        d = torch.linalg.vector_norm(slots_m[:, None, :, :] - pos_m[:, :, None], dim=-1)  # [B, N, N+1, T0]
        near = d <= radius
        if not radius_robot:
            near[:, :, n] = True
        pair_ok = (near & act3[:, None] & mask[:, :, None])[..., plan_from:].any(dim=-1)
        if roll_near is not None:
            pair_ok[:, :, n] |= roll_near.any(dim=-1)
    robot_any = robot_next_mask[:, plan_from:].any(dim=-1)
    if roll_near is not None:
        robot_any = robot_any | roll_near.flatten(1).any(dim=1)
    plan = build_plan(type_slot, mask[..., plan_from:].any(dim=-1), robot_any, n_types, pair_ok, impl)
    s = b * m
    zeros = pos_m.new_zeros(t0, 1, 2)
    flat_m = torch.cat([slots_m.permute(2, 0, 1, 3).reshape(t0, s, 2), zeros], dim=1)  # [T0, S+1, 2]
    pos = (flat_m - mean) / std
    act_s = torch.cat([act3.permute(2, 0, 1).reshape(t0, s), act3.new_zeros(t0, 1)], dim=1)  # [T0, S+1]
    act = act_s[:, plan.slot_a] & act_s[:, plan.slot_b] & plan.bank.real
    if radius is not None:
        d_e = torch.linalg.vector_norm(flat_m[:, plan.slot_a] - flat_m[:, plan.slot_b], dim=-1)
        act &= (d_e <= radius) | ~plan.spatial | (plan.to_robot if not radius_robot else False)
    prev_act = torch.cat([torch.zeros_like(act_s[:1]), act_s[:-1]], dim=0)
    disp_ok = act_s[:, plan.slot_a] & prev_act[:, plan.slot_a] & ~plan.spatial & plan.bank.real
    keep = plan.spatial
    in_keep = (keep | disp_ok).to(pos.dtype)
    vscale = torch.ones(2, dtype=pos.dtype, device=pos.device) if vscale is None else vscale.to(pos)
    in_scale = torch.where(plan.spatial[:, None], torch.ones_like(vscale), 1.0 / vscale)
    if edge_units is not None:
        in_scale = torch.where(plan.to_robot[:, None], edge_units[1].to(pos),
                               torch.where(plan.spatial[:, None], edge_units[0].to(pos), in_scale))
    roll_act = None if roll_near is None else roll_activity(plan, act[-1], roll_near)
    return GraphInputs(plan=plan, pos=pos, act=act, in_keep=in_keep, in_scale=in_scale, vscale=vscale,
                       roll_act=roll_act)


def roll_activity(plan: GraphPlan, last_act: torch.Tensor, roll_near: torch.Tensor) -> torch.Tensor | None:
    """[R, Rb] edge activity at each roll-out step, or None when it is the last given step's throughout.

    Nodes, their temporal edges and the edges between them persist from the last given step (the paper, section 3);
    an edge to the robot is on at a roll-out step only when the robot is there (its plan is known per step:
    `roll_near` [B, N, R], the agent present at the last given step and the robot at that step, within the radius
    where the radius limits robot edges; distances from the agent's last given position). A robot absent at the
    last observed step but present later is seen from then on; one that leaves is switched off, never replaced by a
    made-up position."""
    b, n, r = roll_near.shape
    if r == 0:
        return None
    robot_rows = plan.to_robot.nonzero().squeeze(1)
    src = plan.slot_b[robot_rows]  # the agent's slot b * (N + 1) + i
    on = roll_near[src // (n + 1), src % (n + 1)].T  # [R, E_robot]
    if bool((on == last_act[robot_rows][None]).all()):
        return None
    out = last_act[None].repeat(r, 1)
    out[:, robot_rows] = on
    return out


def batch_graph(batch: Batch, lookup: torch.Tensor, n_types: int, mean: torch.Tensor, std: torch.Tensor,
                steps: int, radius: float | None = None, zero_robot: bool = False, impl: str = "grouped",
                vscale: torch.Tensor | None = None, first: int = 0, plan_from: int = 0, radius_robot: bool = True,
                roll_steps: int = 0, edge_units: EdgeUnits = None) -> GraphInputs:
    """Graph inputs for the steps `first` .. `steps` - 1 of a batch (the robot's node at step t holds R^{t+1}), and
    the robot's presence at `roll_steps` roll-out steps after them (R^{steps+1} ..); `plan_from` (counted from
    `first`) and `radius_robot` as in `graph_inputs`."""
    roll = slice(steps + 1, steps + 1 + roll_steps)
    return graph_inputs(batch.pos[:, :, first:steps], batch.mask[:, :, first:steps],
                        lookup.to(batch.types.device)[batch.types], batch.robot_pos[:, first + 1 : steps + 1],
                        batch.robot_mask[:, first + 1 : steps + 1], n_types, mean, std, radius, zero_robot, impl,
                        vscale, plan_from, radius_robot,
                        batch.robot_pos[:, roll] if roll_steps else None,
                        batch.robot_mask[:, roll] if roll_steps else None, edge_units)


def node_index(plan: GraphPlan) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The real node rows of the plan, and their (window, agent) index."""
    rows = plan.node.real.nonzero().squeeze(1)
    slot = plan.node_slot[rows]
    m = plan.n_agents + 1
    return rows, slot // m, slot % m


