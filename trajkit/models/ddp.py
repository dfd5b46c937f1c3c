"""Training under torchrun (`trajkit train --ddp`): the other way of forming trajkit.models.distributed's Group.

`trajkit train --workers N` spawns N ranks of this machine from rank 0 and pickles them the model and windows.
Under torchrun every rank is a process torchrun started, on this machine or another (`--nnodes`): each reads the
environment torchrun sets (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT), joins the group with
`init_method="env://"` (gloo on the CPU, nccl with `--device cuda`, one GPU per rank: cuda:LOCAL_RANK), loads the
table itself and runs the same loop (`distributed.run_epoch`, one all-reduce per batch, each rank a contiguous share
of every batch): the curve of one process with the same global batch, up to float summation order.

What is not the same loop, it is here: a step that can fail on one rank (loading the table, reading the
checkpoint, writing the model) is followed by a collective through which every rank learns of the failure
(`everywhere`, `from_rank0`), so all ranks stop with the failing rank's error instead of waiting for it; every
collective has a timeout (TRAJKIT_DDP_TIMEOUT_S) for a rank that neither fails nor answers. Rank 0 alone writes
under --out; it reads the checkpoint and hands it to the others, so a resume needs no shared file system.
"""

from __future__ import annotations

import contextlib
import os
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import timedelta
from typing import TypeVar

import torch
import torch.distributed as dist

from trajkit.core.errors import TrajkitError
from trajkit.models.device import check_device, parse_device
from trajkit.models.distributed import Group, PeerFailed

T = TypeVar("T")

ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
"""What torchrun sets for every process it starts, and what `--ddp` needs."""

LAUNCH = "torchrun --nproc-per-node N -m trajkit train ... --ddp"
"""How to start a --ddp run, shown when the environment is missing."""

TIMEOUT_ENV = "TRAJKIT_DDP_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 600.0
"""How long a collective waits for the slowest rank: it must cover the largest gap between ranks (one loading its
table later than the others, rank 0 writing a checkpoint), not the whole run."""


@dataclass(frozen=True)
class Launch:
    """This process's place in a torchrun launch, as read from its environment."""

    rank: int
    world_size: int
    local_rank: int
    master_addr: str
    master_port: int


def environment() -> Launch:
    """The torchrun environment of this process; a missing or malformed variable is one TrajkitError naming it."""
    for name in ENV_VARS:
        if not os.environ.get(name):
            raise TrajkitError(f"--ddp needs the environment torchrun sets: {name} is not set; launch with "
                               f"`{LAUNCH}`")
    values: dict[str, int] = {}
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_PORT"):
        try:
            values[name] = int(os.environ[name])
        except ValueError:
            raise TrajkitError(f"--ddp: {name}={os.environ[name]!r} is not an integer") from None
    if not 0 <= values["RANK"] < values["WORLD_SIZE"]:
        raise TrajkitError(f"--ddp: RANK={values['RANK']} is not in 0..WORLD_SIZE-1 (WORLD_SIZE="
                           f"{values['WORLD_SIZE']})")
    return Launch(values["RANK"], values["WORLD_SIZE"], values["LOCAL_RANK"], os.environ["MASTER_ADDR"],
                  values["MASTER_PORT"])


def timeout() -> timedelta:
    """The collectives' timeout: TRAJKIT_DDP_TIMEOUT_S seconds, else DEFAULT_TIMEOUT_S."""
    raw = os.environ.get(TIMEOUT_ENV, "")
    try:
        seconds = float(raw) if raw else DEFAULT_TIMEOUT_S
    except ValueError:
        raise TrajkitError(f"{TIMEOUT_ENV}={raw!r} is not a number of seconds") from None
    if seconds <= 0:
        raise TrajkitError(f"{TIMEOUT_ENV} must be > 0 seconds, got {raw}")
    return timedelta(seconds=seconds)


def rank_device(device: str, local_rank: int) -> torch.device:
    """This rank's device: the CPU, or with `device` "cuda" the GPU cuda:LOCAL_RANK (one GPU per rank)."""
    dev = parse_device(device)
    if dev.index is not None and dev.type == "cuda":
        raise TrajkitError(f"--ddp trains on cpu or cuda (each rank on cuda:LOCAL_RANK), not {device!r}")
    dev = check_device(dev)
    if dev.type == "cpu":
        return dev
    if local_rank >= torch.cuda.device_count():
        raise TrajkitError(f"--ddp: LOCAL_RANK {local_rank} but this machine has {torch.cuda.device_count()} "
                           "GPU(s): one GPU per rank, so --nproc-per-node at most that")
    return torch.device("cuda", local_rank)


_GROUP: Group | None = None


def current() -> Group | None:
    """The group this process joined with `join`, if any."""
    return _GROUP


def join(device: str) -> Group:
    """Join the torchrun group (once per process; later calls return it): gloo on the CPU, nccl on cuda:LOCAL_RANK."""
    global _GROUP
    if _GROUP is not None:
        return _GROUP
    env = environment()
    dev = rank_device(device, env.local_rank)
    if dist.is_initialized():
        raise TrajkitError("--ddp: this process already belongs to a torch.distributed group")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    dist.init_process_group("nccl" if dev.type == "cuda" else "gloo", init_method="env://", rank=env.rank,
                            world_size=env.world_size, timeout=timeout())
    _GROUP = Group(env.rank, env.world_size, dev)
    return _GROUP


def leave() -> None:
    """Leave the group `join` made (nothing when none)."""
    global _GROUP
    if _GROUP is not None:
        _GROUP = None
        with contextlib.suppress(Exception):
            dist.destroy_process_group()


@contextlib.contextmanager
def session(enabled: bool, device: str) -> Iterator[Group | None]:
    """With `enabled`, this process joined to the torchrun group for the block, else None. A collective that fails
    (a rank died or timed out) is one TrajkitError naming this rank; so is another rank's failure in the loop."""
    if not enabled:
        yield None
        return
    environment()  # before anything: a missing torchrun environment is its own one-line error
    group = join(device)
    try:
        yield group
    except RuntimeError as e:
        if not _from_collective(e):
            raise
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise TrajkitError(f"rank {group.rank}: lost another rank of the group ({first})") from None
    except PeerFailed as e:
        raise TrajkitError(f"rank {group.rank}: {e} (its error is in that rank's output)") from None
    finally:
        leave()


def _from_collective(e: RuntimeError) -> bool:
    """Whether `e` is torch.distributed's (a peer's closed connection or a timeout: gloo raises a plain
    RuntimeError from the collective's wait), not the loop's own."""
    frames = traceback.extract_tb(e.__traceback__)
    return isinstance(e, dist.DistError) or bool(frames) and f"torch{os.sep}distributed{os.sep}" in frames[-1].filename


def _outcome(fn: Callable[[], T]) -> tuple[T | None, tuple[bool, str] | None]:
    """Run `fn`: (its result, None), or (None, (whether a TrajkitError, the message or traceback))."""
    try:
        return fn(), None
    except TrajkitError as e:
        return None, (True, str(e))
    except Exception:
        return None, (False, traceback.format_exc())


def _raise(rank: int, error: tuple[bool, str]) -> None:
    """Raise rank `rank`'s reported error here: a TrajkitError as one, anything else as a RuntimeError."""
    user_error, message = error
    if user_error:
        raise TrajkitError(f"rank {rank}: {message}")
    raise RuntimeError(f"rank {rank} failed:\n{message}")


def everywhere(group: Group | None, fn: Callable[[], T]) -> T:
    """`fn()` on every rank of `group`; when it failed on any, every rank raises the lowest failing rank's error
    (so no rank goes on to wait for one that stopped). Without a group, just `fn()`."""
    if group is None:
        return fn()
    result, error = _outcome(fn)
    errors: list[tuple[bool, str] | None] = [None] * group.size
    dist.all_gather_object(errors, error)
    for rank, err in enumerate(errors):
        if err is not None:
            _raise(rank, err)
    return result  # type: ignore[return-value]


def from_rank0(group: Group | None, fn: Callable[[], T]) -> T:
    """`fn()` on rank 0, its result (pickled) handed to every rank, or its error raised on every rank. Without a
    group, just `fn()`."""
    if group is None:
        return fn()
    box: list[object] = [_outcome(fn) if group.rank == 0 else None]
    dist.broadcast_object_list(box, src=0)
    result, error = box[0]  # type: ignore[misc]
    if error is not None:
        _raise(0, error)
    return result  # type: ignore[no-any-return]


def on_rank0(group: Group | None, fn: Callable[[], T]) -> T | None:
    """`fn()` on rank 0 alone (a write under --out), every rank raising its error; None on the other ranks."""
    return everywhere(group, lambda: fn() if group is None or group.rank == 0 else None)


def same_everywhere(group: Group | None, what: str, value: object) -> None:
    """Check that every rank has the same `value` (e.g. its windows' data hash): a TrajkitError naming `what`."""
    if group is None:
        return
    values: list[object] = [None] * group.size
    dist.all_gather_object(values, value)
    odd = [r for r, v in enumerate(values) if v != values[0]]
    if odd:
        raise TrajkitError(f"--ddp: rank {odd[0]} has another {what} than rank 0 ({values[odd[0]]!r} vs "
                           f"{values[0]!r}): every rank must read the same table")


def same_weights(group: Group | None, net: torch.nn.Module) -> None:
    """Give every rank rank 0's parameters and buffers (the seeded initialisation could differ across machines)."""
    if group is None:
        return
    with torch.no_grad():
        for tensor in net.state_dict().values():
            dist.broadcast(tensor, src=0)
