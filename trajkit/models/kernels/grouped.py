"""Grouped (per-type) layers for graph models: many small weight sets applied to type-sorted rows in one call.

ResponseRNN shares parameters by agent type and ordered type pair, so one time step applies up to |K|^2 different
LSTM cells. Rows (edges or nodes) are sorted by group once per forward pass; `grouped_matmul` then multiplies each
group's contiguous row block by that group's weight in a single `torch._grouped_mm` call (empty groups cost
nothing). `impl="loop"` runs one matmul per present group instead: the slower layout, kept for the before/after
benchmark and as the fallback where `torch._grouped_mm` is missing or does not apply (CUDA float32).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from trajkit.models.kernels import fused

HAS_GROUPED_MM = hasattr(torch, "_grouped_mm")


@dataclass
class Groups:
    """Rows sorted by group: `offs` [G] int32 cumulative row ends (for torch._grouped_mm), `group` [R] long per row,
    and `bounds`, the (group, start, end) of every non-empty group (for the per-group loop)."""

    group: torch.Tensor
    offs: torch.Tensor
    bounds: list[tuple[int, int, int]]

    @classmethod
    def from_sorted(cls, group: torch.Tensor, n_groups: int) -> Groups:
        """Groups of rows whose group ids `group` [R] are already sorted ascending."""
        counts = torch.bincount(group, minlength=n_groups)
        ends = torch.cumsum(counts, 0)
        c, e = counts.tolist(), ends.tolist()
        bounds = [(g, e[g] - c[g], e[g]) for g in range(n_groups) if c[g] > 0]
        return cls(group=group, offs=ends.to(torch.int32), bounds=bounds)

    @property
    def rows(self) -> int:
        """Number of rows R."""
        return int(self.group.shape[0])


def grouped_matmul(x: torch.Tensor, w: torch.Tensor, groups: Groups, impl: str = "grouped") -> torch.Tensor:
    """x [R, I] (rows sorted by group) times each row's group weight w [G, I, O] -> [R, O]."""
    if groups.rows == 0:
        return x.new_zeros(0, w.shape[-1])
    if impl == "grouped" and HAS_GROUPED_MM and x.dtype == torch.float32 and x.device.type == "cpu":
        return torch._grouped_mm(x, w, offs=groups.offs)
    return torch.cat([x[a:b] @ w[g] for g, a, b in groups.bounds])


def inference_cached(module: torch.nn.Module, key: Any, build: Callable[[], Any]) -> Any:
    """build(), cached on `module` under `key` while autograd is off; recomputed when any parameter changed (its
    version counter or storage moved). For weights rearranged once per forward pass (stacked, selected, folded)."""
    if torch.is_grad_enabled():
        return build()
    params = list(module.parameters())
    try:
        full = (key, tuple(p._version for p in params), tuple(p.data_ptr() for p in params))
    except RuntimeError:  # parameters created under inference_mode have no version counter
        return build()
    cache = module.__dict__.setdefault("_inference_cache", {})
    if full not in cache:
        cache.clear()  # one entry: the latest graph's
        cache[full] = build()
    return cache[full]


def with_bias_row(w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Weights [G, I, O] and biases [G, O] -> [G, I + 1 + pad, O]: the bias as an extra input row, zero rows up to
    a multiple of 4 (so that rows stay 16-byte aligned for torch._grouped_mm). Inputs that carry `bias_columns`
    then need one matmul and no separate bias pass (the torch path and the fused kernels)."""
    pad = (-(w.shape[1] + 1)) % 4
    return torch.cat([w, b[:, None], w.new_zeros(w.shape[0], pad, w.shape[2])], dim=1)


def bias_columns(rows: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """The input columns that meet `with_bias_row`'s extra rows: [rows, width], ones in the first column."""
    t = like.new_zeros(rows, width)
    t[:, 0] = 1.0
    return t


def uniform_(t: torch.Tensor, fan_in: int) -> torch.Tensor:
    """In-place U(-1/sqrt(fan_in), 1/sqrt(fan_in)), the initialisation of torch's Linear and LSTM layers."""
    bound = 1.0 / math.sqrt(fan_in)
    with torch.no_grad():
        return t.uniform_(-bound, bound)


class GroupedLinear(torch.nn.Module):
    """G independent affine maps I -> O, stored stacked: weight [G, I, O], bias [G, O]."""

    def __init__(self, n_groups: int, d_in: int, d_out: int):
        super().__init__()
        self.weight = torch.nn.Parameter(uniform_(torch.empty(n_groups, d_in, d_out), d_in))
        self.bias = torch.nn.Parameter(uniform_(torch.empty(n_groups, d_out), d_in))


class GroupedLSTMCell(torch.nn.Module):
    """G independent LSTM cells (gate order i, f, o, g), weights stacked per group: w_ih [G, I, 4H], w_hh [G, H, 4H]."""

    def __init__(self, n_groups: int, d_in: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.w_ih = torch.nn.Parameter(uniform_(torch.empty(n_groups, d_in, 4 * hidden), hidden))
        self.w_hh = torch.nn.Parameter(uniform_(torch.empty(n_groups, hidden, 4 * hidden), hidden))
        self.bias = torch.nn.Parameter(uniform_(torch.empty(n_groups, 4 * hidden), hidden))


class FusedLSTMCell(torch.autograd.Function):
    """The LSTM state update as one C++ kernel forward and one backward (trajkit.models.kernels.fused): replaces about a
    dozen pointwise tensors and a split (whose backward concatenates four gradient blocks) per cell and step."""

    @staticmethod
    def forward(ctx: Any, gates: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, c_new, act, tanh_c = fused.ops().lstm_cell_forward(gates, c)
        ctx.save_for_backward(act, c, tanh_c)
        return h, c_new

    @staticmethod
    def backward(ctx: Any, grad_h: torch.Tensor | None, grad_c: torch.Tensor | None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        act, c, tanh_c = ctx.saved_tensors
        grad_h = torch.zeros_like(c) if grad_h is None else grad_h
        grad_c = torch.zeros_like(c) if grad_c is None else grad_c
        d_gates, d_c = fused.ops().lstm_cell_backward(grad_h, grad_c, act, c, tanh_c)
        return d_gates, d_c


def lstm_pointwise(gates: torch.Tensor, c: torch.Tensor, hidden: int, inplace: bool = False, use_fused: bool = True
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """LSTM state update from the pre-activation gates [R, 4H] (order i, f, o, g). `inplace` (no autograd) reuses
    the gates' memory. With autograd on the CPU in float32 (and `use_fused`) it is one fused kernel with its own
    backward (FusedLSTMCell, same numbers to float rounding); otherwise the gates are split once (slicing would
    zero-fill a full-size gradient per slice in the backward pass)."""
    if not inplace and use_fused and fused.cell_applies(gates):
        return FusedLSTMCell.apply(gates, c)
    if inplace:
        sig = gates[:, : 3 * hidden].sigmoid_()
        g = gates[:, 3 * hidden :].tanh_()
        i, f, o = sig[:, :hidden], sig[:, hidden : 2 * hidden], sig[:, 2 * hidden :]
    else:
        i, f, o, g = gates.split(hidden, dim=1)
        i, f, o, g = torch.sigmoid(i), torch.sigmoid(f), torch.sigmoid(o), torch.tanh(g)
    c_new = torch.addcmul(f * c, i, g)
    h_new = o * torch.tanh(c_new)
    return h_new, c_new


PAD_SLACK = 1.1
"""A padded layout is used when its rows are at most PAD_SLACK x the real rows (+ PAD_EXTRA): padding costs
arithmetic, so it only pays where it is nearly free."""
PAD_EXTRA = 16


@dataclass
class Layout:
    """Where the rows of one grouped layer live; only the present (non-empty) groups' weights are used.

    padded: each present group owns a block of `block` rows (real rows first, then inactive dummy rows), so a
    grouped matmul is one `torch.bmm` over the present groups' weights. sorted: rows sorted by group with no padding,
    multiplied by one torch._grouped_mm call over the present groups (`impl="grouped"`) or by one matmul per
    present group (`impl="loop"`, the one-call-per-type-pair layout).
    """

    padded: bool
    n_rows: int
    block: int
    present: torch.Tensor  # [Gp] ids of the non-empty groups
    group: torch.Tensor  # [R] group of every row (a dummy row: its block's group)
    real: torch.Tensor  # [R] bool, False for dummy rows
    groups: Groups | None  # the sorted layout's groups, numbered 0..Gp-1 over the present groups
    impl: str

    @classmethod
    def build(cls, group_sorted: torch.Tensor, n_groups: int, impl: str = "grouped"
              ) -> tuple[Layout, torch.Tensor]:
        """A layout for rows with ascending group ids; also the layout row of each of them."""
        dev = group_sorted.device
        r = int(group_sorted.shape[0])
        counts = torch.bincount(group_sorted, minlength=n_groups)
        present = counts.nonzero().squeeze(1)
        gp, blk = int(present.shape[0]), (int(counts.max()) if r else 0)
        block_of = torch.full((n_groups,), -1, dtype=torch.long, device=dev)
        block_of[present] = torch.arange(gp, device=dev)
        if impl == "grouped" and r and gp * blk <= PAD_SLACK * r + PAD_EXTRA:
            start = torch.cumsum(counts, 0) - counts
            rank = torch.arange(r, device=dev) - start[group_sorted]
            where = block_of[group_sorted] * blk + rank
            real = torch.zeros(gp * blk, dtype=torch.bool, device=dev)
            real[where] = True
            return cls(True, gp * blk, blk, present, present.repeat_interleave(blk), real, None, impl), where
        groups = Groups.from_sorted(block_of[group_sorted], gp)
        where = torch.arange(r, device=dev)
        real = torch.ones(r, dtype=torch.bool, device=dev)
        return cls(False, r, blk, present, group_sorted, real, groups, impl), where

    def key(self) -> tuple[int, ...]:
        """The present groups, as a hashable key (for caching selected weights)."""
        return tuple(self.present.tolist())

    def select(self, w: torch.Tensor) -> torch.Tensor:
        """The weights [G, ...] this layout multiplies with: the present groups' [Gp, ...]."""
        return w.index_select(0, self.present)

    def segments(self) -> torch.Tensor:
        """[S, 3] int64 (index into the `select`ed weights, first row, end row) of every block of rows that one
        weight multiplies: a padded layout's blocks, or a sorted layout's non-empty groups (the fused kernels)."""
        if self.padded:
            gp, blk = int(self.present.shape[0]), self.block
            return torch.tensor([(i, i * blk, (i + 1) * blk) for i in range(gp)], dtype=torch.long).view(-1, 3)
        assert self.groups is not None
        return torch.tensor(self.groups.bounds, dtype=torch.long).view(-1, 3)

    def rows_of(self, v: torch.Tensor) -> torch.Tensor:
        """A per-group tensor [G, ...] expanded to one entry per row [R, ...] (e.g. biases)."""
        return v[self.group]

    def mm(self, x: torch.Tensor, w_sel: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        """Row-wise x [R, I] @ own group's weight (from `select`) [+ add [R, O]] -> [R, O]."""
        if self.padded:
            gp, blk = int(self.present.shape[0]), self.block
            xb = x.reshape(gp, blk, x.shape[-1])
            if add is None:
                return torch.bmm(xb, w_sel).view(self.n_rows, -1)
            return torch.baddbmm(add.reshape(gp, blk, -1), xb, w_sel).view(self.n_rows, -1)
        assert self.groups is not None
        if len(self.groups.bounds) == 1:  # one group: a plain matmul
            return x @ w_sel[0] if add is None else torch.addmm(add, x, w_sel[0])
        out = grouped_matmul(x, w_sel, self.groups, self.impl)
        return out if add is None else out + add

    def mm_time(self, x: torch.Tensor, w_sel: torch.Tensor, add: torch.Tensor) -> torch.Tensor:
        """The same for every step at once: x [T, R, I] -> [T, R, O] (+ add [R, O] at every step)."""
        t, r, i = x.shape
        if self.padded:
            gp, blk = int(self.present.shape[0]), self.block
            xb = x.view(t, gp, blk, i).transpose(0, 1).reshape(gp, t * blk, i)
            out = torch.bmm(xb, w_sel).view(gp, t, blk, -1).transpose(0, 1).reshape(t, r, -1)
            return out + add
        assert self.groups is not None
        g = self.groups
        tg = Groups(group=g.group.repeat_interleave(t), offs=g.offs * t, bounds=[(k, a * t, b * t) for k, a, b in
                                                                                   g.bounds])
        out = grouped_matmul(x.transpose(0, 1).reshape(r * t, i), w_sel, tg, self.impl).view(r, t, -1)
        return out.transpose(0, 1) + add
