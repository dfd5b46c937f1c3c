"""Roll-out validation: what `trajkit evaluate` scores, computed on the validation windows after every epoch, so that
training can keep the checkpoint by the distribution the model predicts when it feeds back its own outputs.

The teacher-forced validation loss feeds the ground truth back at every step; `predict` (and respond, plan, the
sampled ADE) feed back the model's own outputs. The two can disagree sharply: a model whose predicted spread
collapses in roll-out still lowers its teacher-forced loss (issue 22, item 8). Here, per epoch:

- `rollout_ade`, `rollout_fde` (m): the mean-feedback roll-out of `predict`, over the targets present at the final
  predicted step (the agents trajkit.eval.evaluation scores: `batch.target & batch.mask[:, :, -1]`);
- `rollout_nll` (nats, metres): the mean NLL of the true future under `predict`'s Gaussians (`evaluate`'s `nll`);
- with `k` > 0, `rollout_sample_ade`, `rollout_sample_fde` (m): the mean over k roll-outs that feed back draws
  (`sample`, the paper's ADE/FDE), batch i seeded with `seed + i` (the same draws every epoch).

The per-agent metrics (`ade`, `fde`, `nll`) live here because models/ may not import eval/; trajkit.eval.metrics
re-exports them (one copy).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Literal

import torch

from trajkit.models.gaussian import bivariate_nll
from trajkit.table.batch import Batch

if TYPE_CHECKING:
    from trajkit.table.windows import WindowSet

Select = Literal["val_loss", "rollout_ade", "rollout_fde", "rollout_nll"]
"""The metrics training may keep its checkpoint by (lower is better): the teacher-forced validation loss, or one of
the mean-feedback roll-out's (deterministic: the same figure on any number of workers)."""

SELECT_CHOICES: tuple[str, ...] = Select.__args__
DEFAULT_SELECT: Select = "rollout_fde"
"""The paper does not state how its checkpoint was chosen; docs/training.md measures the choices."""

FIELDS = ("rollout_ade", "rollout_fde", "rollout_nll", "rollout_sample_ade", "rollout_sample_fde", "rollout_agents")
"""What `rollout_validation` returns (and every train_log.jsonl line records), in this order."""


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last axis of the present entries; NaN where none is present."""
    m = mask.to(values.dtype)
    n = m.sum(dim=-1)
    s = (values * m).nan_to_num(0.0).sum(dim=-1)
    return torch.where(n > 0, s / n.clamp(min=1), torch.full_like(s, float("nan")))


def displacement(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Euclidean distance [..., P] between predicted and true positions [..., P, 2]."""
    return torch.linalg.vector_norm(pred - gt, dim=-1)


def ade(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Average displacement error [M] of predicted positions [M, P, 2] over each agent's present future steps."""
    return masked_mean(displacement(pred, gt), mask)


def fde(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Final displacement error [M]: the distance at the last future step; NaN for agents absent there."""
    d = displacement(pred[..., -1, :], gt[..., -1, :])
    return torch.where(mask[..., -1], d, torch.full_like(d, float("nan")))


def nll(params: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood [M] (nats, metres) of the true positions under per-step Gaussians [M, P, 5]."""
    return masked_mean(bivariate_nll(params, gt), mask)


def scored(batch: Batch) -> torch.Tensor:
    """[B, N] the agents a roll-out is scored on: targets present at the final predicted step."""
    return batch.target & batch.mask[:, :, -1]


def scored_agents(windows: WindowSet, batch_size: int = 256) -> int:
    """How many agents of `windows` a roll-out validation scores."""
    return sum(int(scored(b).sum()) for b in windows.batches(batch_size))


def batch_sums(model: Any, batch: Batch, k: int, seed: int) -> torch.Tensor:
    """float64 [6]: the sums over `batch`'s scored agents of ADE, FDE and NLL of `predict`, of the mean ADE and FDE
    of `k` sampled roll-outs (0 when k = 0), and the number of agents."""
    sel = scored(batch)
    obs = batch.obs_len
    gt = batch.pos[:, :, obs:][sel].double()
    fmask = batch.mask[:, :, obs:][sel]
    with torch.no_grad():
        params = model.predict(batch).params.detach().cpu().double()[sel]
        out = [ade(params[..., :2], gt, fmask).sum(), fde(params[..., :2], gt, fmask).sum(),
               nll(params, gt, fmask).sum()]
        if k > 0:
            draws = model.sample(batch, k, seed=seed).detach().cpu().double()[:, sel]
            out += [torch.stack([ade(s, gt, fmask) for s in draws]).mean(dim=0).sum(),
                    torch.stack([fde(s, gt, fmask) for s in draws]).mean(dim=0).sum()]
        else:
            out += [torch.zeros((), dtype=torch.float64)] * 2
    return torch.stack([*out, torch.tensor(float(sel.sum()), dtype=torch.float64)])


def rollout_validation(model: Any, windows: WindowSet, batch_size: int, k: int = 0, seed: int = 0
                       ) -> dict[str, float]:
    """The roll-out metrics of FIELDS over `windows` (means over the scored agents; the sampled ones None when
    k = 0), plus `rollout_s`, the seconds it took. The global torch RNG state is left as it was, so that the
    training that follows draws what it would have drawn without this validation."""
    t0 = time.perf_counter()
    rng = torch.get_rng_state()
    try:
        total = torch.zeros(len(FIELDS), dtype=torch.float64)
        for i, batch in enumerate(windows.batches(batch_size)):
            total += batch_sums(model, batch, k, seed + i)
    finally:
        torch.set_rng_state(rng)
    n = float(total[-1])
    means = [float(v) / n if n else float("nan") for v in total[:-1].tolist()]
    out: dict[str, Any] = dict(zip(FIELDS[:-1], means, strict=True))
    if k == 0:
        out["rollout_sample_ade"] = out["rollout_sample_fde"] = None
    out["rollout_agents"] = int(n)
    out["rollout_s"] = round(time.perf_counter() - t0, 4)
    return out


def value(entry: dict[str, Any], select: str) -> float:
    """The selection metric `select` of a history entry (inf when missing or not finite: never the best)."""
    v = entry.get(select)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else math.inf


def as_vector(result: dict[str, Any]) -> list[float]:
    """FIELDS of a `rollout_validation` result as floats (None -> NaN), and its seconds last: what a broadcast
    carries."""
    return [float("nan") if result[f] is None else float(result[f]) for f in FIELDS] + [float(result["rollout_s"])]


def from_vector(values: list[float]) -> dict[str, Any]:
    """The inverse of `as_vector`."""
    out: dict[str, Any] = {f: (None if math.isnan(v) and f.startswith("rollout_sample") else v)
                           for f, v in zip(FIELDS, values[:-1], strict=True)}
    out["rollout_agents"] = int(out["rollout_agents"])
    out["rollout_s"] = values[-1]
    return out
