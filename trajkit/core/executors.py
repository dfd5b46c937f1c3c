"""The executors of trajkit's units of work (a dataset's source for `trajkit run`, a bag for `trajkit fuse-lidar`):
`local` in this process, `process` a local pool of processes (concurrent.futures, forkserver where the platform
has it, else spawn; each worker ends when the process that started the pool is gone), `ray` Ray tasks
(trajkit.core.ray_executor). A task is a function `fn(*args) -> (status, value)` with status "ok", "error" (a
TrajkitError's text) or "crash" (anything else, as text: not every exception survives pickling); the runners yield
`(index, status, value)` as each task finishes, and the callers gather them back in their own order."""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.core.ray_executor import import_ray, run_on_ray

EXECUTORS = ("local", "process", "ray")
Task = tuple[int, tuple]
"""One task: the index of its source in the local order, and the arguments of the task function."""
PRELOAD = ("trajkit.datasets.", "trajkit.robot.")
"""The modules a pool's forkserver imports once (those of them already imported by the caller)."""


def check_executor(executor: str, workers: int | None, ray_address: str | None = None,
                   resume: bool = False) -> int:
    """Refuse an executor (or an option of one) that cannot run here; return the number of workers (1 for
    `local`; for `ray`, the CPUs of a local Ray trajkit would start)."""
    if executor not in EXECUTORS:
        raise TrajkitError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise TrajkitError(f"--workers must be at least 1, got {workers}")
    if ray_address is not None and executor != "ray":
        raise TrajkitError("--ray-address is for --executor ray")
    if executor == "ray":
        import_ray()
    if executor == "local":
        if workers not in (None, 1):
            raise TrajkitError("--workers is for --executor process or ray (local reads in this process)")
        if resume:
            raise TrajkitError("--resume is for --executor process or ray (local reads every source in one call "
                               "and keeps no partial outputs)")
        return 1
    return workers or os.cpu_count() or 1


def _context() -> multiprocessing.context.BaseContext:
    """forkserver where the platform has it (no copy of a parent's threads and locks; the server imports the
    readers and the bag pipeline already imported here once, so a worker starts without importing pandas and
    pyarrow again), else spawn."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(sorted(m for m in sys.modules if m.startswith(PRELOAD)))
    return ctx


def _alive(pid: int) -> bool:
    """Whether process `pid` still runs (a zombie, killed but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def _watch_parent(pid: int) -> None:
    """Pool initializer: end this worker when the process that started the pool is gone (killed: a pool's
    workers would otherwise wait for work forever)."""
    def watch() -> None:
        while _alive(pid):
            time.sleep(0.25)
        os._exit(1)

    threading.Thread(target=watch, name="trajkit-parent-watch", daemon=True).start()


@contextmanager
def in_folder(folder: str, paths: list[str], what: str) -> Iterator[None]:
    """Run the block in `folder` (the caller's working folder, absolute) when one of `paths` is relative and this
    process is elsewhere: a Ray worker on a cluster runs in a folder of its own, and a pool's forkserver keeps the
    folder it started in. The task then sees the paths exactly as given (metadata records paths as given, so the
    bytes are those of `local`); `what` names the paths in the error of a worker that lacks `folder`."""
    if all(Path(p).is_absolute() for p in paths) or os.getcwd() == folder:
        yield
        return
    before = os.getcwd()
    try:
        os.chdir(folder)
    except OSError as e:
        raise TrajkitError(f"{what} is relative, and the caller's working folder {folder} is not on this worker "
                           f"({e.strerror or e}): give {'them' if len(paths) > 1 else 'it'} as absolute "
                           f"path{'s' if len(paths) > 1 else ''}") from None
    try:
        yield
    finally:
        os.chdir(before)


def outcome(fn: Callable[..., Any], *args: Any) -> tuple[str, Any]:
    """`fn(*args)` as a task's result: ("ok", value), ("error", message) for a TrajkitError (the user's), ("crash",
    "Type: message") for anything else (a bug; as text, since not every exception survives pickling)."""
    try:
        return "ok", fn(*args)
    except TrajkitError as e:
        return "error", str(e)
    except Exception as e:  # noqa: BLE001 - any bug in a task is reported as one line naming its unit of work
        return "crash", f"{type(e).__name__}: {e}"


def noop_task(*args: Any) -> tuple[str, None]:
    """A task that does nothing: what an executor costs per task (bench/scale_pipeline.py)."""
    return "ok", None


def one_line(text: str) -> str:
    """`text` on one line (a worker's multi-line error as the one line a user is shown)."""
    return " ".join(text.split("\n"))


def run_in_processes(fn: Callable[..., tuple[str, Any]], tasks: list[Task],
                     workers: int) -> Iterator[tuple[int, str, Any]]:
    """Run `fn(*args)` for each `(index, args)` of `tasks` on a pool of `workers` processes (started in the order
    given); yield `(index, status, value)` as each finishes, ("crash", why) for a worker that died."""
    if not tasks:
        return
    pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))), mp_context=_context(),
                               initializer=_watch_parent, initargs=(os.getpid(),))
    try:
        futures = {pool.submit(fn, *args): i for i, args in tasks}
        for fut in as_completed(futures):
            try:
                status, value = fut.result()
            except BrokenProcessPool:
                status, value = "crash", "a worker process died (killed, out of memory, or it could not start)"
            yield futures[fut], status, value
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_tasks(executor: str, fn: Callable[..., tuple[str, Any]], tasks: list[Task], workers: int | None,
              ray_address: str | None = None) -> Iterator[tuple[int, str, Any]]:
    """`tasks` run by the `process` or `ray` executor, results as they finish (see the runners)."""
    if executor == "ray":
        return run_on_ray(fn, tasks, workers, ray_address)
    return run_in_processes(fn, tasks, workers or os.cpu_count() or 1)


def map_tasks(executor: str, fn: Callable[..., tuple[str, Any]], tasks: list[Task], workers: int | None = None,
              ray_address: str | None = None) -> Iterator[tuple[int, str, Any]]:
    """`tasks` run by any executor, `(index, status, value)` as each finishes: `local` calls `fn` in this process,
    in the order given (its exceptions propagate); `process` and `ray` as `run_tasks`."""
    if executor == "local":
        return ((i, *fn(*args)) for i, args in tasks)
    return run_tasks(executor, fn, tasks, workers, ray_address)
