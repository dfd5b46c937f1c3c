"""`trajkit bench`: train (or load from the cache) every requested zoo model for every horizon, evaluate on the test
windows of a protocol (trajkit.eval.protocols: the paper's test fold, or leave-one-scene-group-out), and lay the
results out as the paper's Table 1 (one row per model; ADE/FDE per dataset and horizon), with close-range tables
where the data has a controlled agent and, for leave-one-out, the per-group table beside the published figures.

Trained models are cached under `<cache>/<name>-p<pred>-<key>/`, where the key hashes the model's name, its config,
the training settings, the window spec, the SHA-256 of the data files and of the code the model trains with (its
module and the training loop, windows and splits, with everything they import from trajkit, without comments and
docstrings: trajkit.core.provenance.code_hash), so a change that can alter the weights retrains and a docstring
edit does not. A pretrained name in --models
(`rrnn_vel@citr_h12`, trajkit.models.pretrained) is scored as shipped, never trained, at its own horizon only.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_dir, check_writable, ensure_writable_dir, write_texts
from trajkit.core.provenance import code_hash
from trajkit.core.ranges import int_list
from trajkit.eval import metrics, protocols, robot_futures
from trajkit.eval.evaluation import METRICS, close_group, evaluate_model, headline, summarise
from trajkit.eval.metrics import CLOSE_RANGES_M, PERSON_RADIUS_M, ROBOT_RADIUS_M
from trajkit.eval.report import REPORT_FILE, BenchReport
from trajkit.models import pretrained, registry
from trajkit.models.base import MODEL_FILE, TrajectoryModel, check_config, read_model_meta
from trajkit.models.training import train_config_for
from trajkit.table.windows import HORIZONS, WindowSpec, load_windows, spec_for_horizon

QUICK_TEST_WINDOWS = 128
"""Test windows evaluated per horizon under --quick (a seeded draw); all of them otherwise."""


@dataclass
class BenchConfig:
    """What `trajkit bench` runs."""

    data: str
    models: list[str]
    horizons: list[int] = field(default_factory=lambda: sorted(HORIZONS))
    quick: bool = False
    out: str = "out/bench"
    cache: str | None = None
    seed: int = 0
    k: int = 20
    device: str = "cpu"
    epochs: int | None = None
    max_train_windows: int | None = None
    max_val_windows: int | None = None
    obs: int | None = None  # observed steps; None: the paper's pairing of each horizon (HORIZONS)
    protocol: str = "folds"  # one of protocols.PROTOCOLS
    max_test_windows: int | None = None  # a seeded draw of at most this many test windows (per fold and horizon)
    workers: int | None = None  # training processes (TrainConfig.workers); None: each config's own (default 1)
    robot_future: str = "actual"  # the robot future the models predict with (robot_futures.ROBOT_FUTURES)
    robot_radius: float = ROBOT_RADIUS_M  # m: the robot collision distance (metrics.collisions)

    def window_spec(self, pred: int) -> WindowSpec:
        """The windows of horizon `pred`: `obs` observed steps when given, else the paper's pairing."""
        obs = self.obs if self.obs is not None else spec_for_horizon(pred).obs_len
        # leave-one-out holds out whole scenes, and the benchmark scores people present at all obs + pred steps
        spec = WindowSpec(obs, pred, within_fold=self.protocol != "leave-one-out",
                          full_presence=self.protocol == "leave-one-out")
        spec.check()
        return spec


def paper_departures(cfg: BenchConfig) -> list[str] | None:
    """For --protocol paper: the settings of this run that are not the paper's (recorded in the report and printed
    under Table 1; a robot future other than the actual one is one); None for the other protocols. A protocol that
    cannot be the paper's (k = 0: no sampled roll-outs of the generative models) is an error."""
    if cfg.protocol != "paper":
        return None
    if cfg.k < 1:
        raise TrajkitError("--protocol paper scores sampled roll-outs: --k must be at least 1 (the paper's k = 20)")
    out = [f"{flag} {v}" for flag, v in (("--epochs", cfg.epochs), ("--max-train-windows", cfg.max_train_windows),
                                          ("--max-val-windows", cfg.max_val_windows),
                                          ("--max-test-windows", cfg.max_test_windows), ("--obs", cfg.obs))
           if v is not None]
    if cfg.quick:
        out.append("--quick")
    if cfg.k != 20:
        out.append(f"--k {cfg.k}")
    if cfg.robot_future != "actual":
        out.append(f"--robot-future {cfg.robot_future}")
    return out


def parse_models(spec: str) -> list[str]:
    """'all' (every registered model: the paper's rows, then the labelled variants) or a comma-separated list of
    registered names and pretrained names (`rrnn_vel@citr_h12`: scored, never trained, at its own horizon)."""
    if spec.strip().lower() == "all":
        return registry.paper_then_variants()
    out = [s.strip() for s in spec.split(",") if s.strip()]
    for n in out:
        pretrained.model_class(n)
    if not out:
        raise TrajkitError("--models names no model")
    return out


def parse_horizons(spec: str, any_length: bool = False) -> list[int]:
    """Comma-separated prediction horizons, each one of the paper's (8, 12, 20), or any positive length when
    `any_length` (the observed length is given separately)."""
    hs = int_list(spec, "--horizons")
    for h in hs:
        if not any_length:
            spec_for_horizon(h)
        elif h < 1:
            raise TrajkitError(f"a prediction horizon must be at least 1 step, got {h}")
    return hs


TRAINING_MODULES = ("trajkit.models.training", "trajkit.table.windows", "trajkit.eval.protocols")
"""Modules whose code, beside the model's own, decides a cached model's weights: the training loop, the windows and
the protocols' splits (trajkit.core.provenance.code_hash follows their imports)."""


@functools.cache
def model_code_hash(module: str) -> str:
    """The hash of the code a model defined in `module` trains with (its module's import closure and
    TRAINING_MODULES', without comments and docstrings): the cache key's code part."""
    return code_hash((module, *TRAINING_MODULES))


def split_scenes(splits: Any) -> dict[str, list[str]]:
    """The scenes (dataset/scene) each split's windows come from: under the folds protocol every scene can hold
    training, validation and test windows, each in its own block of frames."""
    def names(ws: Any) -> list[str]:
        rows = ws.rows
        return sorted({f"{rows.scene_dataset[c]}/{rows.scene_names[c]}" for c in np.unique(ws.scene)})

    return {"train": names(splits.train), "val": names(splits.val), "test": names(splits.test)}


def cache_key(name: str, model_cfg: dict[str, Any], train_cfg: dict[str, Any], spec: dict[str, Any],
              data_hash: str, code: str = "") -> str:
    """Hash of everything that determines a trained model: its name, resolved config, training settings, window
    spec, the tables' content hash and the hash of the code it trains with (model_code_hash)."""
    blob = json.dumps({"name": name, "model": model_cfg, "train": train_cfg, "spec": spec, "data": data_hash,
                       "code": code}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _train_or_load(name: str, fold: protocols.Fold, cfg: BenchConfig, cache: Path,
                   shipped: dict[str, TrajectoryModel]) -> tuple[TrajectoryModel, dict[str, Any]]:
    """The trained model of `name` for this fold: from the cache when its key matches, else trained and cached; a
    pretrained name (`model@tag`) is loaded as shipped, once per bench (`shipped` keeps it for the next folds)."""
    splits = fold.splits
    if "@" in name:
        t0 = time.perf_counter()
        if name not in shipped:
            shipped[name] = pretrained.load(name)
            if hasattr(shipped[name], "to"):
                shipped[name].to(cfg.device)
        return shipped[name], {"model": name, "horizon": splits.test.spec.pred_len, "obs": splits.test.spec.obs_len,
                               "held_out": fold.name, "pretrained": True, "cached": True, "fit_s": 0.0,
                               "load_s": round(time.perf_counter() - t0, 3)}
    sections = registry.load_config(name)
    tcfg = train_config_for(name, sections, quick=cfg.quick, seed=cfg.seed, device=cfg.device, epochs=cfg.epochs,
                            max_train_windows=cfg.max_train_windows, max_val_windows=cfg.max_val_windows,
                            workers=cfg.workers)
    spec = asdict(splits.train.spec)
    cls = registry.get(name)
    # the config with every default filled in
    resolved = check_config(name, cls.default_config, sections["model"], types=cls.config_types)
    # the paper protocol trains on the folds protocol's windows with the same settings: the same models
    split_id = {**spec, "protocol": "folds" if cfg.protocol == "paper" else cfg.protocol, "held_out": fold.name}
    key = cache_key(name, resolved, tcfg.identity(), split_id, splits.train.data_hash,
                    model_code_hash(cls.__module__))
    held = f"-{fold.name.lower()}" if fold.name else ""
    target = cache / f"{name}-o{spec['obs_len']}p{spec['pred_len']}{held}-{key}"
    info: dict[str, Any] = {"model": name, "horizon": spec["pred_len"], "obs": spec["obs_len"],
                            "held_out": fold.name, "cache_dir": str(target)}
    if (target / MODEL_FILE).is_file():
        t0 = time.perf_counter()
        model = cls.load(target)
        if hasattr(model, "to"):
            model.to(cfg.device)
        info.update(cached=True, fit_s=0.0, load_s=round(time.perf_counter() - t0, 3))
        return model, info
    with atomic_dir(target) as tmp:
        ensure_writable_dir(tmp)
        model = cls(sections["model"])
        tcfg.out_dir = str(tmp)  # checkpoint and train_log.jsonl travel with the cached model
        t0 = time.perf_counter()
        history = model.fit(splits.train, splits.val, tcfg)
        info.update(cached=False, fit_s=round(time.perf_counter() - t0, 3), epochs=len(history),
                    train_windows=len(splits.train), val_windows=len(splits.val))
        wps = [h["windows_per_s"] for h in history if h.get("windows_per_s")]
        if wps:
            info["train_windows_per_s"] = round(sum(wps) / len(wps), 1)
        model.save(tmp)
    return model, info


def pretrained_horizons(cfg: BenchConfig) -> dict[str, tuple[int, int]]:
    """(observed, predicted) steps of each pretrained name in the bench's models; one whose horizon the bench does
    not score is an error."""
    own: dict[str, tuple[int, int]] = {}
    asked = {(cfg.window_spec(h).obs_len, h) for h in cfg.horizons}
    for name in (n for n in cfg.models if "@" in n):
        hz = read_model_meta(pretrained.resolve(name).folder)["horizon"]  # (its weights load once, to score)
        own[name] = (int(hz["obs_len"]), int(hz["pred_len"]))
        if own[name] not in asked:
            raise TrajkitError(f"{name} is trained for {own[name][0]}+{own[name][1]} steps; the bench scores "
                               f"{', '.join(f'{o}+{p}' for o, p in sorted(asked))} (--horizons, --obs)")
    return own


HEADLINE_WORDS = {"ade": "generative rows: mean of k roll-outs feeding back draws, the paper's protocol, with the "
                         "mean-feedback roll-out as 'fb'; deterministic rows: their one prediction",
                  "ade_mean_fb": "the roll-out feeding back the means: k = 0, no sampling; deterministic rows: their "
                                 "one prediction"}
"""How a table's caption names its ADE/FDE pair."""

SUMMARY_GROUPS = ("all", *(close_group(r) for r in CLOSE_RANGES_M))
"""The summary rows the bench keeps: all targets, and those close to the controlled agent."""


def run_bench(cfg: BenchConfig) -> dict[str, Any]:
    """Train/load and evaluate every model for every horizon and fold of the protocol; return results, timings and
    the tables (Table 1, close range, and the leave-one-out table with the published figures)."""
    if cfg.protocol not in protocols.PROTOCOLS:
        raise TrajkitError(f"unknown protocol {cfg.protocol!r}; known: {', '.join(protocols.PROTOCOLS)}")
    robot_futures.check_robot_future(cfg.robot_future)
    metrics.check_robot_radius(cfg.robot_radius)
    departures = paper_departures(cfg)
    out = check_writable(cfg.out)  # made when the first file is written: a bad input leaves no empty folder
    cache = Path(cfg.cache) if cfg.cache else out / "models"
    results: list[dict[str, Any]] = []
    timings: list[dict[str, Any]] = []
    data_hash, hz, folds_used = "", None, {}
    own = pretrained_horizons(cfg)
    shipped: dict[str, TrajectoryModel] = {}  # pretrained models, loaded once
    for h in cfg.horizons:
        spec = cfg.window_spec(h)
        ws = load_windows(cfg.data, spec)
        data_hash, hz = ws.data_hash, ws.hz
        for fold in protocols.make_folds(ws, cfg.protocol):
            if fold.name:  # leave-one-out: the scenes held out
                folds_used[fold.name] = fold.scenes
            else:  # each table's test fold: a block of every scene, so record which scenes each split draws on
                folds_used.update(split_scenes(fold.splits))
            caps = [c for c in (QUICK_TEST_WINDOWS if cfg.quick else None, cfg.max_test_windows) if c]
            test = fold.splits.test.limit(min(caps) if caps else None, seed=cfg.seed)
            if len(test) == 0:
                raise TrajkitError(f"{cfg.data}: no test windows for horizon {h}"
                                   + (f" in {fold.name}" if fold.name else ""))
            for name in cfg.models:
                if name in own and own[name] != (spec.obs_len, spec.pred_len):
                    continue  # a pretrained model is scored at its own horizon only
                model, info = _train_or_load(name, fold, cfg, cache, shipped)
                t0 = time.perf_counter()
                recs = evaluate_model(model, test, k=cfg.k, seed=cfg.seed, robot_future=cfg.robot_future,
                                      robot_radius=cfg.robot_radius)
                info["eval_s"] = round(time.perf_counter() - t0, 3)
                info["test_windows"] = len(test)
                timings.append(info)
                summ = summarise(recs)
                for _, r in summ[summ["group"].isin(SUMMARY_GROUPS)].iterrows():
                    results.append({"model": name, "display": model.display_name, "horizon": h, "obs": spec.obs_len,
                                    "dataset": fold.name or r["dataset"], "group": r["group"],
                                    "generative": bool(model.generative),
                                    **{k: r[k] for k in ("agents", *METRICS)}})
    overall = [r for r in results if r["group"] == "all"]
    table = table1(overall, cfg.models, cfg.horizons)
    fields = {"data": str(cfg.data), "data_hash": data_hash, "grid_hz": hz, "protocol": cfg.protocol,
              "paper_departures": departures,
              "folds": folds_used, "quick": cfg.quick, "epochs": cfg.epochs,
              "max_train_windows": cfg.max_train_windows, "max_val_windows": cfg.max_val_windows,
              "max_test_windows": cfg.max_test_windows, "k": cfg.k,
              "models": cfg.models, "obs": cfg.obs,
              "deterministic": [n for n in cfg.models if not pretrained.model_class(n).generative],
              "robot_future": cfg.robot_future, "robot_radius": cfg.robot_radius, "person_radius": PERSON_RADIUS_M,
              "horizons": cfg.horizons, "results": results, "timings": timings}
    report = BenchReport.build(fields)  # trajkit.eval.report: the one report type, schema_version first
    md = table_markdown(table) + "\n" + lead_note(cfg.models, cfg.k, cfg.robot_future) + "\n"
    if departures is not None:
        md += ("\nProtocol: the paper's (each zoo config's [train] as is; generative models scored on sampled "
               "roll-outs, deterministic ones on their one prediction)"
               + (f", except: {', '.join(departures)}" if departures else "") + ".\n")
    md += "\n" + collisions_markdown(overall, cfg.models, cfg.horizons, cfg.robot_radius)
    close = close_markdown(results, cfg.models, cfg.horizons, cfg.k)
    if close:
        md += "\n" + close
    if cfg.protocol == "leave-one-out":
        md += "\n" + loo_markdown(results, cfg.models, cfg.horizons, folds_used, hz, cfg.k)
    write_texts(out, {"table1.md": md, "table1.csv": table.to_csv(index=False),
                      REPORT_FILE: report.json_text()})
    return {**report.model_dump(exclude_unset=True), "markdown": md}


def lead_note(models: list[str], k: int, robot_future: str = "actual") -> str:
    """The line under Table 1 that says what its ADE / FDE are, row by row: a generative model's mean over k draws,
    a deterministic model's one prediction (named), and which robot future the models predicted with."""
    gen = [pretrained.display_name(n) for n in models if pretrained.model_class(n).generative]
    det = [pretrained.display_name(n) for n in models if not pretrained.model_class(n).generative]
    parts = []
    if gen:
        parts.append(f"generative rows ({', '.join(gen)}): "
                     + (f"the mean of k = {k} roll-outs feeding back draws (the paper's protocol); minADE / minFDE: "
                        "the best of them" if k else "not computed (k = 0: no sampling)"))
    if det:
        parts.append(f"deterministic rows ({', '.join(det)}): their one prediction, for any k and seed (minADE / "
                     "minFDE and (mean fb) equal it)")
    future = {"actual": "the robot's actual future", "cv": "the robot's constant-velocity future",
              "goal": "a straight line to the robot's actual end position"}[robot_future]
    return (f"ADE / FDE: {'; '.join(parts)}. (mean fb): the roll-out feeding back the means (the most likely one). "
            f"Predicted with {future} (--robot-future {robot_future}). Scored: targets present at the final step "
            "(docs/metrics.md).")


def collisions_markdown(results: list[dict[str, Any]], models: list[str], horizons: list[int],
                        robot_radius: float = ROBOT_RADIUS_M) -> str:
    """Per dataset and horizon, the collision rates of the mean-feedback roll-out (% of targets): Col-I / Col-II
    (Trajnet++, people 2 x PERSON_RADIUS_M apart) / with the robot's actual future (within `robot_radius`)."""
    df = pd.DataFrame(results)
    datasets = sorted(df["dataset"].unique()) if len(df) else []
    cols = ["Model"] + [f"{ds} {h}" for ds in datasets for h in horizons]
    rows = []
    for name in models:
        row = [pretrained.display_name(name)]
        for ds in datasets:
            for h in horizons:
                sel = df[(df["model"] == name) & (df["dataset"] == ds) & (df["horizon"] == h)]
                row.append(" / ".join("–" if not len(sel) or pd.isna(sel[c].iloc[0]) else
                                      f"{100 * float(sel[c].iloc[0]):.1f}" for c in ("col_i", "col_ii", "col_robot")))
        rows.append(row)
    return (f"Collisions (% of targets; the mean-feedback roll-out): Col-I / Col-II / robot. Col-I: within "
            f"{2 * PERSON_RADIUS_M:g} m of another agent's predicted path, Col-II: of another agent's true path "
            f"(Trajnet++, person radius {PERSON_RADIUS_M:g} m); robot: within {robot_radius:g} m of the robot's actual "
            "future ('–' without one)\n\n"
            + markdown.table(cols, rows, align=["---"] + ["---:"] * (len(cols) - 1), fmt=str))


def lead_cell(sel: pd.DataFrame, k: int, generative: bool) -> str:
    """The `headline(k)` ADE / FDE of a one-row selection, and for a generative model's draws (k > 0) the
    mean-feedback pair beside it ('(fb ADE / FDE)'): every table shows both roll-outs."""
    cell = pair_cell(sel, *headline(k))
    if generative and k > 0 and cell != "–":
        cell += f" (fb {pair_cell(sel, 'ade_mean_fb', 'fde_mean_fb')})"
    return cell


def table1(results: list[dict[str, Any]], models: list[str], horizons: list[int]) -> pd.DataFrame:
    """Table 1 layout: one row per model (display name first), per dataset and horizon the paper's ADE and FDE (m;
    a generative model's mean over k roll-outs feeding back draws, NaN when k = 0; a deterministic model's one
    prediction), their best-of-k, then the mean-feedback ADE and FDE (labelled)."""
    df = pd.DataFrame(results)
    datasets = sorted(df["dataset"].unique()) if len(df) else []
    rows = []
    for name in models:
        display = pretrained.display_name(name)
        row: dict[str, Any] = {"Model": display}
        for ds in datasets:
            for h in horizons:
                sel = df[(df["model"] == name) & (df["dataset"] == ds) & (df["horizon"] == h)]
                for m in ("ade", "fde", "min_ade", "min_fde", "ade_mean_fb", "fde_mean_fb"):
                    label = {"min_ade": "minADE", "min_fde": "minFDE"}.get(m) or (
                        m.upper() if "_" not in m else f"{m[:3].upper()} (mean fb)")
                    row[f"{ds} {h} {label}"] = float(sel[m].iloc[0]) if len(sel) else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def table_markdown(table: pd.DataFrame) -> str:
    """The Table 1 DataFrame as Markdown; metres with two decimals, '–' where there is no result."""
    cols = list(table.columns)
    rows = ([str(r["Model"])] + ["–" if pd.isna(r[c]) else f"{r[c]:.2f}" for c in cols[1:]]
            for _, r in table.iterrows())
    return markdown.table(cols, rows, align=["---"] + ["---:"] * (len(cols) - 1))


def close_markdown(results: list[dict[str, Any]], models: list[str], horizons: list[int], k: int = 20) -> str:
    """ADE / FDE (m; the `headline(k)` pair) overall and within each close range of the controlled agent, per dataset
    with one; '' if none."""
    cols_ade_fde = headline(k)
    df = pd.DataFrame(results)
    if not len(df) or not df["group"].isin(SUMMARY_GROUPS[1:]).any():
        return ""
    parts = []
    for ds in sorted(df.loc[df["group"] != "all", "dataset"].unique()):
        cols = ["Model"] + [f"{h} {g}" for h in horizons for g in SUMMARY_GROUPS]
        rows = []
        for name in models:
            row = [pretrained.display_name(name)]
            for h in horizons:
                for g in SUMMARY_GROUPS:
                    sel = df[(df["model"] == name) & (df["dataset"] == ds) & (df["horizon"] == h) & (df["group"] == g)]
                    row.append(lead_cell(sel, k, pretrained.model_class(name).generative))
            rows.append(row)
        first = df[(df["dataset"] == ds) & (df["horizon"] == horizons[0])]
        counts = ", ".join(f"{g}: {int(first.loc[first['group'] == g, 'agents'].max())}" for g in SUMMARY_GROUPS
                           if (first["group"] == g).any())
        parts.append(f"{ds}: ADE / FDE (m, {HEADLINE_WORDS[cols_ade_fde[0]]}) by distance to the controlled agent at "
                     f"the last observed step "
                     f"(targets at horizon {horizons[0]}: {counts})\n\n"
                     + markdown.table(cols, rows, align=["---"] + ["---:"] * (len(cols) - 1), fmt=str))
    return "\n".join(parts)


def loo_markdown(results: list[dict[str, Any]], models: list[str], horizons: list[int],
                 folds_used: dict[str, list[str]], hz: float | None, k: int) -> str:
    """The leave-one-out table (ADE / FDE and best-of-k per held-out group), with the published rows beneath where
    they apply (8 -> 12 steps at 2.5 Hz)."""
    df = pd.DataFrame([r for r in results if r["group"] == "all"])
    groups = [g for g in protocols.ETH_UCY_GROUPS if g in folds_used]
    parts = []
    for h in horizons:
        rows = []
        for name in models:
            row = [pretrained.display_name(name)]
            for g in groups:
                sel = df[(df["model"] == name) & (df["dataset"] == g) & (df["horizon"] == h)]
                sampled = len(sel) and k and pretrained.model_class(name).generative
                row.append(pair_cell(sel, *headline(k)) + (f" ({pair_cell(sel, 'min_ade', 'min_fde')}; fb "
                                                           f"{pair_cell(sel, 'ade_mean_fb', 'fde_mean_fb')})"
                                                           if sampled else ""))
            rows.append(row)
        obs = int(df[df["horizon"] == h]["obs"].iloc[0]) if len(df[df["horizon"] == h]) else 0
        if (obs, h) == (8, 12) and hz is not None and abs(hz - 2.5) < 1e-9:
            for pub, by_group in protocols.PUBLISHED_ETH_UCY.items():
                rows.append([f"{pub} (Social GAN, published)"]
                            + [" / ".join(f"{v:.2f}" for v in by_group[g]) if g in by_group else "–" for g in groups])
        scenes = "; ".join(f"{g} = {', '.join(folds_used[g])}" for g in groups)
        best = f" (generative rows: best-of-{k}; fb: the mean-feedback roll-out, in brackets)" if k else ""
        parts.append(f"Leave-one-out, {obs} -> {h} steps at {hz:g} Hz: ADE / FDE (m, {HEADLINE_WORDS[headline(k)[0]]})"
                     f"{best}, "
                     f"people present at every step; held out: {scenes}\n\n"
                     + markdown.table(["Model", *groups], rows, align=["---"] + ["---:"] * len(groups), fmt=str))
    return "\n".join(parts)


def pair_cell(sel: pd.DataFrame, a: str = "ade", b: str = "fde") -> str:
    """'ADE / FDE' of a one-row selection, '–' when empty or either value is missing."""
    if not len(sel) or pd.isna(sel[a].iloc[0]) or pd.isna(sel[b].iloc[0]):
        return "–"
    return f"{float(sel[a].iloc[0]):.2f} / {float(sel[b].iloc[0]):.2f}"


def timings_markdown(timings: list[dict[str, Any]]) -> str:
    """Per model and horizon: cached or trained, fit and evaluation seconds, training windows/s."""
    rows = ([t["model"] + (f" ({t['held_out']})" if t.get("held_out") else ""), t["horizon"],
             "yes" if t["cached"] else "no", f"{t.get('fit_s', 0):.2f}", f"{t['eval_s']:.2f}",
             t.get("train_windows_per_s", "–"), t["test_windows"]] for t in timings)
    return markdown.table(["model", "horizon", "cached", "fit s", "eval s", "train windows/s", "test windows"], rows,
                          align=["---", "---:", "---", "---:", "---:", "---:", "---:"], fmt=str)


