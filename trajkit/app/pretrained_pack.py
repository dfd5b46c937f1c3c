"""`trajkit package-pretrained RUN`: a finished campaign run (trajkit.app.campaign: RUN/model, the `trajkit train`
folder; RUN/eval/evaluation.json; RUN/run.json, written last) packaged as the pretrained model NAME under the
pretrained root (trajkit.models.pretrained: zoo/pretrained/, shipped in the wheel), with its card.

The folder is the model folder as trained (model.json with its standardisation, horizon and history; weights.pt),
a card.json after torchvision's weights' `meta` and a card.md. With `half`, floating weights are stored as float16
only where the change this makes to the mean-feedback ADE and FDE on the run's test split, measured here, is under
`HALF_LIMIT_M` (1 mm); the change is recorded in the card. Every pretrained folder together stays within
`pretrained.SIZE_LIMIT_BYTES` (30 MB). Written whole or not at all (core.io.atomic_dir).
"""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch

from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_dir, atomic_path, read_json_object, write_text_atomic
from trajkit.core.markdown import table as md_table
from trajkit.eval.evaluation import METRICS, evaluate_model
from trajkit.models import pretrained, registry
from trajkit.models.base import MODEL_FILE, WEIGHTS_FILE, read_model_meta
from trajkit.models.training import load_tensors

HALF_LIMIT_M = 0.001
"""Half precision is allowed where it changes the test ADE and FDE by less than this (metres; issue 24)."""
TEST_KEYS = (*METRICS, "agents")
"""The test figures a card carries: the run's evaluation.json overall row (every metric of
trajkit.eval.evaluation.METRICS) and its target count."""


def default_name(run: dict[str, Any]) -> str:
    """The pretrained name of a campaign run: model@dataset_hH (fold and seed are on the card)."""
    return f"{run['model']}@{run['dataset']}_h{run['horizon']}"


def half_change(model_dir: Path, half_dir: Path, data: str | Path, max_windows: int | None) -> dict[str, Any]:
    """The change float16 weights make: mean-feedback ADE and FDE (metres, k = 0: deterministic) of the model in
    `model_dir` and in `half_dir` on the test split of `data` (at most `max_windows` windows, seeded)."""
    from trajkit.app import split_windows_of

    full, half = registry.load(model_dir), registry.load(half_dir)
    hz = full.horizon
    test = split_windows_of(data, int(hz["obs_len"]), int(hz["pred_len"]), "test").limit(max_windows, seed=0)
    if len(test) == 0:
        raise TrajkitError(f"{data}: no test windows to measure the half-precision change on")
    a, b = evaluate_model(full, test, k=0), evaluate_model(half, test, k=0)
    out: dict[str, Any] = {"measured_on": f"test split of {data}", "windows": len(test), "targets": len(a),
                           "metric": "mean-feedback roll-out (k = 0)"}
    for key in ("ade_mean_fb", "fde_mean_fb"):
        out[f"{key.split('_')[0]}_change_m"] = abs(float(b[key].mean()) - float(a[key].mean()))
    out["max_target_fde_change_m"] = float((b["fde_mean_fb"] - a["fde_mean_fb"]).abs().max())
    return out


def card_markdown(card: dict[str, Any]) -> str:
    """card.md: what the card.json says, for people."""
    t, hz = card["test"], card["horizon"]

    def v(key: str) -> str:
        return "–" if t.get(key) is None else f"{float(t[key]):.3f}"

    conv = {True: "yes", False: "no (stopped at the epoch limit)"}.get(card["converged"], "– (no optimiser)")
    rows = [["dataset", f"{card['dataset']} ({card['data']})"], ["fold, seed", f"{card['fold']}, {card['seed']}"],
            ["horizon", f"{hz['obs_len']} observed + {hz['pred_len']} predicted steps at {hz.get('hz', '–')} Hz"],
            ["optimiser steps", str(card["steps"])], ["windows seen", str(card["windows_seen"])],
            ["wall time", f"{card['wall_s'] / 60:.1f} min"], ["converged", conv],
            ["parameters", str(card["num_params"])], ["weights", card["precision"]],
            ["size (model.json and weights)", f"{card['size_bytes'] / 1e6:.2f} MB"],
            ["trained at commit", str(card["commit"])]]
    metrics = [["ADE / FDE (paper protocol, k = " + str(card["k"]) + ")", f"{v('ade')} / {v('fde')}"],
               ["ADE / FDE (mean feedback)", f"{v('ade_mean_fb')} / {v('fde_mean_fb')}"],
               ["minADE / minFDE", f"{v('min_ade')} / {v('min_fde')}"], ["NLL (nats)", v("nll")],
               ["collisions Col-I / Col-II / robot", f"{v('col_i')} / {v('col_ii')} / {v('col_robot')}"]]
    half = card.get("half_precision")
    note = ("" if not half else f"\nfloat16 weights change the mean-feedback ADE / FDE by "
            f"{1000 * half['ade_change_m']:.3f} / {1000 * half['fde_change_m']:.3f} mm on the mean (at most "
            f"{1000 * half['max_target_fde_change_m']:.3f} mm of one target's FDE; {half['windows']} windows of the "
            f"{half['measured_on']}); the test figures above are the float32 weights'.\n")
    return (f"# {card['name']}\n\n{card['display_name']} trained by the campaign run `{card['run']}`; load it with "
            f"`trajkit.load(\"{card['name']}\")` or `--model-dir {card['name']}`.\n\n"
            + md_table(["", ""], rows, fmt=str) + f"\nTest split ({t.get('agents', '–')} targets; metres):\n\n"
            + md_table(["metric", "value"], metrics, fmt=str) + note)


def package_run(run_dir: str | Path, name: str | None = None, half: bool = False, root: str | Path | None = None,
                max_windows: int | None = None, replace: bool = False) -> str:
    """Package the finished campaign run `run_dir` as pretrained model `name` (default `default_name`) under `root`
    (default `pretrained.root()`); float16 weights with `half` (their measured change under HALF_LIMIT_M, on at most
    `max_windows` test windows). Returns a one-line summary."""
    run_dir = Path(run_dir)
    run = read_json_object(run_dir / "run.json", "the run is not finished (campaign writes run.json last)")
    ev = read_json_object(run_dir / "eval" / "evaluation.json", "the run's test evaluation")
    model_dir = run_dir / "model"
    meta = read_model_meta(model_dir)
    name = name or default_name(run)
    if "@" not in name or "/" in name or name.startswith("."):
        raise TrajkitError(f"pretrained name {name!r} must read model@tag (e.g. rrnn_vel@citr_h12)")
    base = Path(root) if root is not None else pretrained.root()
    target = base / name
    if target.exists() and not replace:
        raise TrajkitError(f"{target} exists: pass --replace to ship this run under {name} instead")
    weights = model_dir / WEIGHTS_FILE
    if half and not weights.is_file():
        raise TrajkitError(f"{model_dir}: no {WEIGHTS_FILE} ({meta['name']} has no weights): drop --half")
    with atomic_dir(target) as tmp:
        tmp.mkdir()
        shutil.copy2(model_dir / MODEL_FILE, tmp / MODEL_FILE)
        state = load_tensors(weights) if weights.is_file() else {}
        if half:
            with atomic_path(tmp / WEIGHTS_FILE) as w:
                torch.save({k: v.half() if v.is_floating_point() else v for k, v in state.items()}, w)
            change = half_change(model_dir, tmp, run["data"], max_windows)
            worst = max(change["ade_change_m"], change["fde_change_m"])
            if worst >= HALF_LIMIT_M:
                raise TrajkitError(f"{run_dir}: float16 weights change the test ADE/FDE by {1000 * worst:.3f} mm "
                                   f"(at most {1000 * HALF_LIMIT_M:g} mm allowed): package it without --half")
        elif weights.is_file():
            shutil.copy2(weights, tmp / WEIGHTS_FILE)
        cls = registry.get(meta["name"])
        card = {"name": name, "model": meta["name"], "display_name": cls.display_name, "run": run.get("id"),
                "dataset": run.get("dataset"), "data": run.get("data"), "data_hash": meta.get("data_hash", ""),
                "fold": run.get("fold"), "seed": run.get("seed"), "horizon": meta.get("horizon", {}),
                "steps": run.get("steps"), "epochs": run.get("epochs"), "windows_seen": run.get("windows_seen"),
                "wall_s": run.get("wall_s"), "converged": run.get("converged"), "stopped": run.get("stopped"),
                "select": run.get("select"), "best_epoch": run.get("best_epoch"),
                "best_select_value": run.get("best_select_value"), "rule": run.get("rule"),
                "generative": bool(cls.generative), "k": ev.get("k"), "robot_future": ev.get("robot_future"),
                "test": {k: run.get("test", {}).get(k) for k in TEST_KEYS},
                "test_precision": "float32",  # the campaign's evaluation; half_precision gives float16's change
                "num_params": int(sum(v.numel() for v in state.values() if v.is_floating_point())),
                "precision": "float16" if half else "float32", "half_precision": change if half else None,
                "commit": run.get("commit"), "trained": run.get("finished"),
                "packaged": datetime.now(UTC).isoformat(timespec="seconds")}
        card["size_bytes"] = pretrained.folder_bytes(tmp)  # model.json and weights; the limit below counts the cards
        write_text_atomic(tmp / pretrained.CARD_JSON, json.dumps(card, indent=2) + "\n")
        write_text_atomic(tmp / pretrained.CARD_MD, card_markdown(card))
        others = sum(pretrained.folder_bytes(d) for n, d in pretrained.shipped(base).items() if n != name)
        total = others + pretrained.folder_bytes(tmp)
        if total > pretrained.SIZE_LIMIT_BYTES:
            raise TrajkitError(f"{name}: the pretrained models under {base} would take {total / 1e6:.1f} MB, over the "
                               f"{pretrained.SIZE_LIMIT_BYTES / 1e6:g} MB limit (try --half)")
    what = (f"float16 (ADE/FDE change {1000 * change['ade_change_m']:.3f}/{1000 * change['fde_change_m']:.3f} mm)"
            if half else "float32")
    return (f"packaged {run_dir} as {name} in {target}: {card['size_bytes'] / 1e6:.2f} MB, {what}; "
            f"{total / 1e6:.2f} MB of pretrained models in all")


def best_seeds(campaign_file: str | Path) -> dict[str, Path]:
    """Pretrained name -> run folder of the seed to ship, for every model, dataset and horizon of a campaign with a
    finished learned run: of several seeds the best roll-out validation (the run's kept `best_select_value`; ties:
    the lower seed) ships under the name and the others stay in the results (issue 24 item 3). Deterministic runs
    (no optimiser) are not packaged: they load by name without weights."""
    from trajkit.app.campaign import load_campaign, run_record

    camp = load_campaign(campaign_file)
    best: dict[str, tuple[float, int, Path]] = {}
    for run in camp.runs:
        rec = run_record(camp, run)
        if rec is None or rec.get("converged") is None or rec.get("best_select_value") is None:
            continue
        key = (float(rec["best_select_value"]), int(rec["seed"]), camp.run_dir(run))
        name = default_name(rec)
        if name not in best or key[:2] < best[name][:2]:
            best[name] = key
    return {name: v[2] for name, v in sorted(best.items())}


def package_campaign(campaign_file: str | Path, half: bool = False, root: str | Path | None = None,
                     max_windows: int | None = None) -> str:
    """Package the best seed of every finished learned model of a campaign (`best_seeds`), replacing what is shipped
    under those names; all of them or none (built in a copy of the pretrained folder that replaces it at the end:
    one model refused, e.g. over the size limit or a float16 change of 1 mm or more, leaves the folder as it was).
    One summary line per model; the last one gives the total size."""
    chosen = best_seeds(campaign_file)
    if not chosen:
        return f"{campaign_file}: no finished learned run to package yet\n"
    base = Path(root) if root is not None else pretrained.root()
    with atomic_dir(base) as tmp:
        if base.is_dir():
            shutil.copytree(base, tmp, symlinks=True)
        else:
            tmp.mkdir(parents=True)
        lines = [package_run(d, name=name, half=half, root=tmp, max_windows=max_windows, replace=True)
                 for name, d in chosen.items()]
    return "\n".join(line.replace(str(tmp), str(base)) for line in lines) + "\n"
