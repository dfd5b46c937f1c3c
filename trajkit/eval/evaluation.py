"""Evaluate a zoo model on windows: one record per target agent per window, then summaries by dataset, agent type
and close range (metric definitions in trajkit.eval.metrics, protocol in docs/metrics.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import torch

from trajkit.core import markdown
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.eval import metrics, robot_futures
from trajkit.models.base import TrajectoryModel, check_rate
from trajkit.table.schema import AGENT_TYPES
from trajkit.table.windows import WindowSet

METRICS = ("ade", "fde", "min_ade", "min_fde", "ade_mean_fb", "fde_mean_fb", "nll", "col_i", "col_ii", "col_robot")
"""Per-record metrics (docs/metrics.md): the paper's ADE/FDE (a generative model's mean over k roll-outs that feed
back draws; a deterministic model's one prediction), best-of-k, ADE/FDE of the roll-out that feeds back the means,
the NLL of its Gaussians, and whether that roll-out collides (Trajnet++ Col-I and Col-II, and with the robot)."""


def headline(k: int) -> tuple[str, str]:
    """The ADE/FDE columns a table leads with: the paper's (sampled roll-outs; a deterministic model's one
    prediction), or (k = 0, no sampling) the mean-feedback ones (a deterministic model's one prediction too)."""
    return ("ade", "fde") if k > 0 else ("ade_mean_fb", "fde_mean_fb")


def evaluate_model(model: TrajectoryModel, windows: WindowSet, k: int = 20, batch_size: int = 128, seed: int = 0,
                   robot_future: str = "actual", robot_radius: float = metrics.ROBOT_RADIUS_M) -> pd.DataFrame:
    """Per-target records (dataset, scene, start_frame, agent_id, agent_type, has_robot, robot_dist (m to the
    controlled agent at the last observed step, inf without one), close_range (within CLOSE_RANGE_M),
    robot_future_replaced (its window's robot future was replaced), METRICS).

    Scored: the targets present at the final predicted step, so that ADE and FDE average over the same agents.
    A generative model (`model.generative`): `ade`/`fde` the means over k roll-outs that each feed back draws (the
    paper's protocol; NaN when k = 0), `min_ade`/`min_fde` the best of them. A deterministic model is never
    sampled: all four are its one prediction's (the means of `predict`), for any k and seed. `ade_mean_fb`/
    `fde_mean_fb`, `nll` and the collisions (`metrics.collisions`, with `robot_radius` m for the robot) are those
    of `predict` (means fed back). The model predicts with the robot future `robot_future`
    (trajkit.eval.robot_futures); the robot collision compares with the actual one. Seeded: batch i draws with
    seed + i."""
    check_range("k", k)
    check_range("batch_size", batch_size)
    check_rate(model, windows.hz, "evaluation windows")
    robot_futures.check_robot_future(robot_future)
    metrics.check_robot_radius(robot_radius)
    recs: list[pd.DataFrame] = []
    for bi, batch in enumerate(progress(windows.batches(batch_size), desc=f"evaluate {model.name}",
                                        total=windows.n_batches(batch_size))):
        obs = batch.obs_len
        fed, replaced = robot_futures.with_robot_future(batch, robot_future)
        with torch.no_grad():
            pred = model.predict(fed)
            params = pred.params.detach().cpu().float()
            if not model.generative:
                samples: torch.Tensor | None = params[None, ..., :2]  # the one prediction
            else:
                samples = model.sample(fed, k, seed=seed + bi).detach().cpu().float() if k > 0 else None
        sel = metrics.scored(batch)  # scored: targets present at the final step (ADE and FDE alike)
        gt = batch.pos[:, :, obs:][sel]
        fmask = batch.mask[:, :, obs:][sel]
        row: dict[str, Any] = {
            "ade_mean_fb": metrics.ade(params[..., :2][sel], gt, fmask),
            "fde_mean_fb": metrics.fde(params[..., :2][sel], gt, fmask),
            "nll": metrics.nll(params[sel], gt, fmask),
        }
        if samples is not None:
            s = samples[:, sel]
            row["ade"] = metrics.mean_ade(s, gt, fmask)
            row["fde"] = metrics.mean_fde(s, gt, fmask)
            row["min_ade"] = metrics.min_ade(s, gt, fmask)
            row["min_fde"] = metrics.min_fde(s, gt, fmask)
        cols = metrics.collisions(params[..., :2], batch.mask[:, :, obs - 1], batch.pos[:, :, obs:],
                                  batch.mask[:, :, obs:], batch.robot_pos[:, obs:], batch.robot_mask[:, obs:],
                                  robot_radius=robot_radius)
        row.update({name: v[sel] for name, v in cols.items()})
        dist = metrics.robot_distance(batch.pos[:, :, obs - 1], batch.robot_pos[:, obs - 1], batch.has_robot)
        b_idx, _ = torch.nonzero(sel, as_tuple=True)
        b_np = b_idx.numpy()
        df = pd.DataFrame({k_: v.numpy().astype(np.float64) for k_, v in row.items()})
        df.insert(0, "dataset", np.asarray(batch.dataset, dtype=object)[b_np])
        df.insert(1, "scene", np.asarray(batch.scene, dtype=object)[b_np])
        df.insert(2, "start_frame", batch.start_frame.numpy()[b_np])
        df.insert(3, "agent_id", batch.agent_id[sel].numpy())
        df.insert(4, "agent_type", np.asarray(AGENT_TYPES, dtype=object)[batch.types[sel].numpy()])
        df.insert(5, "has_robot", batch.has_robot[b_idx].numpy())
        df.insert(6, "robot_dist", dist[sel].numpy().astype(np.float64))
        df.insert(7, "close_range", df["robot_dist"].to_numpy() <= metrics.CLOSE_RANGE_M)
        df.insert(8, "robot_future_replaced", replaced.cpu()[b_idx].numpy())
        recs.append(df)
    out = pd.concat(recs, ignore_index=True) if recs else pd.DataFrame(columns=["dataset", *METRICS])
    for m in METRICS:
        if m not in out:
            out[m] = np.nan
    return out


def summarise(records: pd.DataFrame) -> pd.DataFrame:
    """Mean of each metric per dataset: overall, per agent type, and for the agents within each of CLOSE_RANGES_M
    of the controlled agent (groups `within 5 m`, `within 2 m`; only where the dataset has one) (rows `group`)."""
    parts = []
    for ds, g in records.groupby("dataset", sort=True):
        parts.append(_row(ds, "all", g))
        for t, gt in g.groupby("agent_type", sort=True):
            parts.append(_row(ds, f"type={t}", gt))
        if g["has_robot"].any():
            for r in metrics.CLOSE_RANGES_M:
                parts.append(_row(ds, close_group(r), g[g["robot_dist"] <= r]))
    return pd.DataFrame(parts)


def close_group(radius: float) -> str:
    """The summary group name of the targets within `radius` m of the controlled agent."""
    return f"within {radius:g} m"


def _row(dataset: str, group: str, g: pd.DataFrame) -> dict[str, Any]:
    """One summary row: counts and nan-means of the metrics."""
    out: dict[str, Any] = {"dataset": dataset, "group": group, "agents": int(len(g))}
    for m in METRICS:
        v = g[m].to_numpy(np.float64)
        out[m] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


def markdown_table(df: pd.DataFrame, floatfmt: str = "{:.3f}") -> str:
    """A DataFrame as a GitHub Markdown table (floats formatted with `floatfmt`)."""
    return markdown.table(df.columns, (r.tolist() for _, r in df.iterrows()), fmt=lambda v: markdown.cell(v, floatfmt))
