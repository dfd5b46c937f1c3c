"""ResponseRNN as zoo models (RRNN-Vel, RRNN-Pos): roll-outs, the teacher-forced loss and the model classes. The
graph, its conventions and the paper's design are described in the package docstring (response_rnn/__init__.py)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np
import torch

from trajkit.core.errors import TrajkitError
from trajkit.models import registry
from trajkit.models.base import TorchTrajectoryModel, check_choice, check_loss_steps, chunked_samples
from trajkit.models.gaussian import bivariate_nll, cumulative_gaussian, default_params, draw, params_from_raw
from trajkit.models.kernels import fused
from trajkit.models.motion import displacement_scale, edge_offset_scale
from trajkit.models.response_rnn.graph import (
    EdgeUnits,
    GraphInputs,
    GraphPlan,
    batch_graph,
    node_index,
    type_lookup,
)
from trajkit.models.response_rnn.net import ResponseRNNNet, RollOut, Start
from trajkit.table.batch import (
    Batch,
    Prediction,
    min_target_steps,
    repeat_batch,
    slice_batch,
    window_chunks,
)
from trajkit.table.schema import AGENT_TYPES


def _row_maps(p1: GraphPlan, pk: GraphPlan) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the rows of `pk`, the plan of copies of the windows of the plan `p1` (`repeat_batch`: copy r of window
    b is window r * B + b), take their state from: (bank row, node row) in p1, or one past p1's last row for a row
    whose edge or node is not in p1 (never active in p1's steps: it starts from zero)."""
    s1 = p1.n_slots
    dev = p1.slot_a.device

    def orig(slot: torch.Tensor) -> torch.Tensor:  # a copy's slot -> the original slot (trash -> trash)
        return torch.where(slot == pk.n_slots, torch.full_like(slot, s1), slot % s1)

    row_of_slot = torch.full((s1 + 1,), -1, dtype=torch.long, device=dev)
    real_n = p1.node.real.nonzero().squeeze(1)
    row_of_slot[p1.node_slot[real_n]] = real_n
    node_row = torch.where(pk.node.real, row_of_slot[orig(pk.node_slot)], -1)
    real_b = p1.bank.real.nonzero().squeeze(1)
    keys = p1.slot_a[real_b] * (s1 + 1) + p1.slot_b[real_b]
    order = torch.argsort(keys)
    keys_k = orig(pk.slot_a) * (s1 + 1) + orig(pk.slot_b)
    if len(keys):
        pos_k = torch.searchsorted(keys[order], keys_k).clamp(max=len(keys) - 1)
        found = pk.bank.real & (keys[order][pos_k] == keys_k)
    else:
        pos_k, found = torch.zeros_like(keys_k), torch.zeros_like(pk.bank.real)
    n_b, n_n = int(p1.bank.n_rows), int(p1.node.n_rows)  # one past the last row: the zero row `_mapped` appends
    bank_row = torch.where(found, real_b[order][pos_k] if len(keys) else pos_k, n_b)
    node_row = torch.where(node_row >= 0, node_row, n_n)
    return bank_row, node_row


def _mapped(state: list[torch.Tensor], maps: tuple[torch.Tensor, torch.Tensor]) -> list[torch.Tensor]:
    """The state [h_e, c_e, h_n, c_n] of a plan p1 carried to the rows of pk (`_row_maps(p1, pk)`; zero where a row
    is not in p1)."""
    bank_row, node_row = maps
    return [torch.cat([x, x.new_zeros(1, x.shape[1])]).index_select(0, row)
            for x, row in zip(state, (bank_row, bank_row, node_row, node_row), strict=True)]


def shared_start(net: ResponseRNNNet, batch: Batch, k: int, gi_k: GraphInputs, **graph_kw: Any
                 ) -> tuple[list[torch.Tensor], torch.Tensor]:
    """The states after the observed steps for `repeat_batch(batch, k)` (whose graph inputs are `gi_k`), computed
    once on `batch` and copied to the k copies' rows: the observation is the same for every sample."""
    obs = batch.obs_len
    gi = batch_graph(batch, steps=obs, impl=net.impl, n_types=net.n_types, **graph_kw)
    gi.run(net, outputs_from=obs - 1, keep_state=True)
    state, out = net.last_state
    maps = _row_maps(gi.plan, gi_k.plan)
    return _mapped(state, maps), torch.cat([out, out.new_zeros(1, out.shape[1])])[maps[1]]


def branch_state(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
                 radius: float | None = None, zero_robot: bool = False, vscale: torch.Tensor | None = None,
                 radius_robot: bool = True, edge_units: EdgeUnits = None) -> tuple[GraphPlan, list[torch.Tensor]]:
    """The graph of `batch`'s observed steps but the last, and the states [h_e, c_e, h_n, c_n] after them: what
    every candidate robot path shares. The robot's input at step t is its next position R^{t+1}, so at the last
    observed step it is already the path's first position: the copies branch there (`rollout(resume=...)`)."""
    gi = batch_graph(batch, lookup, net.n_types, mean, std, batch.obs_len - 1, radius, zero_robot, net.impl, vscale,
                     radius_robot=radius_robot, edge_units=edge_units)
    gi.run(net, outputs_from=batch.obs_len - 1, keep_state=True)
    return gi.plan, net.last_state[0]


def rollout(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
            radius: float | None = None, zero_robot: bool = False, vscale: torch.Tensor | None = None,
            sample: bool = False, generator: torch.Generator | None = None, shared: tuple[Batch, int] | None = None,
            resume: tuple[GraphPlan, list[torch.Tensor]] | None = None, radius_robot: bool = True,
            edge_units: EdgeUnits = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Predict batch.pred_len steps from the observed steps and the robot's plan: (Prediction params [B, N, P, 5]
    in metres, and the fed-back trajectory [B, N, P, 2] in metres: the means, or one draw when `sample`).
    vscale [2]: the velocity unit in standardised units (RRNN-Vel outputs are in it).
    shared = (window batch, k): `batch` is `repeat_batch` of it, the same robot plan in every copy: the observed
    steps run once. resume = `branch_state(...)` of a batch of which `batch` holds copies that differ from the last
    observed step on (other robot paths): only that step and the roll-out run here, over the nodes and edges active
    at that step (the only ones a roll-out updates or reads). The robot's edges follow its presence step by step
    (`batch.robot_mask`): absent at a step, its edges are off there, whatever `robot_pos` holds."""
    obs, pred = batch.obs_len, batch.pred_len
    b, n = batch.types.shape
    outputs_from = obs - 1  # the observed steps from the zero state; outputs from the last one on
    start: Start | None = None
    if resume is not None:
        gi = batch_graph(batch, lookup, net.n_types, mean, std, obs, radius, zero_robot, net.impl, vscale,
                         first=obs - 2, plan_from=1, radius_robot=radius_robot, roll_steps=pred - 1,
                         edge_units=edge_units)
        outputs_from, start = 1, Start(_mapped(resume[1], _row_maps(resume[0], gi.plan)), step=1)
    else:
        gi = batch_graph(batch, lookup, net.n_types, mean, std, obs, radius, zero_robot, net.impl, vscale,
                         radius_robot=radius_robot, roll_steps=pred - 1, edge_units=edge_units)
    if shared is not None:  # batch = repeat_batch(shared[0], shared[1]): run the observed steps once
        state, out = shared_start(net, shared[0], shared[1], gi, lookup=lookup, mean=mean, std=std, radius=radius,
                                  zero_robot=zero_robot, vscale=vscale, radius_robot=radius_robot,
                                  edge_units=edge_units)
        start = Start(state, out=out)
    vscale = gi.vscale
    robot_roll = ((batch.robot_pos[:, obs + 1 : obs + pred] - mean) / std).transpose(0, 1)
    raw, fed = net.run(gi, outputs_from, RollOut(pred - 1, robot_roll, sample, generator), start)
    rows, wb, wi = node_index(gi.plan)
    p = params_from_raw(raw[:, rows])  # [P, Nn, 5] standardised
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


def teacher_forced_loss(net: ResponseRNNNet, batch: Batch, lookup: torch.Tensor, mean: torch.Tensor,
                        std: torch.Tensor, radius: float | None = None, zero_robot: bool = False,
                        vscale: torch.Tensor | None = None, slow_speed: float = 0.1, slow_weight: float = 0.2,
                        future_only: bool = True, radius_robot: bool = True, edge_units: EdgeUnits = None
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Training loss terms (sum, count): each step t of the window predicts step t+1 from the true positions up to t
    (teacher forcing). `future_only` (the paper, Eq. 9-10): only the predictions of the future steps
    t_obs+1 .. t_pred count; else every step of the window does.

    NLL of positions (RRNN-Pos) or of displacements weighted by alpha = 1 above `slow_speed` m/s and `slow_weight`
    below (RRNN-Vel); only agents present in at least 50% of the observed steps count.
    """
    t = batch.pos.shape[2]
    gi = batch_graph(batch, lookup, net.n_types, mean, std, t - 1, radius, zero_robot, net.impl, vscale,
                     radius_robot=radius_robot, edge_units=edge_units)
    raw, _ = gi.run(net)  # [T-1, Rn, 5]
    rows, wb, wi = node_index(gi.plan)
    p = params_from_raw(raw[:, rows])
    x_m = batch.pos[wb, wi].transpose(0, 1)  # [T, Nn, 2]
    present = batch.mask[wb, wi].transpose(0, 1)  # [T, Nn]
    counted = batch.mask[wb, wi, : batch.obs_len].sum(dim=1) >= min_target_steps(batch.obs_len)  # [Nn]
    valid = present[:-1] & present[1:] & counted[None]
    if future_only:  # output t predicts step t + 1: the future steps are t + 1 >= obs_len
        valid[: batch.obs_len - 1] = False
    x = (x_m - mean) / std
    # outputs that are steps (RRNN-Vel, residual RRNN-Pos) are scored on the step in velocity units; for the residual
    # form that is the position NLL up to a constant
    nll = bivariate_nll(p, (x[1:] - x[:-1]) / gi.vscale if net.incremental else x[1:])
    if net.velocity:
        speed = torch.linalg.vector_norm(x_m[1:] - x_m[:-1], dim=-1) * batch.hz
        weight = torch.where(speed > slow_speed, 1.0, slow_weight) * valid
    else:
        weight = valid.to(p.dtype)
    return (nll * weight).sum(), valid.sum()


# --- the zoo models ------------------------------------------------------------------------------------------


def training_types(train: Any, max_windows: int = 20000) -> dict[str, int]:
    """Row counts of the non-controlled agent types in (up to `max_windows` of) the training windows (over their
    in-memory parts: a lazy window set reads its scenes a buffer at a time)."""
    counts = np.zeros(len(AGENT_TYPES), np.int64)
    for sub in train.limit(max_windows, seed=0).parts():
        rows = sub.rows
        lengths = sub.row_end - sub.row_start
        if not len(lengths) or int(lengths.sum()) == 0:
            continue
        first = np.repeat(np.cumsum(lengths) - lengths, lengths)
        ridx = np.arange(int(lengths.sum()), dtype=np.int64) - first + np.repeat(sub.row_start, lengths)
        counts += np.bincount(rows.types[ridx][~rows.controlled[ridx]], minlength=len(AGENT_TYPES))
    return {AGENT_TYPES[i]: int(c) for i, c in enumerate(counts) if c > 0}


EDGE_SCALES = ("table", "fitted")
"""Units of ResponseRNN's spatial-edge inputs (`[model] edge_scale`)."""

PRECISIONS = ("float32", "bfloat16")
"""Inference precisions of ResponseRNN (`set_precision`)."""

MAX_EDGES_PER_PASS = 60000
"""Prediction and sampling split a batch into passes of at most about this many edges (bounded memory)."""

class _ResponseRNNModel(TorchTrajectoryModel):
    """ResponseRNN as a zoo model; subclasses fix the output variant (positions or velocities)."""

    velocity: ClassVar[bool] = False
    config_types: ClassVar[dict[str, Any]] = {"types": list[str]}
    reads_robot_plan = True  # the robot's next planned position is a node input (the paper's idea)
    default_config: ClassVar[dict[str, Any]] = {
        "embed": 64,  # ReLU embeddings of edge inputs and node inputs
        "edge_hidden": 128,  # edge LSTM size
        "node_hidden": 64,  # node LSTM size
        "att_dim": 64,  # attention dimension d_e
        "radius": 0.0,  # spatial edges only between agents closer than this (metres); 0 = every pair
        "radius_robot": True,  # the radius limits the edges to the robot too (False: every agent sees the robot)
        "types": [],  # node types (schema names); [] = the types of the training windows
        "fallback_type": "",  # type used for unseen types; "" = the most frequent training type
        "zero_robot": False,  # ablation: no edge to the robot, so neither its plan nor its presence is seen
        "impl": "grouped",  # "grouped": one call for all type pairs per step; "loop": one call per type pair
        "fused": True,  # predictions on the CPU run the fused C++ roll-out (same numbers, fewer calls)
        "residual": False,  # RRNN-Pos: False (the paper, Eq. 9): absolute positions; True: current position + output
        "loss_steps": "future",  # "future" (the paper): the loss spans t_obs+1 .. t_pred; "all": every step
        "slow_speed": 0.1,  # RRNN-Vel loss weighting: agents slower than this (m/s) ...
        "slow_weight": 0.2,  # ... weigh this much
        "edge_scale": "table",  # spatial-edge inputs in "table" units (the paper: standardised positions) or
        #   "fitted": agent-agent and agent-robot offsets each divided by their near-field RMS (rrnn_vel_es)
    }
    legacy_config: ClassVar[dict[str, Any]] = {"loss_steps": "all"}  # saved before issue 12

    def _types(self) -> tuple[list[str], str]:
        types = list(self.config["types"]) or list(self.extra.get("types", [])) or ["pedestrian"]
        unknown = [t for t in types if t not in AGENT_TYPES]
        if unknown:
            raise TrajkitError(f"model {self.name!r}: unknown agent type(s) {unknown}; known: {', '.join(AGENT_TYPES)}")
        fb = self.config["fallback_type"] or self.extra.get("fallback_type") or types[0]
        if fb not in types:
            raise TrajkitError(f"model {self.name!r}: fallback_type {fb!r} is not one of its types {types}")
        return types, fb

    def unseen_types_note(self, types: Iterable[str]) -> str:
        """Agent types without their own node network: predicted with the fallback type's (the most frequent
        training type unless the config names one)."""
        known, fb = self._types()
        unseen = sorted(set(types) - set(known) - {"robot"})
        if not unseen:
            return ""
        return (f"agent type(s) {', '.join(unseen)} never seen in training (its types: {', '.join(known)}): "
                f"predicted with the {fb} networks")

    def build(self) -> torch.nn.Module:
        check_loss_steps(self.name, self.config)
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
        if self.config["edge_scale"] == "fitted":
            self.extra["edge_std"], self.extra["robot_edge_std"] = edge_offset_scale(train)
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
                "vscale": motion / self.std_t, "radius_robot": bool(self.config["radius_robot"]),
                "zero_robot": bool(self.config["zero_robot"]), "edge_units": self._edge_units()}

    def _edge_units(self) -> EdgeUnits:
        """(agent-agent, agent-robot) multipliers [2] of the standardised spatial-edge inputs, or None for the table's
        units: std / RMS offset, so that an input is an offset in units of its own RMS (edge_scale = "fitted")."""
        scale = check_choice(self.name, self.config, "edge_scale", EDGE_SCALES)
        if scale == "table":
            return None
        if "edge_std" not in self.extra:
            raise TrajkitError(f"model {self.name!r}: edge_scale = \"fitted\" needs the offsets' RMS fitted on "
                               "training windows (extra edge_std), which this model lacks")
        def unit(key: str) -> torch.Tensor:
            return self.std_t / torch.tensor(self.extra[key], dtype=torch.float32, device=self.device)
        return unit("edge_std"), unit("robot_edge_std")

    def loss_terms(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced NLL of the future steps (or, with loss_steps = "all", of every step; see
        teacher_forced_loss): (sum, count)."""
        return teacher_forced_loss(self.net, batch, **self._args(), slow_speed=float(self.config["slow_speed"]),
                                   slow_weight=float(self.config["slow_weight"]),
                                   future_only=self.config["loss_steps"] == "future")

    def set_precision(self, precision: str) -> None:
        """Inference precision: "float32" (the default) or "bfloat16", the fused roll-out's LSTM and node-input
        products rounded to bfloat16 with float32 sums (a faster option for planning on CPUs with AMX or AVX512-BF16;
        its speed is measured by bench/plan_latency.py, its effect on predictions and path rankings by
        `trajkit eval-response --precision`, docs/respond.md)."""
        if precision not in PRECISIONS:
            raise TrajkitError(f"model {self.name!r}: precision {precision!r} is not one of {', '.join(PRECISIONS)}")
        bf16 = precision == "bfloat16"
        if bf16 and not (self.net.fused and self.device.type == "cpu" and fused.ops() is not None):
            raise TrajkitError(f"model {self.name!r}: bfloat16 inference needs the fused C++ roll-out on the CPU "
                               f"(fused = true in its config, kernels built: {fused.build_error() or 'disabled'})")
        if bf16 and not fused.ops().bf16_available():
            raise TrajkitError(f"model {self.name!r}: bfloat16 inference needs torch's MKL bfloat16 product, which "
                               "this torch build lacks")
        self.net.bf16 = bf16

    @property
    def precision(self) -> str:
        """The inference precision `set_precision` chose."""
        return "bfloat16" if getattr(self.net, "bf16", False) else "float32"

    @torch.inference_mode()
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Roll the graph out over batch.pred_len steps, feeding back the predicted means and the robot's plan."""
        batch = self.prepared(batch, robot_future)
        parts = [rollout(self.net, slice_batch(batch, sl), **self._args())[0]
                 for sl in window_chunks(batch, MAX_EDGES_PER_PASS)]
        return Prediction(params=torch.cat(parts, dim=0))

    @torch.inference_mode()
    def predict_branches(self, batch: Batch, robot_futures: torch.Tensor) -> Prediction:
        """For a one-window `batch` and P robot paths `robot_futures` [P, pred_len, 2]: what
        `predict(repeat_batch(batch, P), robot_futures)` gives (to float rounding; tests/test_plan_latency_paths.py),
        with the observed steps before the paths enter run once on the window alone (`branch_state`), and only the
        last observed step and the roll-out run per path."""
        one = self.prepared(batch)
        if one.size != 1:
            raise ValueError(f"predict_branches takes one window, got {one.size}")
        rep = self.prepared(repeat_batch(one, int(robot_futures.shape[0])), robot_futures)
        if one.obs_len < 2:  # nothing before the branch
            return self.predict(rep)
        args = self._args()
        resume = branch_state(self.net, one, **args)
        parts = [rollout(self.net, slice_batch(rep, sl), **args, resume=resume)[0]
                 for sl in window_chunks(rep, MAX_EDGES_PER_PASS)]
        return Prediction(params=torch.cat(parts, dim=0))

    @torch.inference_mode()
    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0
               ) -> torch.Tensor:
        """k roll-outs per window, each feeding back a draw from the predicted Gaussian: [k, B, N, P, 2] metres."""
        batch = self.prepared(batch, robot_future)
        g = torch.Generator().manual_seed(seed)
        return chunked_samples(batch, k, MAX_EDGES_PER_PASS, lambda sub: rollout(
            self.net, repeat_batch(sub, k), **self._args(), sample=True, generator=g, shared=(sub, k))[1])


@registry.register("rrnn_vel")
class RRNNVel(_ResponseRNNModel):
    """ResponseRNN predicting velocities (per-step displacements); speed-weighted NLL."""

    display_name = "RRNN-Vel"
    velocity = True


@registry.register("rrnn_pos")
class RRNNPos(_ResponseRNNModel):
    """ResponseRNN predicting positions; NLL of positions."""

    display_name = "RRNN-Pos"
    velocity = False


@registry.register("rrnn_pos_res")
class RRNNPosResidual(RRNNPos):
    """Variant: RRNN-Pos whose mean is the current position plus the output (residual = true; zoo/rrnn_pos_res.toml),
    so its loss is RRNN-Vel's with alpha = 1: our earlier default, kept to measure what the paper's absolute form
    costs."""

    display_name = "RRNN-Pos (residual)"
    default_config: ClassVar[dict[str, Any]] = {**RRNNPos.default_config, "residual": True}


@registry.register("rrnn_vel_allsteps")
class RRNNVelAllSteps(RRNNVel):
    """Variant: RRNN-Vel whose loss spans every step of the window, observed ones included (loss_steps = "all";
    zoo/rrnn_vel_allsteps.toml): our earlier default, kept to measure what the paper's future-only loss changes."""

    display_name = "RRNN-Vel (all-step loss)"
    default_config: ClassVar[dict[str, Any]] = {**RRNNVel.default_config, "loss_steps": "all"}


@registry.register("rrnn_vel_norobot")
class RRNNVelNoRobot(RRNNVel):
    """Ablation: RRNN-Vel with the robot's input removed (zero_robot: no edge to the controlled agent, so neither its
    plan nor its presence is seen; zoo/rrnn_vel_norobot.toml), trained and evaluated the same way, to measure what
    knowing the robot's plan is worth."""

    display_name = "RRNN-Vel (no robot input)"
    reads_robot_plan = False  # it has no edge to the robot: a planned path cannot change its output
    default_config: ClassVar[dict[str, Any]] = {**RRNNVel.default_config, "zero_robot": True}

    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        "zero_robot": (True, "the ablation without the robot", "rrnn_vel for the model with it")}


@registry.register("rrnn_vel_es")
class RRNNVelEdgeScaled(RRNNVel):
    """Variant: RRNN-Vel whose spatial-edge inputs are offsets in units of their own RMS (edge_scale = "fitted":
    agent-agent and agent-robot edges each, under 5 m; zoo/rrnn_vel_es.toml), not in the table's position units, in
    which a metre of robot plan is a few hundredths of an input unit (issue 22, item 3). Not the paper's."""

    display_name = "RRNN-Vel (edge inputs in their own units)"
    default_config: ClassVar[dict[str, Any]] = {**RRNNVel.default_config, "edge_scale": "fitted"}

    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        "edge_scale": ("fitted", "the variant with edge inputs in their own units",
                       "rrnn_vel for the paper's standardised positions")}


@registry.register("rrnn_vel_r4")
class RRNNVelRadius4(RRNNVel):
    """Variant: RRNN-Vel whose spatial edges between agents join only agents closer than 4 m (radius = 4), every
    agent keeping its edge to the robot (radius_robot = false; zoo/rrnn_vel_r4.toml): fewer edges, so `trajkit
    plan` scores its candidate paths faster (issue 13), and every agent still responds to the robot's plan; its
    accuracy against the full graph is on its card."""

    display_name = "RRNN-Vel (4 m radius between agents)"
    default_config: ClassVar[dict[str, Any]] = {**RRNNVel.default_config, "radius": 4.0, "radius_robot": False}

    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        "radius": (4.0, "the 4 m radius graph", "rrnn_vel for the full graph"),
        "radius_robot": (False, "the graph whose agents all keep their edge to the robot",
                         "rrnn_vel with radius = 4 for a radius that cuts those edges too")}


@registry.register("rrnn_vel_r4_e64")
class RRNNVelRadius4Edge64(RRNNVelRadius4):
    """Variant: `rrnn_vel_r4` with a 64-unit edge LSTM instead of the paper's 128 (zoo/rrnn_vel_r4_e64.toml), the
    edge LSTM over every agent pair and candidate path being most of a `trajkit plan` call; latency and accuracy
    against rrnn_vel_r4 and RRNN-Vel are on its card."""

    display_name = "RRNN-Vel (4 m radius, 64-unit edge LSTM)"
    default_config: ClassVar[dict[str, Any]] = {**RRNNVelRadius4.default_config, "edge_hidden": 64}

    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {
        **RRNNVelRadius4.fixed_config,
        "edge_hidden": (64, "the variant with a 64-unit edge LSTM", "rrnn_vel_r4 for the paper's 128 units")}
