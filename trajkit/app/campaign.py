"""`trajkit campaign run|status CAMPAIGN.toml`: a resumable list of training runs, each trained until converged and
then scored on its test split (issue 24).

A campaign file holds a `[campaign]` table (CampaignConfig) and `[[grid]]` tables (Grid): each grid is the product
of its models, datasets (name = table folder), horizons (predicted steps, observed as the paper pairs them), folds
and seeds. Runs go in order of tier, then of the grids, datasets, horizons, seeds and models, so tier 1 is finished
before tier 2 starts and a model and its ablation finish side by side.

Converged (TrainConfig.plateau, min_steps): the roll-out validation metric that keeps the checkpoint (`[train]
select`, never the teacher-forced loss alone) improved by at most `plateau` (1 %) over the last third of the epochs,
after at least `min_steps` (1,000) optimiser steps; otherwise a run stops at `max_epochs` (the paper's 100).

State lives on disk under `out` (relative paths are read from the working directory): RUN/model is the `trajkit
train` folder, whose checkpoint after every epoch is what a stopped campaign resumes from; RUN/eval the `trajkit
evaluate` output; RUN/run.json, written last, marks the run done and records its optimiser steps, windows seen,
wall time, whether it converged and the commit. With `results` set, a finished run (less its checkpoint) moves
there whole (`publish`): a folder kept in git, so that finished weights outlive a machine that is not kept, while
checkpoints in progress stay in `out`, out of git. One runner at a time: `out/campaign.lock` names its process and
run, so `status` can tell the run in progress from a stopped one.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from trajkit.core import markdown
from trajkit.core.config import STRICT, parse
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_dir, ensure_writable_dir, read_json_object, read_toml, write_text_atomic
from trajkit.core.provenance import source_commit
from trajkit.models import registry
from trajkit.models.training import CHECKPOINT_FILE, TrainConfig, read_log
from trajkit.table.windows import HORIZONS, spec_for_horizon

LOCK_FILE = "campaign.lock"
RUN_FILE = "run.json"
MODEL_DIR = "model"  # RUN/model, the run's trained folder (Campaign.model_dir)
FAILED_FILE = "failed.json"  # a run that could not train or score: its error (retried by the next campaign run)


@dataclass
class CampaignConfig:
    """The `[campaign]` table: where state lives and the convergence rule every run shares."""

    __pydantic_config__ = STRICT

    name: str
    out: str
    max_epochs: int = 100  # the paper's 100 epochs: the most a run trains
    min_steps: int = 1000  # optimiser steps before a run may count as converged
    plateau: float = 0.01  # converged: the selection metric improved by at most this fraction over the last third
    k: int = 20  # sampled roll-outs of a generative model's paper-protocol ADE/FDE at test
    max_test_windows: int | None = None  # test windows scored (a seeded draw); None: all
    results: str = ""  # where finished runs move (a folder in git); "": they stay in `out`


@dataclass
class Grid:
    """A `[[grid]]` table: the product of its models, datasets, horizons, folds and seeds, in one tier. `train`
    holds [train] keys on top of each model's zoo config (a window cap needs `cap_reason`)."""

    __pydantic_config__ = STRICT

    models: list[str]
    datasets: dict[str, str]  # dataset name -> table folder
    horizons: list[int] = field(default_factory=lambda: [12])
    seeds: list[int] = field(default_factory=lambda: [0])
    folds: list[int] = field(default_factory=lambda: [0])
    tier: int = 1
    train: dict[str, Any] = field(default_factory=dict)
    cap_reason: str = ""


@dataclass(frozen=True)
class Run:
    """One training run of a campaign."""

    tier: int
    model: str
    dataset: str
    data: str
    horizon: int
    fold: int
    seed: int
    train: tuple[tuple[str, Any], ...] = ()

    @property
    def id(self) -> str:
        """The run's folder name: model@dataset_hH_fF_sS."""
        return f"{self.model}@{self.dataset}_h{self.horizon}_f{self.fold}_s{self.seed}"


@dataclass
class Campaign:
    """A parsed campaign file."""

    path: Path
    config: CampaignConfig
    runs: list[Run]

    @property
    def out(self) -> Path:
        return Path(self.config.out)

    @property
    def where(self) -> str:
        """Where its runs live, in words: 'state in OUT[, finished runs in RESULTS]' (status and report heads)."""
        return f"state in {self.out}" + (f", finished runs in {self.results}" if self.results else "")

    @property
    def results(self) -> Path | None:
        """The folder finished runs move to (CampaignConfig.results), or None: they stay in `out`."""
        return Path(self.config.results) if self.config.results else None

    def run_dir(self, run: Run) -> Path:
        """RUN: under `results` once the run finished and moved there, else under `out` (training or stopped)."""
        if self.results is not None and (self.results / run.id / RUN_FILE).is_file():
            return self.results / run.id
        return self.out / run.id

    def model_dir(self, run: Run) -> Path:
        """RUN/model: the run's `trajkit train` folder (its checkpoint while training, its weights once done)."""
        return self.run_dir(run) / MODEL_DIR


_RESERVED_TRAIN = {"epochs", "patience", "plateau", "min_steps", "seed", "out_dir", "resume", "device"}


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file; every problem is one error naming the file and the table."""
    path = Path(path)
    raw = read_toml(path, "campaign file")
    unknown = set(raw) - {"campaign", "grid"}
    if unknown:
        raise TrajkitError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}; expected [campaign] and [[grid]]")
    cfg = parse(CampaignConfig, raw.get("campaign"), str(path), "campaign")
    if cfg.max_epochs < 1 or cfg.min_steps < 0 or not 0 < cfg.plateau < 1 or cfg.k < 0:
        raise TrajkitError(f"{path}: [campaign] needs max_epochs >= 1, min_steps >= 0, 0 < plateau < 1, k >= 0")
    if cfg.results:
        res, out = Path(cfg.results).resolve(), Path(cfg.out).resolve()
        if res == out or out in res.parents or res in out.parents:
            raise TrajkitError(f"{path}: [campaign] results = {cfg.results!r} and out = {cfg.out!r} overlap: give "
                               "finished runs a folder of their own, or leave results out")
    grids = raw.get("grid") or []
    if not grids:
        raise TrajkitError(f"{path}: no [[grid]] table: a campaign needs at least one run")
    runs: list[Run] = []
    for i, g in enumerate(grids):
        runs += _grid_runs(parse(Grid, g, str(path), f"grid {i + 1}"), f"{path}: [[grid]] {i + 1}")
    if not runs:
        raise TrajkitError(f"{path}: the grids hold no run (a grid with empty models, datasets, horizons, seeds or "
                           "folds is the empty product)")
    runs.sort(key=lambda r: r.tier)  # (stable: each tier keeps its listed order)
    first: dict[str, Run] = {}
    for r in runs:  # a run listed again (tier 2 repeats tier 1's seed 0) is the same run, trained once
        if r.id in first and (_result_keys(first[r.id]), first[r.id].data) != (_result_keys(r), r.data):
            raise TrajkitError(f"{path}: run {r.id} is listed twice with different tables or train settings")
        first.setdefault(r.id, r)
    return Campaign(path, cfg, list(first.values()))


RESOURCE_TRAIN = frozenset({"workers"})
"""[train] keys that say how a run uses the machine, not what it computes (workers: the same curve as one process,
trajkit.models.distributed): a run listed twice may differ in them (the first listing's apply)."""


def _result_keys(run: Run) -> tuple[tuple[str, Any], ...]:
    """A run's train overrides that can change its result (all but RESOURCE_TRAIN)."""
    return tuple(kv for kv in run.train if kv[0] not in RESOURCE_TRAIN)


def _grid_runs(g: Grid, where: str) -> list[Run]:
    """The runs of one grid, checked."""
    for name in g.models:
        registry.get(name)  # an unknown model: one line listing the known ones
    bad = [h for h in g.horizons if h not in HORIZONS]
    if bad:
        raise TrajkitError(f"{where}: horizon(s) {bad} are not the paper's ({', '.join(map(str, HORIZONS))})")
    if any(f != 0 for f in g.folds):
        raise TrajkitError(f"{where}: folds {g.folds}: only fold 0 (each table's own test fold) is supported")
    clash = _RESERVED_TRAIN & set(g.train)
    if clash:
        raise TrajkitError(f"{where}: train key(s) {', '.join(sorted(clash))} are set by the campaign itself"
                           + (" (the device: `campaign run --device`)" if "device" in clash else ""))
    TrainConfig.from_dict(dict(g.train), source=where, section="train")  # typed check of the overrides
    if g.train.get("select") == "val_loss":
        raise TrajkitError(f"{where}: train.select = \"val_loss\": a campaign keeps and stops by a roll-out metric, "
                           "never the teacher-forced loss alone")
    if "max_train_windows" in g.train and not g.cap_reason.strip():
        raise TrajkitError(f"{where}: train.max_train_windows caps the training windows; say why in cap_reason")
    if not g.datasets:
        raise TrajkitError(f"{where}: datasets is empty")
    extra = tuple(sorted(g.train.items()))
    return [Run(g.tier, m, ds, data, h, f, s, extra)
            for (ds, data), h, s, f, m in itertools.product(g.datasets.items(), g.horizons, g.seeds, g.folds,
                                                             g.models)]


# --- state -------------------------------------------------------------------------------------------------------


def runner_lock(out: Path) -> dict[str, Any] | None:
    """The lock of a live runner in `out` (its pid, run and start), or None: what run_state needs to tell the run
    in progress from a stopped one."""
    try:
        lock = json.loads((out / LOCK_FILE).read_text())
        if lock.get("host", socket.gethostname()) != socket.gethostname():
            return None  # another machine's (a state folder carried here): no runner of this machine
        os.kill(int(lock["pid"]), 0)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return lock


def _take_lock(out: Path) -> None:
    """Hold `out/campaign.lock` for this process: created exclusively (two runners started at once cannot both
    get it); a lock left by a process that is gone is taken over; a live runner's is an error."""
    path = out / LOCK_FILE
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            live = runner_lock(out)
            if live is not None:
                raise TrajkitError(f"{path}: campaign already running (process {live['pid']}, run "
                                   f"{live.get('run')}); stop it first or wait") from None
            path.unlink(missing_ok=True)  # a stopped runner's: take it over
            continue
        with os.fdopen(fd, "w") as f:
            f.write(_lock_text(None))
        return
    raise TrajkitError(f"{path}: could not take the campaign lock (another runner took it at the same moment)")


def _lock_text(run_id: str | None) -> str:
    """The lock's content: this process, the run it trains (None before the first) and since when."""
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "run": run_id,
                       "since": datetime.now(UTC).isoformat()})


def run_state(camp: Campaign, run: Run, lock: dict[str, Any] | None) -> str:
    """done, running, failed (its error in RUN/failed.json), stopped (a checkpoint to resume from) or left."""
    d = camp.run_dir(run)
    if (d / RUN_FILE).is_file():
        return "done"
    if lock is not None and lock.get("run") == run.id:
        return "running"
    if (d / FAILED_FILE).is_file():
        return "failed"
    return "stopped" if (camp.model_dir(run) / CHECKPOINT_FILE).is_file() else "left"


def run_record(camp: Campaign, run: Run) -> dict[str, Any] | None:
    """The run's RUN/run.json record (written by train_and_score), or None before it is done."""
    for _ in range(2):  # a runner may move the run to `results` between the look and the read: look again
        path = camp.run_dir(run) / RUN_FILE
        if not path.is_file():
            return None
        try:
            return read_json_object(path, "the run's record")
        except TrajkitError:
            if path.is_file():
                raise
    return None


def _log(camp: Campaign, run: Run) -> list[dict[str, Any]]:
    try:
        return read_log(camp.model_dir(run))
    except (OSError, ValueError):
        return []


def _totals(history: list[dict[str, Any]]) -> tuple[int, int]:
    """Optimiser steps and training windows of a log, summed over its epochs."""
    return (sum(int(h.get("steps", 0)) for h in history), sum(int(h.get("train_windows", 0)) for h in history))


def _wall(history: list[dict[str, Any]]) -> float:
    """Seconds of training in a log (training, validation and roll-out passes of every epoch, across resumes)."""
    return float(sum(h.get("train_s", 0) + h.get("val_s", 0) + h.get("rollout_s", 0) for h in history))


def _estimate(camp: Campaign, run: Run, hist: list[dict[str, Any]], done: list[dict[str, Any]]) -> float | None:
    """Seconds left for `run`: the mean wall time of finished runs of its model on its dataset (at its horizon if
    any), less what it has trained; else its own epochs' pace projected to min_steps (half as much again, for the
    plateau to show); None when nothing is known. Another dataset's pace is no guide: a DUT window costs about 45
    CITR windows (docs/training.md)."""
    for same in (("model", "dataset", "horizon"), ("model", "dataset")):
        walls = [r["wall_s"] for r in done if all(r[k] == getattr(run, k) for k in same)]
        if walls:
            return max(0.0, sum(walls) / len(walls) - _wall(hist))
    steps = _totals(hist)[0]
    if not steps:
        return None
    epochs = min(camp.config.max_epochs, max(3, math.ceil(1.5 * camp.config.min_steps / (steps / len(hist)))))
    return max(0.0, (epochs - len(hist)) * _wall(hist) / len(hist))


def status(path: str | Path) -> str:
    """`trajkit campaign status`: every run's state, steps, windows, wall time and convergence, then done / running /
    left and the estimated time left."""
    camp = load_campaign(path)
    lock = runner_lock(camp.out)
    rows, left_s, unknown = [], 0.0, 0
    states = [run_state(camp, r, lock) for r in camp.runs]
    records = [run_record(camp, r) for r in camp.runs]  # each run's files read once
    logs = [_log(camp, r) for r in camp.runs]
    done = [rec for rec in records if rec is not None]
    for run, state, rec, hist in zip(camp.runs, states, records, logs, strict=True):
        if state != "done":
            est = _estimate(camp, run, hist, done)
            left_s += est or 0.0
            unknown += est is None
        steps, windows = _totals(hist)
        rows.append({"run": run.id, "tier": run.tier, "state": state, "epochs": len(hist), "steps": steps,
                     "windows": windows,
                     "wall_h": round((rec["wall_s"] if rec else _wall(hist)) / 3600, 2),
                     "converged": rec.get("converged") if rec else "",
                     "test_fde": (rec.get("test", {}).get("fde_mean_fb") if rec else "")})
    counts = {s: states.count(s) for s in ("done", "running", "failed", "stopped", "left")}
    left = len(camp.runs) - counts["done"]
    eta = ("unknown (no run has trained yet)" if left and unknown == left else
           f"{left_s / 3600:.1f} h" + (f" (+{unknown} run(s) not yet estimable)" if unknown else ""))
    head = (f"campaign {camp.config.name} ({camp.path}; {camp.where}): {counts['done']} done, "
            f"{counts['running']} running, {counts['stopped'] + counts['left'] + counts['failed']} left "
            f"({counts['stopped']} resumable, {counts['failed']} failed: RUN/{FAILED_FILE}); estimated time left "
            f"{eta}\n\n")
    return head + markdown.table(list(rows[0]), [list(r.values()) for r in rows])


# --- running -----------------------------------------------------------------------------------------------------


def run_campaign(path: str | Path, max_runs: int | None = None, only: str | None = None, device: str = "cpu",
                 workers: int | None = None) -> str:
    """`trajkit campaign run`: train and score every run not yet done, in order (at most `max_runs`; with `only`,
    the runs whose id contains it), resuming a stopped one from its checkpoint. `device` and `workers` say how this
    runner uses its machine (RESOURCE_TRAIN: not what a run learns); on a GPU a run trains in one process. Returns
    a summary."""
    resources = resources_for(device, workers)
    camp = load_campaign(path)
    out = ensure_writable_dir(camp.out)
    if camp.results is not None:
        ensure_writable_dir(camp.results)  # now, not after hours of training
    _take_lock(out)
    try:
        if camp.results is not None:  # a move that a killed runner left half-staged: never a finished run
            for stale in camp.results.glob(".*@*"):  # core.io.atomic_dir's holder: .RUN.xxxx
                shutil.rmtree(stale, ignore_errors=True)
        for r in camp.runs:  # a run finished but not yet moved (a runner ended between the two): move it now
            publish(camp, r)
        todo = [r for r in camp.runs if run_state(camp, r, None) != "done" and (only is None or only in r.id)]
        if max_runs is not None:
            todo = todo[:max_runs]
        lines = []
        for run in todo:
            if run_state(camp, run, None) == "done":  # finished meanwhile (e.g. unpacked from a GPU machine's slice)
                continue
            if not Path(run.data).exists():  # a table not built yet: the other runs go on
                lines.append(f"{run.id}: skipped: no table at {run.data} (how to build it: {camp.path})")
                continue
            write_text_atomic(out / LOCK_FILE, _lock_text(run.id))
            try:
                rec = train_and_score(camp, run, resources)
            except TrajkitError as e:  # this run cannot train or score (e.g. no windows at its horizon): say so
                write_text_atomic(out / run.id / FAILED_FILE, json.dumps({"id": run.id, "error": str(e)}) + "\n")
                lines.append(f"{run.id}: failed: {e}")
                continue
            (out / run.id / FAILED_FILE).unlink(missing_ok=True)
            fde = rec["test"].get("fde_mean_fb")
            lines.append(f"{run.id}: {rec['stopped']}; {rec['epochs']} epochs, {rec['steps']} steps, "
                         f"{rec['wall_s'] / 60:.1f} min; test FDE (mean feedback) "
                         f"{'-' if fde is None else f'{fde:.3f}'} m")
    finally:
        (out / LOCK_FILE).unlink(missing_ok=True)
    return "\n".join(lines or ["nothing left to run"]) + "\n"


def resources_for(device: str = "cpu", workers: int | None = None) -> dict[str, Any]:
    """The runner's overrides of how a run uses the machine: the device, and the workers in place of the grids'
    (one process on a GPU: data-parallel workers are CPU processes)."""
    from trajkit.models.device import check_device

    if check_device(device).type != "cpu":
        if workers not in (None, 1):
            raise TrajkitError(f"--workers {workers} with --device {device}: a GPU run trains in one process")
        workers = 1
    return {"device": device} | ({} if workers is None else {"workers": workers})


def train_and_score(camp: Campaign, run: Run, resources: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train `run` (resuming its checkpoint) under the campaign's convergence rule, score it on the test split, and
    write RUN/run.json last; `resources` (resources_for) say how it uses the machine. Returns the record."""
    from trajkit.app import evaluate_named, train_named

    res = dict(resources or resources_for())
    device = res.pop("device")
    train = {**dict(run.train), **res}  # the runner's workers over the grid's
    c, d = camp.config, camp.out / run.id  # a run trains and is scored in `out`, then moves (publish)
    spec = spec_for_horizon(run.horizon)
    model_dir = d / MODEL_DIR
    commit = source_commit()  # the code this runner trains with (a resumed run: its last runner's)
    t0 = time.perf_counter()
    if not (model_dir / "model.json").is_file() or (model_dir / CHECKPOINT_FILE).is_file():
        train_named(run.model, run.data, spec.obs_len, spec.pred_len, model_dir, seed=run.seed, device=device,
                    resume=(model_dir / CHECKPOINT_FILE).is_file(), epochs=c.max_epochs, patience=0,
                    plateau=c.plateau, min_steps=c.min_steps, **train)
        (model_dir / CHECKPOINT_FILE).unlink(missing_ok=True)  # finished: the weights are in the model folder
    fit_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    evaluate_named(model_dir, run.data, split="test", k=c.k, max_windows=c.max_test_windows, seed=0, device=device,
                   out=d / "eval")
    eval_s = time.perf_counter() - t1
    hist = _log(camp, run)
    steps, windows = _totals(hist)
    ev = read_json_object(d / "eval" / "evaluation.json", "the run's test evaluation")
    overall = next((r for r in ev["rows"] if r.get("group", "all") == "all"), ev["rows"][0] if ev["rows"] else {})
    learned = bool(hist)
    conv = bool(hist[-1].get("converged")) if learned else None
    kept = [h for h in hist if h.get("best")]
    best = kept[-1] if kept else {}  # the epoch whose weights were kept
    rec = {"id": run.id, "tier": run.tier, "model": run.model, "dataset": run.dataset, "data": run.data,
           "horizon": run.horizon, "obs": spec.obs_len, "fold": run.fold, "seed": run.seed,
           "train_overrides": dict(run.train), "resources": {"device": device, "workers": train.get("workers", 1)},
           "epochs": len(hist),
           "steps": steps, "windows_seen": windows,
           "wall_s": round(_wall(hist) if learned else fit_s, 1), "eval_s": round(eval_s, 1),
           "converged": conv,
           "stopped": ("converged" if conv else "max_epochs") if learned else "fitted (no optimiser)",
           "select": best.get("select"), "best_epoch": best.get("epoch"),
           "best_select_value": best.get(best.get("select") or "val_loss") if best else None,
           "rule": {"max_epochs": c.max_epochs, "min_steps": c.min_steps, "plateau": c.plateau},
           "test": overall, "commit": commit, "finished": datetime.now(UTC).isoformat(timespec="seconds")}
    write_text_atomic(d / RUN_FILE, json.dumps(rec, indent=2) + "\n")
    publish(camp, run)
    return rec


def publish(camp: Campaign, run: Run) -> None:
    """Move a finished run (RUN/run.json written) from `out` to `results` whole (its folder appears complete or not
    at all; a checkpoint is not carried), then remove it from `out`. Nothing to do without `results`."""
    src = camp.out / run.id
    if camp.results is None or not (src / RUN_FILE).is_file():
        return
    if not (camp.results / run.id / RUN_FILE).is_file():  # a finished copy there already wins: never replaced
        with atomic_dir(camp.results / run.id) as stage:
            shutil.copytree(src, stage, ignore=shutil.ignore_patterns(CHECKPOINT_FILE, FAILED_FILE))
    (src / RUN_FILE).unlink()  # first: a source half removed is never taken for a finished run
    shutil.rmtree(src)


def finished_run(camp: Campaign, model: str, dataset: str, horizon: int, seed: int, fold: int = 0
                 ) -> tuple[Run | None, Path | None]:
    """The campaign's run of `model` on `dataset` at `horizon` predicted steps and `seed` (None: it lists none) and
    its model folder once the run finished (RUN/run.json written; None before): what scripts that score the
    campaign's models load, so that none re-derives run ids or the done rule."""
    run = next((r for r in camp.runs if (r.model, r.dataset, r.horizon, r.seed, r.fold)
                == (model, dataset, horizon, seed, fold)), None)
    if run is None or run_state(camp, run, None) != "done":
        return run, None
    return run, camp.model_dir(run)


def finished_seeds(camp: Campaign, model: str, dataset: str, horizon: int, seeds: Sequence[int]
                   ) -> tuple[dict[int, Path], str | None, list[str]]:
    """Per seed, the model folder of `model`'s finished run on `dataset` at `horizon` steps (`finished_run`); the
    runs' table; and one `skipped:` line per run not finished or not listed (one line when the campaign lists no
    run of the model there at all): what the scripts scoring a campaign's models print and use."""
    found = {s: finished_run(camp, model, dataset, horizon, s) for s in seeds}
    if all(run is None for run, _ in found.values()):
        return {}, None, [f"skipped: {model} on {dataset} at {horizon} steps: no run in campaign {camp.path}"]
    dirs, table, lines = {}, None, []
    for s, (run, model_dir) in found.items():
        if run is None:
            lines.append(f"skipped: {model} on {dataset} at {horizon} steps, seed {s}: not in campaign {camp.path}")
        elif model_dir is None:
            lines.append(f"skipped: {run.id} not finished")
        else:
            dirs[s] = model_dir
            table = table or run.data
    return dirs, table, lines

