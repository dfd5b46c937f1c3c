"""Where a pipeline's reading runs: one unit of work is one source (a scene as the spec's reader defines it: an SDD
video, a DUT or CITR clip, an ETH/UCY scene folder).

- `local`: today's path, in this process: the reader reads every chosen scene in one call (its own threads).
- `process`: a local pool of processes (concurrent.futures, forkserver where the platform has it, else spawn);
- `ray`: Ray tasks (trajkit.core.ray_executor: a cluster at `--ray-address`, or a local Ray started here).

With `process` and `ray` each task reads one source with the same reader, and the results are gathered back in the
local order (the order of the chosen scenes), so the tracks and the metadata handed to the shared stages are those
of `local` and the table written is byte-identical (tests/test_executors.py, tests/test_ray_executor.py).

Merging the per-source metadata of a reader (`merge_meta`): dicts merge key by key, lists concatenate in source
order, integers add up (counts), and any other value (floats such as a source rate, strings, booleans, None) must be
the same in every source. The readers' own per-source records are keyed by scene, so they never collide.

Faults: every source runs to its end; each one that succeeds is saved as it comes back, by this process, as a partial
output under `OUT/.partials/` (trajkit.datasets.partials); then a failing source is one line naming it and its error
(the first failing source in the local order, whatever finished first). `resume` reuses the partials whose input
and code hashes match. Workers never write: the table is written once, atomically, after every source came back,
so a killed run leaves no table.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.core.executors import (
    EXECUTORS,
    check_executor,
    in_folder,
    map_tasks,
    noop_task,
    one_line,
    outcome,
    run_tasks,
)
from trajkit.core.ray_executor import RAY_MISSING
from trajkit.datasets.partials import Partial, PartialStore, recording, run_key, to_arrow, tracks_of
from trajkit.datasets.registry import DatasetReader, ReadResult, get_reader

__all__ = ["EXECUTORS", "RAY_MISSING", "check_executor", "in_folder", "map_tasks", "merge_meta", "noop_task",
           "read_sources", "run_tasks"]
"""The executors themselves are trajkit.core.executors (shared with the bag pipeline); re-exported here."""


def _in_folder(folder: str, root: str, spec_path: str) -> contextlib.AbstractContextManager[None]:
    """`in_folder` for a reader's root and spec."""
    return in_folder(folder, [root, spec_path], f"the root {root} or the spec {spec_path}")


def read_source(reader_name: str, root: str, scene: str, settings: dict[str, Any], spec_path: str,
                stages: Any, cwd: str | None = None) -> tuple[str, Any]:
    """One task: read one source with the registered reader, in the caller's working folder `cwd` when a path is
    relative (`_in_folder`). Returns ("ok", (Arrow tracks, meta, input hashes, folder hashes, probes)), or
    ("error", message) for a TrajkitError and ("crash", message) for anything else (exceptions are returned as
    text: not every error class survives pickling; `outcome`)."""
    def read() -> tuple[Any, ...]:
        reader = get_reader(reader_name)
        kw = {"stages": stages} if reader.takes_stages else {}
        with _in_folder(cwd or os.getcwd(), root, spec_path):
            with recording() as evidence:
                r = reader.read(Path(root), [scene], settings, Path(spec_path), **kw)
            main = reader.scene_path(Path(root), scene).absolute()
            if main.is_file():  # the scene's own file, should the reader not have opened it
                evidence.add_file(str(main))
        return (to_arrow(r.tracks), r.meta, *evidence.parts())

    return outcome(read)


def _merge(a: Any, b: Any, where: str, reader: str) -> Any:
    """`b` merged into `a` by the rules of the module docstring."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = dict(a)
        for k, v in b.items():
            out[k] = _merge(a[k], v, f"{where}.{k}" if where else str(k), reader) if k in a else v
        return out
    if isinstance(a, list) and isinstance(b, list):
        return a + b
    if type(a) is int and type(b) is int:  # not bool: a flag is not a count
        return a + b
    if type(a) is type(b) and a == b:
        return a
    raise TrajkitError(f"reader {reader!r}: metadata {where or '(top)'} differs between sources ({a!r} and {b!r}): "
                       "this reader cannot run per source; use --executor local")


def merge_meta(parts: list[dict[str, Any]], reader: str = "?") -> dict[str, Any]:
    """The metadata of one read of all sources from the per-source metadata `parts`, in source order."""
    out: dict[str, Any] = {}
    for p in parts:
        out = _merge(out, p, "", reader)
    return out


def _size(reader: DatasetReader, root: Path, scene: str) -> int:
    """Bytes of a source's main file (to start the biggest first); 0 when it cannot be told."""
    try:
        return reader.scene_path(root, scene).stat().st_size
    except (OSError, TrajkitError):
        return 0



def _say(say: Callable[[str], None] | None, line: str) -> None:
    if say is not None:
        say(line)


def read_sources(reader: DatasetReader, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path,
                 stages: Any, executor: str = "local", workers: int | None = None, *, out_dir: Path | None = None,
                 name: str | None = None, resume: bool = False, ray_address: str | None = None,
                 say: Callable[[str], None] | None = None) -> ReadResult:
    """The chosen scenes read by `executor` (see the module docstring); `stages` is handed to readers that take
    it. `local` is the reader's own call, unchanged. With a per-source executor and `out_dir`, each source's
    result is saved as a partial output of table `name`, and `resume` reuses the valid ones; `say` receives a line
    for each source read again and a summary of the reuse."""
    check_executor(executor, workers, ray_address, resume)
    if executor == "local":
        return reader.read(root, scenes, settings, spec_path, **({"stages": stages} if reader.takes_stages else {}))
    store = PartialStore(out_dir, name or reader.name, run_key(reader, root, spec_path, settings, stages)) \
        if out_dir is not None else None
    parts: dict[int, Partial] = {}
    if resume and store is not None:
        for i, scene in enumerate(scenes):
            part, why = store.load(scene)
            if part is not None:
                parts[i] = part
            elif why != "no partial":
                _say(say, f"resume: reading {scene} again: {why}")
        _say(say, f"resume: {len(parts)} of {len(scenes)} source(s) from partial outputs in {store.folder}, "
                  f"{len(scenes) - len(parts)} to read")
    todo = sorted((i for i in range(len(scenes)) if i not in parts), key=lambda i: -_size(reader, root, scenes[i]))
    here = os.getcwd()  # the folder a relative root or spec is under, wherever the task runs
    tasks = [(i, (reader.name, str(root), scenes[i], settings, str(spec_path), stages, here)) for i in todo]
    errors: dict[int, str] = {}
    for i, status, value in run_tasks(executor, read_source, tasks, workers, ray_address):
        if status != "ok":
            errors[i] = value
            continue
        parts[i] = Partial(*value)
        if store is not None:  # as it comes back: a later failure or a kill keeps it
            store.save(scenes[i], parts[i])
    if errors:
        first = min(errors)  # the first failing source in the local order
        kept = (f" ({len(parts)} other source(s) kept in {store.folder}: fix it and rerun with --resume)"
                if store is not None and parts else "")
        raise TrajkitError(f"source {scenes[first]}: {one_line(errors[first])}{kept}")
    ordered = [parts[i] for i in range(len(scenes))]  # gathered in the local order
    tracks = [t for p in ordered for t in tracks_of(p.table)]
    return ReadResult(tracks=tracks, meta=merge_meta([p.meta for p in ordered], reader.name))
