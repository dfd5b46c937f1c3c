"""Data-parallel training over local processes (TrainConfig.workers > 1): torch.distributed with the gloo backend,
one torch thread per process.

Why processes and not threads: a RRNN-Vel training step is hundreds of small matmuls and pointwise ops, too small
for intra-op threads to split well (bench/train_throughput.py measures both); two processes each running half of
every batch keep two cores busy.

The design keeps the training curve of one process, up to float summation order. Every rank holds the same model
and optimiser state (rank 0 pickles them to the others), walks the same batch order (the loop's seeded batches),
and takes a contiguous share of each batch's windows (`shares`: balanced by the windows' graph sizes). A rank
back-propagates the sum of its loss terms; one all-reduce per batch adds the gradient sums, which parameters got a
gradient, the loss sums and term counts (`Group.reduce`); every rank then divides by the global count, clips and
steps: the single-process gradient of the batch's mean loss, as `training._run_epoch` computes it for a batch
split into passes. Validation losses are the global sum over count too, and the roll-out validation is rank 0's,
broadcast (`rank0_floats`), so history, best epoch and early stopping are the same on every rank. A failure on
any rank (a diverged loss, an exception) is part of the same all-reduce, so all ranks stop at the same batch and the
caller sees the failing rank's error.

Rank 0 is the calling process (its model ends up with the trained weights; it alone writes checkpoints and logs);
ranks 1.. are processes started with the `spawn` method (`launch`). The other way of forming the same Group is
torchrun's (`trajkit train --ddp`, trajkit.models.ddp): every rank a process torchrun started, on one or more
machines, each loading the table itself; the loop and its all-reduce are these.
"""

from __future__ import annotations

import contextlib
import pickle
import queue as queue_mod
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING, Any

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from trajkit.core.errors import TrajkitError
from trajkit.core.progress import progress
from trajkit.table.batch import Batch, slice_batch, window_chunks

if TYPE_CHECKING:
    from trajkit.table.windows import WindowSet

HOST = "127.0.0.1"
"""MASTER_ADDR: the ranks are processes of this machine."""

TIMEOUT = timedelta(minutes=30)
"""How long a collective waits for the slowest rank (torch's gloo default); a rank that dies closes its sockets, and
the others fail at once instead."""

START_TIMEOUT_S = 600.0
"""How long rank 0 waits for a spawned rank to import torch and unpickle the model and windows."""


class PeerFailed(Exception):
    """Raised on a rank whose own share went well when another rank's failed at the same batch."""


@dataclass
class Reduced:
    """What one batch's all-reduce gives every rank: the global loss sum, term count and number of failed ranks."""

    loss_sum: float
    count: float
    failed: int


class Group:
    """This process's rank in the training group, and the one collective the loop needs."""

    def __init__(self, rank: int, size: int, device: torch.device | None = None):
        self.rank, self.size = rank, size
        self.device = device or torch.device("cpu")  # where the all-reduce buffer lives (nccl: this rank's GPU)

    def reduce(self, params: list[torch.nn.Parameter], loss_sum: float, count: float, failed: bool) -> Reduced:
        """All-reduce (sum) the gradients of `params`, which of them have one, and the loss sum, count and failure
        flag, in one float64 buffer and one collective; the summed gradients are put back in `.grad` (None where no
        rank had one, as one process would leave it, so Adam skips that parameter as it would)."""
        parts = [p.grad.detach().reshape(-1).double() if p.grad is not None
                 else torch.zeros(p.numel(), dtype=torch.float64, device=self.device) for p in params]
        flags = [float(p.grad is not None) for p in params]
        buf = torch.cat([*parts, torch.tensor([*flags, loss_sum, count, float(failed)], dtype=torch.float64,
                                              device=self.device)])
        dist.all_reduce(buf)
        offset = 0
        n_grads = sum(p.numel() for p in params)
        tail = buf[n_grads:].tolist()  # the flags and sums in one copy (on a GPU: one sync, not one per parameter)
        for i, p in enumerate(params):
            if tail[i] > 0:
                p.grad = buf[offset:offset + p.numel()].view_as(p).to(p.dtype)
            else:
                p.grad = None
            offset += p.numel()
        tail = tail[len(params):]
        return Reduced(loss_sum=tail[0], count=tail[1], failed=int(round(tail[2])))


def shares(batch: Batch, parts: int) -> list[slice]:
    """`parts` contiguous window ranges of `batch` (some empty when it has fewer windows), balanced by each window's
    graph size: with n agents ever present (the controlled one included) a window has about n * (n + 1) edges and
    nodes, which is what a training step's work grows with."""
    n = batch.mask.any(dim=-1).sum(dim=1) + batch.robot_mask.any(dim=1).long()
    cum = (n * (n + 1)).double().cumsum(0).tolist()
    total = cum[-1] if cum else 0.0
    cuts = [0]
    for k in range(1, parts):
        target = total * k / parts
        i = next((j for j, c in enumerate(cum) if c >= target), len(cum))  # window i crosses the target
        before = cum[i - 1] if i > 0 else 0.0
        cut = i + 1 if i < len(cum) and cum[i] - target < target - before else i  # the nearer of its two ends
        cuts.append(max(cut, cuts[-1]))
    cuts.append(batch.size)
    return [slice(cuts[k], cuts[k + 1]) for k in range(parts)]


def loss_passes(model: Any, batch: Any, cfg: Any, epoch: int, training: bool,
                mean_if_one: bool) -> tuple[float, float, int]:
    """The loss terms of `batch` in passes of at most cfg.max_edges edges, each back-propagated when `training`:
    (loss sum, term count, passes). A lone pass back-propagates the mean when `mean_if_one` (one process: the loss
    itself), else every pass its sum (the caller divides the summed gradient). A non-finite loss is an error. Shared
    by the one-process loop (trajkit.models.training) and each rank here."""
    parts = window_chunks(batch, cfg.max_edges)
    loss_sum, count = 0.0, 0.0
    for sl in parts:
        part_sum, part_n = model.loss_terms(batch if len(parts) == 1 else slice_batch(batch, sl))
        if not torch.isfinite(part_sum):
            raise TrajkitError(f"training of {model.name!r} diverged: loss {part_sum.item()} at epoch {epoch + 1}")
        if training:
            (part_sum / part_n.clamp(min=1) if mean_if_one and len(parts) == 1 else part_sum).backward()
        loss_sum += float(part_sum.detach())
        count += float(part_n)
    return loss_sum, count, len(parts)


def run_epoch(group: Group, model: Any, windows: WindowSet, cfg: Any, epoch: int,
              opt: torch.optim.Optimizer | None) -> tuple[float, int]:
    """`training._run_epoch` for one rank of `group`: the same batches, this rank's share of each, the sums
    all-reduced. Returns (mean loss, windows seen), the same numbers on every rank."""
    training = opt is not None
    model.net.train(training)
    params = [p for p in model.net.parameters() if p.requires_grad] if training else []
    total, n = 0.0, 0
    batches = windows.batches(cfg.batch_size, shuffle=training, seed=cfg.seed + epoch)
    if group.rank == 0:
        desc = f"epoch {epoch + 1}/{cfg.epochs} {'train' if training else 'val'} ({group.size} workers)"
        batches = progress(batches, desc=desc, total=windows.n_batches(cfg.batch_size))
    with torch.set_grad_enabled(training):
        for batch in batches:
            if training:
                opt.zero_grad(set_to_none=True)
            loss_sum, count, error = 0.0, 0.0, None
            try:
                mine = shares(batch, group.size)[group.rank]
                if mine.stop > mine.start:
                    sub = slice_batch(batch, mine).to(model.device)
                    # the rank's windows go in passes of at most cfg.max_edges edges, as in one process; every
                    # pass back-propagates its sum (the all-reduced gradient is divided by the global count)
                    loss_sum, count, _ = loss_passes(model, sub, cfg, epoch, training, mean_if_one=False)
            except Exception as e:  # every rank must still reach the all-reduce, then all stop together
                error = e
            red = group.reduce(params, loss_sum, count, error is not None)
            if red.failed:
                if error is not None:
                    raise error
                raise PeerFailed(f"another training worker failed at epoch {epoch + 1}")
            loss_count = max(red.count, 1.0)
            if training:
                for p in params:
                    if p.grad is not None:
                        p.grad /= loss_count
                torch.nn.utils.clip_grad_norm_(model.net.parameters(), cfg.clip_norm)
                opt.step()
            total += red.loss_sum / loss_count * batch.size
            n += batch.size
            if hasattr(batches, "set_postfix"):
                batches.set_postfix(loss=f"{total / n:.4f}")
    return (total / n if n else float("nan")), n


def rank0_floats(group: Group, fn: Callable[[], list[float]], n: int) -> list[float]:
    """`fn()` (n floats) computed on rank 0 alone and broadcast to every rank, in one collective; a failure there
    is raised on rank 0 and is a PeerFailed on the others, so all stop together. For the roll-out validation, which
    one rank computes on the weights every rank shares: the same figures, and so the same best epoch and early
    stop, everywhere, and those of one process."""
    values, error = [0.0] * n, None
    if group.rank == 0:
        try:
            values = [float(v) for v in fn()]
            if len(values) != n:
                raise ValueError(f"rank0_floats: expected {n} values, got {len(values)}")
        except Exception as e:  # the other ranks wait in the broadcast: it must still happen
            values, error = [0.0] * n, e
    buf = torch.tensor([*values, float(error is not None)], dtype=torch.float64, device=group.device)
    dist.broadcast(buf, src=0)
    if error is not None:
        raise error
    out = buf.tolist()
    if out[-1]:
        raise PeerFailed("training worker 0 failed in the roll-out validation")
    return out[:-1]


def forget_caches(net: torch.nn.Module) -> None:
    """Drop what `net`'s modules cached from their weights (kernels.grouped.inference_cached keys it by tensor
    version and address, which mean nothing in another process), before the model is pickled to other ranks; it is
    recomputed on next use."""
    for m in net.modules():
        m.__dict__.pop("_inference_cache", None)


def _child(rank: int, size: int, port: int, setup: Callable[[Any], Any], target: Callable[[Group, Any], None],
           blob: bytes, reports: Any) -> None:
    """A spawned rank: one torch thread, unpickle the payload, `setup` it, say it is ready, join the group, run
    `target(group, setup's result)`. An error is reported to rank 0 (its message, whether it is a TrajkitError, the
    traceback) before exiting 1."""
    torch.set_num_threads(1)
    joined = False
    try:
        state = setup(pickle.loads(blob))
        reports.put(("ready", rank, None, None))
        store = dist.TCPStore(HOST, port, size, is_master=False, timeout=TIMEOUT)
        dist.init_process_group("gloo", store=store, rank=rank, world_size=size, timeout=TIMEOUT)
        joined = True
        target(Group(rank, size), state)
    except PeerFailed:
        raise SystemExit(1) from None  # quietly: rank 0 raises the error of the rank that failed
    except BaseException as e:
        user_error = isinstance(e, TrajkitError)
        reports.put(("error", rank, user_error, str(e) if user_error else traceback.format_exc()))
        raise SystemExit(1) from None
    finally:
        if joined:
            with contextlib.suppress(Exception):
                dist.destroy_process_group()


def _raise_reported(reports: Any, procs: list[Any], fallback: BaseException) -> None:
    """Raise the first error a spawned rank reported (a TrajkitError as one, anything else as a RuntimeError with
    its traceback); else name a rank that died without a word (killed, out of memory); else raise `fallback`."""
    while True:
        try:
            kind, rank, user_error, message = reports.get_nowait()
        except queue_mod.Empty:
            break
        if kind == "error":
            if user_error:
                raise TrajkitError(message) from None
            raise RuntimeError(f"training worker {rank} failed:\n{message}") from fallback
    dead = [p for p in procs if p.exitcode not in (None, 0, 1)]
    if dead:
        raise RuntimeError(f"training worker {dead[0].name} died (exit code {dead[0].exitcode})") from fallback
    raise fallback


@contextlib.contextmanager
def launch(workers: int, setup: Callable[[Any], Any], target: Callable[[Group, Any], None], payload: Any
           ) -> Iterator[Group]:
    """Start a training group of `workers` ranks: yields rank 0's Group in the calling process while ranks
    1..workers-1, spawned, run `target(group, setup(payload))` (module-level functions, `payload` picklable).
    `setup` runs before rank 0 is released into its loop (e.g. a warm-up: the first call of a C++ kernel loads it),
    so the loop's epoch times are those of warm processes.

    The payload is pickled with the plain pickler, so every rank gets its own copy of the tensors (torch's
    multiprocessing pickler would share their memory). The calling process runs one torch thread meanwhile (its
    thread count is restored after). On leaving, the group is torn down and the spawned ranks are waited for;
    an error on any rank is raised here (a spawned rank's TrajkitError as a TrajkitError)."""
    if workers < 2:
        raise TrajkitError(f"a training group needs at least 2 workers, got {workers}")
    if dist.is_initialized():
        raise TrajkitError("workers > 1: this process already belongs to a torch.distributed group")
    blob = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    ctx = mp.get_context("spawn")
    reports = ctx.Queue()
    threads = torch.get_num_threads()
    store = dist.TCPStore(HOST, 0, workers, is_master=True, wait_for_workers=False, timeout=TIMEOUT)
    procs = [ctx.Process(target=_child, args=(rank, workers, store.port, setup, target, blob, reports), daemon=True,
                         name=f"trajkit-train-{rank}") for rank in range(1, workers)]
    torch.set_num_threads(1)
    joined = False
    try:
        for p in procs:
            p.start()
        _wait_ready(procs, reports)
        dist.init_process_group("gloo", store=store, rank=0, world_size=workers, timeout=TIMEOUT)
        joined = True
        try:
            yield Group(0, workers)
        except (PeerFailed, RuntimeError) as e:  # another rank failed, or died (gloo: connection closed)
            _join(procs)
            _raise_reported(reports, procs, e)
        _join(procs)
        for p in procs:
            if p.exitcode != 0:
                _raise_reported(reports, procs, RuntimeError(f"training worker {p.name} exited with code "
                                                             f"{p.exitcode}"))
    finally:
        if joined:  # a rank still waiting on rank 0 (which failed) now fails too: its peer closed the connection
            with contextlib.suppress(Exception):
                dist.destroy_process_group()
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():  # one that did not notice: end it
                p.terminate()
                p.join(timeout=5)
        reports.close()
        torch.set_num_threads(threads)


def _wait_ready(procs: list[Any], reports: Any) -> None:
    """Wait until every spawned rank has its payload; raise the error of one that failed or died first."""
    ready: set[int] = set()
    waited = 0.0
    while len(ready) < len(procs):
        try:
            kind, rank, user_error, message = reports.get(timeout=0.5)
        except queue_mod.Empty:
            waited += 0.5
            dead = [p for p in procs if p.exitcode is not None]
            if dead:
                raise RuntimeError(f"training worker {dead[0].name} exited with code {dead[0].exitcode} before "
                                   "it started") from None
            if waited > START_TIMEOUT_S:
                raise RuntimeError(f"training workers did not start within {START_TIMEOUT_S:.0f} s") from None
            continue
        if kind == "error":
            if user_error:
                raise TrajkitError(message)
            raise RuntimeError(f"training worker {rank} failed to start:\n{message}")
        ready.add(rank)


def _join(procs: list[Any], timeout_s: float = 60.0) -> None:
    """Wait for the spawned ranks to exit (each given `timeout_s`)."""
    for p in procs:
        p.join(timeout=timeout_s)
