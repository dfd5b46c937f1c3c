"""Evaluate a zoo model on windows: one record per target agent per window, then summaries by dataset, agent type
and close range (metric definitions in trajkit.metrics, protocol in docs/metrics.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from trajkit import metrics
from trajkit.models.base import TrajectoryModel
from trajkit.progress import progress
from trajkit.schema import AGENT_TYPES
from trajkit.windows import WindowSet

METRICS = ("ade", "fde", "nll", "min_ade", "min_fde")


def evaluate_model(model: TrajectoryModel, windows: WindowSet, k: int = 20, batch_size: int = 128, seed: int = 0
                   ) -> pd.DataFrame:
    """Per-target records (dataset, scene, start_frame, agent_id, agent_type, close_range, has_robot, metrics)."""
    recs: list[pd.DataFrame] = []
    for bi, batch in enumerate(progress(windows.batches(batch_size), desc=f"evaluate {model.name}",
                                        total=windows.n_batches(batch_size))):
        obs = batch.obs_len
        with torch.no_grad():
            pred = model.predict(batch)
            samples = model.sample(batch, k, seed=seed + bi) if k > 0 else None
        params = pred.params.detach().cpu().float()
        sel = batch.target
        gt = batch.pos[:, :, obs:][sel]
        fmask = batch.mask[:, :, obs:][sel]
        row: dict[str, Any] = {
            "ade": metrics.ade(params[..., :2][sel], gt, fmask),
            "fde": metrics.fde(params[..., :2][sel], gt, fmask),
            "nll": metrics.nll(params[sel], gt, fmask),
        }
        if samples is not None:
            s = samples.detach().cpu().float()[:, sel]
            row["min_ade"] = metrics.min_ade(s, gt, fmask)
            row["min_fde"] = metrics.min_fde(s, gt, fmask)
        close = metrics.close_range(batch.pos[:, :, obs - 1], batch.robot_pos[:, obs - 1], batch.has_robot)
        b_idx, _ = torch.nonzero(sel, as_tuple=True)
        b_np = b_idx.numpy()
        df = pd.DataFrame({k_: v.numpy().astype(np.float64) for k_, v in row.items()})
        df.insert(0, "dataset", np.asarray(batch.dataset, dtype=object)[b_np])
        df.insert(1, "scene", np.asarray(batch.scene, dtype=object)[b_np])
        df.insert(2, "start_frame", batch.start_frame.numpy()[b_np])
        df.insert(3, "agent_id", batch.agent_id[sel].numpy())
        df.insert(4, "agent_type", np.asarray(AGENT_TYPES, dtype=object)[batch.types[sel].numpy()])
        df.insert(5, "has_robot", batch.has_robot[b_idx].numpy())
        df.insert(6, "close_range", close[sel].numpy())
        recs.append(df)
    out = pd.concat(recs, ignore_index=True) if recs else pd.DataFrame(columns=["dataset", *METRICS])
    for m in METRICS:
        if m not in out:
            out[m] = np.nan
    return out


def summarise(records: pd.DataFrame) -> pd.DataFrame:
    """Mean of each metric per dataset: overall, per agent type, and for close-range agents (rows `group`)."""
    parts = []
    for ds, g in records.groupby("dataset", sort=True):
        parts.append(_row(ds, "all", g))
        for t, gt in g.groupby("agent_type", sort=True):
            parts.append(_row(ds, f"type={t}", gt))
        if g["has_robot"].any():
            parts.append(_row(ds, "close-range", g[g["close_range"]]))
    return pd.DataFrame(parts)


def _row(dataset: str, group: str, g: pd.DataFrame) -> dict[str, Any]:
    """One summary row: counts and nan-means of the metrics."""
    out: dict[str, Any] = {"dataset": dataset, "group": group, "agents": int(len(g))}
    for m in METRICS:
        v = g[m].to_numpy(np.float64)
        out[m] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


def markdown_table(df: pd.DataFrame, floatfmt: str = "{:.3f}") -> str:
    """A DataFrame as a GitHub Markdown table (floats formatted with `floatfmt`)."""
    cols = list(df.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in df.iterrows():
        cells = [floatfmt.format(v) if isinstance(v, float) else str(v) for v in r.tolist()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def evaluate_named(model_dir: str | Path, data: str | Path, split: str = "test", k: int = 20,
                   max_windows: int | None = None, seed: int = 0, out: str | Path | None = None) -> str:
    """`trajkit evaluate`: load the model in `model_dir`, evaluate it on a split of `data`; return Markdown."""
    import json

    from trajkit import zoo
    from trajkit.errors import TrajkitError
    from trajkit.io import ensure_writable_dir, write_text_atomic
    from trajkit.windows import WindowSpec, load_windows, split_windows

    model = zoo.load(model_dir)
    hz = getattr(model, "horizon", {}) or {}
    if not {"obs_len", "pred_len"} <= set(hz):
        raise TrajkitError(f"{model_dir}: model records no horizon (obs_len, pred_len): was it trained?")
    ws = load_windows(data, WindowSpec(int(hz["obs_len"]), int(hz["pred_len"])))
    splits = split_windows(ws, seed=seed)
    chosen = {"test": splits.test, "val": splits.val, "train": splits.train, "all": ws}[split]
    chosen = chosen.limit(max_windows, seed=seed)
    if len(chosen) == 0:
        raise TrajkitError(f"{data}: no {split} windows for {hz['obs_len']}+{hz['pred_len']} steps")
    summ = summarise(evaluate_model(model, chosen, k=k, seed=seed))
    note = ""
    if getattr(model, "data_hash", "") and model.data_hash != ws.data_hash:
        note = "note: these tables are not the ones the model was trained on (data hash differs)\n"
    md = (f"{model.display_name} on {split} ({len(chosen)} windows, {hz['obs_len']}+{hz['pred_len']} steps; "
          f"metres, NLL in nats, best of {k})\n\n" + markdown_table(summ) + note)
    if out is not None:
        d = ensure_writable_dir(out)
        write_text_atomic(d / "evaluation.md", md)
        write_text_atomic(d / "evaluation.csv", summ.to_csv(index=False))
        rows = [{k_: (None if isinstance(v, float) and v != v else v) for k_, v in r.items()}
                for r in summ.to_dict(orient="records")]
        write_text_atomic(d / "evaluation.json", json.dumps({"model": model.name, "split": split, "rows": rows},
                                                             indent=2) + "\n")
    return md
