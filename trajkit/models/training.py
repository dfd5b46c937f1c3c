"""The generic training loop for torch zoo models: Adam, gradient-norm clipping, early stopping, checkpoints, resume.

Paper settings by default (Adam, learning rate 0.003, global gradient-norm clipping at 10). Seeded and deterministic
on CPU: batch order comes from numpy Generator(seed + epoch), weights from torch.manual_seed(seed). With `out_dir`,
a checkpoint is written atomically after every epoch (`checkpoint.pt`) and every epoch is a line of `train_log.jsonl`;
`resume=True` continues from the checkpoint, refusing one of another model, config or horizon. Every epoch also rolls
the model out on (at most `max_rollout_windows` of) the validation windows (trajkit.models.rollout_val: mean-feedback
ADE/FDE and NLL, what `trajkit evaluate` scores), and the checkpoint kept is the best by `select`: a roll-out metric
by default, since the teacher-forced loss does not see the spread collapse when the model feeds back its outputs
(docs/training.md). With `workers` > 1 the same loop runs data-parallel over that many local processes
(trajkit.models.distributed): the same curve up to float summation order, every core busy. With `ddp` it runs as one
rank of a torchrun launch (trajkit.models.ddp), rank 0 alone writing checkpoints and the log.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import torch

from trajkit.core.config import STRICT, parse
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_path, ensure_writable_dir, write_text_atomic
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.models import ddp, distributed, rollout_val
from trajkit.models.device import check_device, parse_device
from trajkit.models.rollout_val import DEFAULT_SELECT, Select

if TYPE_CHECKING:
    from trajkit.table.windows import WindowSet



class Trainable(Protocol):
    """What the loop needs of a model (trajkit.models.base.TorchTrajectoryModel provides it)."""

    name: str
    net: torch.nn.Module
    device: torch.device
    extra: dict[str, Any]

    def loss(self, batch: Any) -> torch.Tensor: ...

    def loss_terms(self, batch: Any) -> tuple[torch.Tensor, torch.Tensor]: ...

    def predict(self, batch: Any) -> Any: ...

    def sample(self, batch: Any, k: int, robot_future: Any = None, seed: int = 0) -> torch.Tensor: ...

    def identity(self) -> dict[str, Any]: ...

    def load_state(self, state: dict[str, torch.Tensor], source: str) -> None: ...


CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "train_log.jsonl"


@dataclass
class TrainConfig:
    """Training settings (the `[train]` table of a zoo config)."""

    __pydantic_config__ = STRICT

    epochs: int = 30
    batch_size: int = 64
    lr: float = 3e-3
    clip_norm: float = 10.0
    patience: int = 5  # epochs without a better `select` metric before stopping; 0: never stop early
    plateau: float = 0.0  # converged (and stopped) once the best `select` of the last third of the epochs is not
    #   better than the best before it by more than this fraction, after min_steps optimiser steps; 0: never
    min_steps: int = 0  # optimiser steps before `plateau` may stop a run (trajkit campaign: 1,000)
    seed: int = 0
    device: str = "cpu"
    max_train_windows: int | None = None
    max_val_windows: int | None = None
    select: Select = DEFAULT_SELECT  # the validation metric that keeps the checkpoint (lower is better): "val_loss"
    #   (teacher-forced), or the mean-feedback roll-out's "rollout_ade", "rollout_fde" (m), "rollout_nll" (nats)
    max_rollout_windows: int | None = 256  # validation windows (a seeded draw) rolled out every epoch; None: all;
    #   0: none (only with select = "val_loss")
    rollout_samples: int = 0  # sampled roll-outs per window also scored each epoch (logged, never selected by)
    max_edges: int = 20000  # a batch whose graphs hold more edges is split into passes (about 5 KB per edge-step)
    out_dir: str | None = None
    resume: bool = False
    workers: int = 1  # processes training data-parallel (trajkit.models.distributed), one thread each; 1 = one process
    ddp: bool = False  # this process is one rank of a torchrun launch (trajkit.models.ddp); workers must be 1
    lazy_buffer_rows: int | None = None  # windows read lazily, shuffled in scene buffers of this many rows; None: the
    #   in-memory permutation (trajkit.table.lazy): another batch order, so part of the identity when set

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "train config", section: str | None = None
                  ) -> TrainConfig:
        """A TrainConfig from a dict, typed (trajkit.core.config); a problem is an error naming `source`."""
        return parse(cls, d, source, section)

    def check(self) -> TrainConfig:
        """Refuse settings no run can train with (trajkit.core.ranges: the same one-line TrajkitError as the
        command line's options) and a device this machine lacks; returns self."""
        for name in ("epochs", "batch_size", "patience", "max_train_windows", "max_val_windows",
                     "max_rollout_windows", "rollout_samples", "workers", "seed"):
            check_range(name, getattr(self, name))
        check_range("buffer_rows", self.lazy_buffer_rows)
        if self.workers > 1 and parse_device(self.device).type != "cpu":
            raise TrajkitError(f"train config: workers = {self.workers} trains on the CPU's cores; on "
                               f"{self.device!r} use workers = 1")
        if self.ddp and self.workers > 1:
            raise TrajkitError(f"train config: ddp with workers = {self.workers}: under torchrun every process is "
                               "one rank (torchrun --nproc-per-node sets how many); use workers = 1")
        check_device(self.device)
        return self

    def identity(self) -> dict[str, Any]:
        """The settings that change the trained weights (not where they are written).

        `workers` and `ddp` are left out, like `device`: data-parallel training gives the weights of one process up
        to the order of float sums, so a model trained on 2 workers serves a cache lookup (or a resume) for 1 and
        back. The roll-out settings count only when the checkpoint is kept by a roll-out metric (the sampled
        roll-outs are only logged), so a `val_loss` run has the identity it had before roll-out validation."""
        d = asdict(self)
        for k in ("out_dir", "resume", "device", "workers", "ddp", "rollout_samples"):
            d.pop(k)
        if d["select"] == "val_loss":
            d.pop("select")
            d.pop("max_rollout_windows")
        if d["lazy_buffer_rows"] is None:  # in memory: the identity models had before lazy windows existed
            d.pop("lazy_buffer_rows")
        if not d["plateau"]:  # no convergence stop: the identity models had before it existed
            d.pop("plateau")
            d.pop("min_steps")
        return d

    def resume_identity(self) -> dict[str, Any]:
        """The settings a resumed run must share with its checkpoint (epochs, patience and the convergence stop
        may change)."""
        d = self.identity()
        for k in ("epochs", "patience", "plateau", "min_steps"):
            d.pop(k, None)
        return d


def converged(history: list[dict[str, Any]], cfg: TrainConfig) -> bool:
    """Whether a run has converged by `cfg.plateau` (trajkit campaign's rule): at least `cfg.min_steps` optimiser
    steps and 3 epochs, and the best `cfg.select` of the last third of the epochs no better than the best before it
    by more than `plateau` of its size. Never with plateau 0."""
    n = len(history)
    if cfg.plateau <= 0 or n < 3 or sum(int(h.get("steps", 0)) for h in history) < cfg.min_steps:
        return False
    scores = [rollout_val.value(h, cfg.select) for h in history]  # (inf where missing or not finite)
    recent = max(1, round(n / 3))
    before, last = min(scores[:-recent]), min(scores[-recent:])
    if not (math.isfinite(before) and math.isfinite(last)):  # a last third that diverged (NaN) has not converged
        return False
    return last > before - cfg.plateau * abs(before)


def load_tensors(path: str | Path) -> Any:
    """torch.load with weights_only=True: checkpoints and weights hold tensors and plain containers only, so a file
    that would run code when unpickled (one a user downloaded, say) is refused, with an error naming it."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as e:
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        why = next((ln for ln in lines if "Unsupported global" in ln or "GLOBAL" in ln), None)  # not torch's advice
        why = (why or (lines[0] if lines and "weights_only" not in lines[0] else type(e).__name__)).split(". Please")[0]
        raise TrajkitError(f"{path}: not a trajkit checkpoint of tensors and plain data ({why}); "
                           "it was refused without running any of it") from None


def _run_epoch(model: Trainable, windows: WindowSet, cfg: TrainConfig, epoch: int,
               opt: torch.optim.Optimizer | None) -> tuple[float, int]:
    """One pass over `windows`; trains when `opt` is given, else evaluates. Returns (mean loss, windows seen)."""
    training = opt is not None
    model.net.train(training)
    total, n = 0.0, 0
    batches = windows.batches(cfg.batch_size, shuffle=training, seed=cfg.seed + epoch)
    desc = f"epoch {epoch + 1}/{cfg.epochs} {'train' if training else 'val'}"
    bar = progress(batches, desc=desc, total=windows.n_batches(cfg.batch_size))
    with torch.set_grad_enabled(training):
        for batch in bar:
            batch = batch.to(model.device)
            if training:
                opt.zero_grad(set_to_none=True)
            # crowded windows (a hundred agents: ten thousand edges each) go in passes of at most cfg.max_edges
            # edges: each pass back-propagates the sum of its loss terms, and the summed gradient is divided by the
            # batch's number of terms, which is the gradient of the whole batch's mean loss
            loss_sum, loss_count, n_parts = distributed.loss_passes(model, batch, cfg, epoch, training,
                                                                    mean_if_one=True)
            loss_count = max(loss_count, 1.0)
            loss_value = loss_sum / loss_count
            if training and n_parts > 1:
                for p in model.net.parameters():
                    if p.grad is not None:
                        p.grad /= loss_count
            if training:
                torch.nn.utils.clip_grad_norm_(model.net.parameters(), cfg.clip_norm)
                opt.step()
            total += loss_value * batch.size
            n += batch.size
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{total / n:.4f}")
    return (total / n if n else float("nan")), n


@dataclass
class _Progress:
    """Where a training run stands between epochs (what a checkpoint holds besides the weights and optimiser)."""

    history: list[dict[str, Any]] = field(default_factory=list)
    best_val: float = float("inf")  # of the metric TrainConfig.select names
    best_state: dict[str, torch.Tensor] | None = None
    bad_epochs: int = 0
    start_epoch: int = 0


EpochFn = Callable[["Trainable", "WindowSet", TrainConfig, int, "torch.optim.Optimizer | None"], tuple[float, int]]
"""One pass over windows, training when given the optimiser: `_run_epoch`, or a rank's `distributed.run_epoch`."""


def train_model(model: Trainable, train: WindowSet, val: WindowSet, cfg: TrainConfig
                ) -> list[dict[str, Any]]:
    """Train `model.net` with `model.loss`; keep the weights of the epoch best by `cfg.select` on the validation
    windows `val` (an error when there are none). Returns the history."""
    cfg.check()
    if len(train) == 0:
        raise TrajkitError("no training windows")
    group = ddp.join(cfg.device) if cfg.ddp else None  # (train_named joined already: the same group)
    train = train.limit(cfg.max_train_windows, seed=cfg.seed)
    val = _checked_val(val, cfg)
    run, opt_state = _Progress(), None
    ident = {**model.identity(), "train": cfg.resume_identity(), "data_hash": train.data_hash}
    # rank 0 alone makes the folder and reads the checkpoint, and hands the checkpoint to the other ranks
    out, ck = ddp.from_rank0(group, functools.partial(_open_out, cfg, ident))
    if group is not None and group.rank != 0:
        out = None  # the other ranks never write under out_dir
    if ck is not None:
        run, opt_state = _resume(model, ck, str(Path(cfg.out_dir or ".") / CHECKPOINT_FILE))
    # the optimiser is made after a resume's load_state, which may build a new network (ResponseRNN's does): one
    # made before would step the parameters of the network that was replaced
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr)
    if opt_state is not None:
        opt.load_state_dict(opt_state)
    if group is not None:  # a torchrun rank: the same loop as a spawned rank, every rank with rank 0's weights
        ddp.same_weights(group, model.net)
        _epochs(model, opt, train, val, cfg, run, group, out, ident)
    elif cfg.workers == 1 or run.start_epoch >= cfg.epochs:  # (a finished run resumed: no processes to start)
        _epochs(model, opt, train, val, cfg, run, None, out, ident)
    else:
        # rank 0 is this process; the others get copies of everything (resumed state included) and run the same loop
        distributed.forget_caches(model.net)
        payload = (model, opt.state_dict(), train, val, cfg, run, torch.get_rng_state())
        with distributed.launch(cfg.workers, _worker_setup, _worker, payload) as group:
            _epochs(model, opt, train, val, cfg, run, group, out, ident)
    if run.best_state is not None:
        model.net.load_state_dict(run.best_state)
        model.net.to(model.device)
    model.net.eval()
    return run.history


def _checked_val(val: WindowSet, cfg: TrainConfig) -> WindowSet:
    """The validation windows training reads (at most cfg.max_val_windows, seeded); an error when there are none,
    or none that a roll-out metric can score, or roll-out settings that cannot select."""
    if cfg.select not in rollout_val.SELECT_CHOICES:  # a TrainConfig built in Python skips the typed check
        raise TrajkitError(f"train config: select must be one of {', '.join(rollout_val.SELECT_CHOICES)}, "
                           f"got {cfg.select!r}")
    if cfg.max_rollout_windows == 0 and cfg.select != "val_loss":
        raise TrajkitError(f"train config: select = {cfg.select!r} needs roll-out validation windows; "
                           "max_rollout_windows = 0 leaves none (use select = \"val_loss\" or a cap > 0)")
    if len(val) == 0:
        raise TrajkitError("no validation windows: the validation split is empty, so there is nothing to keep the "
                           "best epoch by (nor to stop early on); use a table with more frames per scene or a "
                           "shorter horizon")
    val = val.limit(cfg.max_val_windows, seed=cfg.seed + 1)
    if len(val) == 0:
        raise TrajkitError(f"no validation windows: max_val_windows = {cfg.max_val_windows} leaves none")
    if cfg.select != "val_loss" and rollout_val.scored_agents(_rollout_windows(val, cfg), cfg.batch_size) == 0:
        raise TrajkitError(f"no validation windows with a target present at the final step, so select = "
                           f"{cfg.select!r} has nothing to score; use select = \"val_loss\"")
    return val


def _rollout_windows(val: WindowSet, cfg: TrainConfig) -> WindowSet:
    """The validation windows rolled out every epoch: a seeded draw of at most cfg.max_rollout_windows."""
    return val.limit(cfg.max_rollout_windows, seed=cfg.seed + 2)


def _open_out(cfg: TrainConfig, ident: dict[str, Any]) -> tuple[Path | None, dict[str, Any] | None]:
    """The output folder (created), and with `resume` its checkpoint when there is one, refused when it is of
    another model, config, horizon or data, or kept its best epoch by another metric."""
    out = ensure_writable_dir(cfg.out_dir) if cfg.out_dir else None
    if out is None or not cfg.resume or not (out / CHECKPOINT_FILE).is_file():
        return out, None
    ck = load_tensors(out / CHECKPOINT_FILE)
    kept_by = ck.get("select", "val_loss")  # (checkpoints from before roll-out validation: the teacher-forced loss)
    if kept_by != cfg.select:
        raise TrajkitError(f"{out / CHECKPOINT_FILE}: checkpoint kept its best epoch by {kept_by!r}, this run by "
                           f"{cfg.select!r} (train config select); resume with select = {kept_by!r}, or use "
                           "another --out or drop --resume")
    now = json.loads(json.dumps(ident))
    if ck.get("identity") != now:
        diff = differences(ck.get("identity") or {}, now)
        raise TrajkitError(f"{out / CHECKPOINT_FILE}: checkpoint is of another model, config, horizon or data: "
                           f"{'; '.join(diff[:5])}{' ...' if len(diff) > 5 else ''} (checkpoint vs this run); use "
                           "another --out or drop --resume")
    return out, ck


def differences(old: Any, new: Any, where: str = "") -> list[str]:
    """What differs between two JSON-like values, one `key.path: OLD vs NEW` per leaf (how a refused resume says
    which setting changed instead of dumping both)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new), key=str)
                for d in differences(old.get(k, "(none)"), new.get(k, "(none)"), f"{where}.{k}" if where else str(k))]
    if old == new:
        return []
    return [f"{where or 'value'}: {old!r} vs {new!r}"]


def _resume(model: Trainable, ck: dict[str, Any], source: str) -> tuple[_Progress, dict[str, Any]]:
    """Put checkpoint `ck`'s weights, extra state and torch RNG state in place; its progress and optimiser state."""
    model.load_state(ck["net"], source)
    model.net.to(model.device)
    model.extra = ck.get("extra", model.extra)
    torch.set_rng_state(ck["torch_rng"])
    return _Progress(ck["history"], ck["best_val"], ck["best_state"], ck["bad_epochs"], ck["epoch"] + 1), ck["opt"]


def _worker_setup(payload: tuple[Any, ...]) -> tuple[Any, ...]:
    """A spawned rank's copies, made ready: its optimiser with rank 0's state, rank 0's torch RNG state, and one
    forward and backward pass on a training window, whose gradients are dropped (it loads what a first call loads,
    such as the fused kernels, before the epochs are timed; the weights and the optimiser are untouched)."""
    model, opt_state, train, val, cfg, run, rng = payload
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr)
    opt.load_state_dict(opt_state)
    model.net.train(True)
    loss_sum, _ = model.loss_terms(train.batch([0]).to(model.device))
    if loss_sum.requires_grad:
        loss_sum.backward()
    model.net.zero_grad(set_to_none=True)
    torch.set_rng_state(rng)
    return model, opt, train, val, cfg, run


def _worker(group: distributed.Group, state: tuple[Any, ...]) -> None:
    """A spawned rank of a data-parallel run: the loop on its copies, writing nothing (rank 0 keeps the results)."""
    model, opt, train, val, cfg, run = state
    _epochs(model, opt, train, val, cfg, run, group, None, None)


def _epochs(model: Trainable, opt: torch.optim.Optimizer, train: WindowSet, val: WindowSet, cfg: TrainConfig,
            run: _Progress, group: distributed.Group | None, out: Path | None, ident: dict[str, Any] | None) -> None:
    """The epochs from `run.start_epoch`: train, validate (teacher-forced loss and roll-out), keep the state best
    by cfg.select, stop early; with `out`, a checkpoint and the log after every epoch. In one process, or as a rank
    of `group`. Updates `run`."""
    run_epoch: EpochFn = _run_epoch if group is None else functools.partial(distributed.run_epoch, group)
    roll = _rollout_windows(val, cfg) if cfg.max_rollout_windows != 0 else None
    if converged(run.history, cfg):  # a converged run resumed (by this run's rule: a resume may change it)
        return
    for epoch in range(run.start_epoch, cfg.epochs):
        if cfg.patience and run.bad_epochs >= cfg.patience:  # patience 0: no early stopping (the paper)
            break
        t0 = time.perf_counter()
        train_loss, n_train = run_epoch(model, train, cfg, epoch, opt)
        dt = time.perf_counter() - t0
        val_loss, n_val = run_epoch(model, val, cfg, epoch, None)
        val_s = time.perf_counter() - t0 - dt
        entry: dict[str, Any] = {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss}
        if roll is not None:
            entry.update(_rollout(model, roll, cfg, group), rollout_windows=len(roll))
        score = rollout_val.value(entry, cfg.select)
        improved = score < run.best_val
        if improved:
            run.best_val, run.bad_epochs = score, 0
            run.best_state = copy.deepcopy({k: v.detach().cpu() for k, v in model.net.state_dict().items()})
        else:
            run.bad_epochs += 1
        # windows_per_s: every worker's windows (n_train counts whole batches) over the training pass's wall time
        entry.update({"select": cfg.select, "best": improved, "train_windows": n_train, "val_windows": n_val,
                      "train_s": round(dt, 4), "val_s": round(val_s, 4),
                      "windows_per_s": round(n_train / dt, 1) if dt > 0 else None,
                      "steps": math.ceil(n_train / cfg.batch_size)})
        run.history.append(entry)
        entry["converged"] = converged(run.history, cfg)
        if out is not None:
            with atomic_path(out / CHECKPOINT_FILE) as tmp:
                torch.save({"identity": ident, "epoch": epoch, "net": model.net.state_dict(),
                            "opt": opt.state_dict(), "history": run.history, "select": cfg.select,
                            "best_val": run.best_val, "bad_epochs": run.bad_epochs, "best_state": run.best_state,
                            "extra": model.extra, "torch_rng": torch.get_rng_state()}, tmp)
            write_text_atomic(out / LOG_FILE, "".join(json.dumps(h) + "\n" for h in run.history))
        if entry["converged"]:
            break


def _rollout(model: Trainable, windows: WindowSet, cfg: TrainConfig, group: distributed.Group | None
             ) -> dict[str, Any]:
    """The roll-out validation of this epoch's weights (trajkit.models.rollout_val): in one process, or on rank 0
    of `group` and broadcast, so every rank keeps the same epoch and stops at the same one."""
    def compute() -> dict[str, Any]:
        return rollout_val.rollout_validation(model, windows, cfg.batch_size, cfg.rollout_samples, cfg.seed)

    if group is None:
        return compute()
    n = len(rollout_val.FIELDS) + 1
    return rollout_val.from_vector(distributed.rank0_floats(group, lambda: rollout_val.as_vector(compute()), n))


def read_log(out_dir: str | Path) -> list[dict[str, Any]]:
    """The epochs recorded in `out_dir/train_log.jsonl`."""
    path = Path(out_dir) / LOG_FILE
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def train_config_for(name: str, sections: dict[str, dict[str, Any]], quick: bool = False,
                     **overrides: Any) -> TrainConfig:
    """The TrainConfig of model `name` from its zoo config sections: [train], then [quick] when `quick`, then
    `overrides` (those that are not None)."""
    d = dict(sections.get("train", {}))
    if quick:
        d.update(QUICK_TRAIN)
        d.update(sections.get("quick", {}))
    d.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig.from_dict(d, source=f"zoo config of {name!r}").check()


QUICK_TRAIN: dict[str, Any] = {"epochs": 2, "max_train_windows": 1024, "max_val_windows": 256, "patience": 2}
"""The bench --quick preset (small, still real training); a model's zoo config [quick] section overrides it."""
