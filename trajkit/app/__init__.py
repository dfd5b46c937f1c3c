"""The application layer: what the CLI's commands do, composed from the library below (datasets, table, models,
eval). Nothing in the library imports this module."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, ensure_writable_dir, write_texts
from trajkit.eval.evaluation import evaluate_model, markdown_table, summarise
from trajkit.eval.metrics import PERSON_RADIUS_M, ROBOT_RADIUS_M
from trajkit.models import ddp as ddp_group
from trajkit.models import pretrained, registry
from trajkit.models.device import check_device
from trajkit.models.distributed import Group
from trajkit.models.training import train_config_for
from trajkit.table.lazy import DEFAULT_BUFFER_ROWS, load_lazy_windows
from trajkit.table.windows import WindowSet, WindowSpec, load_windows, split_windows


def train_named(name: str, data: str | Path, obs_len: int, pred_len: int, out: str | Path,
                config_path: str | Path | None = None, seed: int = 0, device: str = "cpu", resume: bool = False,
                ddp: bool = False, lazy: bool = False, buffer_rows: int | None = None, **overrides: Any) -> str:
    """`trajkit train`: windows from `data`, split, fit model `name` with its zoo config, save to `out`. With
    `ddp`, as one rank of a torchrun launch (trajkit.models.ddp): rank 0 alone writes under `out`. With `lazy`, the
    table stays on disk (trajkit.table.lazy: read a buffer of at most `buffer_rows` rows of scenes at a time).

    Returns a short human-readable summary (empty on ranks other than 0)."""
    if buffer_rows is not None and not lazy:
        raise TrajkitError("--buffer-rows sizes the scene buffer of --lazy; add --lazy or drop it")
    if ddp and overrides.get("workers") is not None:
        raise TrajkitError("--ddp and --workers: under torchrun every process is one rank; set their number with "
                           "torchrun --nproc-per-node, not --workers")
    with ddp_group.session(ddp, device) as group:
        return _train_named(group, name, data, obs_len, pred_len, out, config_path, seed, device, resume, lazy,
                            buffer_rows, **overrides)


def _train_named(group: Group | None, name: str, data: str | Path, obs_len: int, pred_len: int, out: str | Path,
                 config_path: str | Path | None, seed: int, device: str, resume: bool, lazy: bool,
                 buffer_rows: int | None, **overrides: Any) -> str:
    """`train_named` in this process, or as a rank of `group` (each rank loads the table; a failure on one stops
    all)."""
    cls = registry.get(name)
    sections = registry.load_config(name, config_path)
    rank0 = group is None or group.rank == 0
    if group is not None:
        device = str(group.device)  # cuda: this rank's GPU
    buffer_rows = (buffer_rows or DEFAULT_BUFFER_ROWS) if lazy else None
    cfg = train_config_for(name, sections, seed=seed, device=device, out_dir=str(out), resume=resume,
                           ddp=group is not None, lazy_buffer_rows=buffer_rows, **overrides)
    buffer_rows = cfg.lazy_buffer_rows  # a config's [train] lazy_buffer_rows reads lazily too

    def windows() -> Any:
        """This rank's windows, split (rank 0 checks --out first: only its machine need hold it)."""
        if rank0:
            check_writable(out)  # created once the data are known good: a bad input leaves no empty folder
        spec = WindowSpec(obs_len, pred_len)
        splits = split_windows(load_lazy_windows(data, spec, buffer_rows) if buffer_rows is not None
                               else load_windows(data, spec))
        if len(splits.train) == 0:
            raise TrajkitError(f"{data}: no training windows outside the test fold for {obs_len}+{pred_len} steps")
        if len(splits.val) == 0:  # the checkpoint is kept, and early stopping decided, on validation windows
            raise TrajkitError(f"no validation windows: {data} has none for {obs_len}+{pred_len} steps (the "
                               "validation split is the last part of each scene's non-test frames, or the fold "
                               "before the test fold), so no epoch can be chosen; use longer scenes or a shorter "
                               "horizon")
        return splits

    splits = ddp_group.everywhere(group, windows)
    ddp_group.same_everywhere(group, "table (data hash, windows)", (splits.train.data_hash, len(splits.train)))
    ddp_group.on_rank0(group, lambda: ensure_writable_dir(out))
    model = cls(sections["model"])
    t0 = time.perf_counter()
    history = model.fit(splits.train, splits.val, cfg)
    fit_s = time.perf_counter() - t0
    ddp_group.on_rank0(group, lambda: model.save(out))
    if not rank0:
        return ""
    n_train, n_val = len(splits.train), len(splits.val)
    used = [f"{min(n, cap)} of {n} {what} windows" if cap is not None and cap < n else f"{n} {what}"
            for n, cap, what in ((n_train, cfg.max_train_windows, "train"), (n_val, cfg.max_val_windows, "val"))]
    lines = [f"{name}: {used[0]} / {used[1]} / {len(splits.test)} test windows ({obs_len}+{pred_len} steps); "
             f"fitted in {fit_s:.1f} s"]
    kept = [h for h in history if h.get("best")]
    if kept:  # (models without a training loop, such as CTRV, have no epochs)
        lines.append(_kept_line(kept[-1], history))
    lines.append(f"saved to {out}")
    return "\n".join(lines)


def _kept_line(best: dict[str, Any], history: list[dict[str, Any]]) -> str:
    """What `trajkit train` says of the epoch it kept: by which metric, its validation figures, the speed and what
    the roll-out validation cost beside the training passes."""
    select = best.get("select", "val_loss")
    line = (f"kept epoch {best['epoch']} of {len(history)} by {select} {best[select]:.4f}: val loss "
            f"{best['val_loss']:.4f}")
    if best.get("rollout_fde") is not None:
        line += (f", roll-out ADE/FDE {best['rollout_ade']:.3f}/{best['rollout_fde']:.3f} m, NLL "
                 f"{best['rollout_nll']:.3f} ({best['rollout_windows']} validation windows)")
    wps = [h["windows_per_s"] for h in history if h.get("windows_per_s")]
    line += f"; {sum(wps) / max(len(wps), 1):.0f} training windows/s"
    train_s = sum(h.get("train_s") or 0.0 for h in history)
    roll_s = sum(h.get("rollout_s") or 0.0 for h in history)
    if train_s > 0 and roll_s > 0:
        line += f"; roll-out validation {roll_s:.1f} s ({100 * roll_s / train_s:.0f}% of the training passes)"
    return line


SPLITS = ("test", "val", "train", "all")
"""The window sets `trajkit evaluate --split` scores."""


def split_windows_of(data: str | Path, obs_len: int, pred_len: int, split: str) -> WindowSet:
    """The windows of one split of `data`: test, val or train (cut inside the folds, as training splits them), or
    all (every window of the table, across fold boundaries: folds matter for a training split, not for scoring a
    model that never saw the table)."""
    if split not in SPLITS:
        raise TrajkitError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
    if split == "all":
        return load_windows(data, WindowSpec(obs_len, pred_len, within_fold=False))
    splits = split_windows(load_windows(data, WindowSpec(obs_len, pred_len)))
    return {"test": splits.test, "val": splits.val, "train": splits.train}[split]


def evaluate_named(model_dir: str | Path, data: str | Path, split: str = "test", k: int = 20,
                   max_windows: int | None = None, seed: int = 0, out: str | Path | None = None,
                   device: str = "cpu", robot_future: str = "actual", robot_radius: float = ROBOT_RADIUS_M,
                   horizon: tuple[int, int] | None = None) -> str:
    """`trajkit evaluate`: load the model `model_dir` names (a folder, a pretrained name or a model that needs no
    weights: trajkit.models.pretrained; `horizon` (obs, pred) for the last) onto `device`, evaluate it on a split of
    `data` with the robot future `robot_future` (trajkit.eval.robot_futures) and the robot collision distance
    `robot_radius`; return Markdown (evaluation.json records the model's kind and the robot future)."""
    check_device(device)  # (also for a model without weights to move: an unknown device is the same error)
    source = pretrained.resolve(model_dir)
    model = pretrained.load(model_dir, horizon)
    if hasattr(model, "to"):
        model.to(device)
    hz = getattr(model, "horizon", {}) or {}
    if not {"obs_len", "pred_len"} <= set(hz):
        raise TrajkitError(f"{model_dir}: model records no horizon (obs_len, pred_len): was it trained?")
    chosen = split_windows_of(data, int(hz["obs_len"]), int(hz["pred_len"]), split)
    data_hash = chosen.data_hash
    chosen = chosen.limit(max_windows, seed=seed)
    if len(chosen) == 0:
        raise TrajkitError(f"{data}: no {split} windows for {hz['obs_len']}+{hz['pred_len']} steps"
                           + ("" if split == "all" else " inside the folds (--split all scores every window)"))
    recs = evaluate_model(model, chosen, k=k, seed=seed, robot_future=robot_future, robot_radius=robot_radius)
    summ = summarise(recs)
    note = ""
    if getattr(model, "data_hash", "") and model.data_hash != data_hash:
        note = "note: these tables are not the ones the model was trained on (data hash differs)\n"
    if source.kind == "by_name" and model.unfitted:
        note += f"note: {model.name} {model.unfitted}\n"
    unseen = model.unseen_types_note(recs["agent_type"].unique()) if len(recs) else ""
    if unseen:
        note += f"note: {unseen}\n"
    scored = (f"generative: ade/fde the mean of {k} roll-outs feeding back draws, min_* the best of them" if
              model.generative else "deterministic: ade/fde (and min_*) its one prediction")
    shown = summ
    if model.generative and k == 0:  # no draws: lead with the mean-feedback roll-out, as bench does
        scored = "generative, k = 0 (no roll-outs drawn): the mean-feedback roll-out's ADE/FDE"
        shown = summ.drop(columns=["ade", "fde", "min_ade", "min_fde"])
    where = {"all": "all: every window of the table, across fold boundaries"}.get(split, split)
    md = (f"{model.display_name} on {where} ({len(chosen)} windows, {hz['obs_len']}+{hz['pred_len']} steps; "
          f"metres, NLL in nats; {scored}; *_mean_fb: the roll-out feeding back the means; col_*: its collision "
          f"rates, Col-I, Col-II and within {robot_radius:g} m of the robot; robot future: {robot_future})\n\n"
          + markdown_table(shown) + note)
    if out is not None:
        rows = [{k_: (None if isinstance(v, float) and v != v else v) for k_, v in r.items()}
                for r in summ.to_dict(orient="records")]
        write_texts(out, {"evaluation.md": md, "evaluation.csv": summ.to_csv(index=False),
                          "evaluation.json": json.dumps({
                              "model": model.name, "model_source": {"spec": source.spec, "kind": source.kind},
                              "split": split, "obs_len": int(hz["obs_len"]), "pred_len": int(hz["pred_len"]),
                              "windows": len(chosen), "max_windows": max_windows, "seed": seed,
                              "generative": bool(model.generative), "k": k,
                              "notes": [n.removeprefix("note: ") for n in note.splitlines()],
                              "robot_future": robot_future, "robot_radius": robot_radius,
                              "person_radius": PERSON_RADIUS_M,
                              "robot_future_replaced_targets": int(recs["robot_future_replaced"].sum())
                              if "robot_future_replaced" in recs else 0,
                              "rows": rows}, indent=2) + "\n"})
    return md
