"""The VCI trajectory format shared by DUT and CITR (Yang et al., IV 2019).

Filtered files (the default, `[reader] source = "filtered"`): one CSV per clip and agent kind,
`<clip>_traj_ped_filtered.csv` (`id,frame,label,x_est,y_est,vx_est,vy_est`) and `<clip>_traj_veh_filtered.csv`
(`id,frame,label,x_est,y_est,psi_est,vel_est`: an EKF with a bicycle model), world metres. Raw tracker output
(`source = "raw"`): pedestrian positions `x,y`, vehicle centres `x_c,y_c` (their corner or marker points are not
read); DUT's are pixels (trajkit.datasets.dut converts them), CITR's metres with one file per agent
(trajkit.datasets.citr). The dataset readers say where the files of a clip lie, as a `ClipPlan` per clip; this
module parses them. Columns are found by each file's header line (their order differs between files).

Pedestrians become `pedestrian`; vehicles `vehicle`, the controlled agent (the robot of this project's question),
with agent ids offset by VEHICLE_ID_OFFSET so they never meet a pedestrian's id.
"""

from __future__ import annotations

import hashlib
import io
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
from pydantic import BaseModel, Field

from trajkit.core.config import STRICT
from trajkit.core.errors import BadLineError, TrajkitError
from trajkit.datasets.registry import SourceFile, read_bytes
from trajkit.table.schema import AGENT_TYPES


class VciReaderSettings(BaseModel):
    """The [reader] table of a DUT or CITR spec."""

    model_config = STRICT

    source_fps: float = Field(gt=0)
    source: Literal["filtered", "raw"] = "filtered"
    """`filtered`: `trajectories_filtered/` (the authors' recommendation); `raw`: the tracker output in
    `trajectories/`."""


VEHICLE_ID_OFFSET = 1_000_000
"""Added to a vehicle's id in its clip: pedestrians and vehicles are numbered independently in the source."""
KINDS = {"ped": "pedestrian", "veh": "vehicle"}
"""The file kinds (`_traj_<kind>_filtered.csv`) and their agent_type."""
FILTERED_COLUMNS = ("id", "frame", "x_est", "y_est")
"""The columns read from a filtered file: agent id, frame, position x and y (metres)."""


@dataclass(frozen=True)
class VciFile:
    """One CSV to read: its kind ("ped" or "veh"), the names of its id, frame, x and y columns (found by the
    header), the pixels per metre its positions are divided by (None: already metres), and, for a file that holds
    one agent, the id its name gives (every row must carry it)."""

    path: Path
    kind: str
    columns: tuple[str, str, str, str] = FILTERED_COLUMNS
    pixels_per_metre: float | None = None
    agent: int | None = None


@dataclass
class ClipPlan:
    """The files of one clip, pedestrians first; `error`, a problem found while listing them (raised in scene
    order, as parsing errors are); `transform`, the record of how positions become metres (None: not recorded)."""

    scene: str
    files: list[VciFile] = field(default_factory=list)
    error: str | None = None
    transform: dict[str, Any] | None = None


def plan_clip(scene: str, ped: list[VciFile], veh: list[VciFile], expected: Path,
              transform: dict[str, Any] | None = None, error: str | None = None) -> ClipPlan:
    """The plan of a clip with these files; a clip needs a pedestrian file (`expected` names the one looked for),
    its vehicle file is optional."""
    if error is None and not ped:
        error = f"no pedestrian file for this clip (expected {expected})"
    return ClipPlan(scene=scene, files=[*ped, *veh], error=error, transform=transform)


def filtered_plan(folder: Path, clip: str) -> ClipPlan:
    """The plan of a clip in a folder of filtered files (`<clip>_traj_{ped,veh}_filtered.csv`)."""
    files = {k: folder / f"{clip}_traj_{k}_filtered.csv" for k in KINDS}
    ped, veh = ([VciFile(files[k], k)] if files[k].is_file() else [] for k in KINDS)
    return plan_clip(clip, ped, veh, files["ped"])


def clips_in(folder: Path, suffix: str = "_traj_ped_filtered.csv") -> list[str]:
    """Every clip with a non-empty pedestrian file `<clip><suffix>` in `folder`, sorted (a zero-byte file, as the
    raw DUT `roundabout_03` of the shared data, is no clip)."""
    return sorted(p.name.removesuffix(suffix) for p in folder.glob(f"*{suffix}") if p.stat().st_size)


# --- one file at a time: the reference parse, and the one that names bad lines -----------------------------------


def _bad_line(path: Path, text: str, header: list[str], needed: tuple[str, ...]) -> BadLineError:
    """The first malformed line of a file that pyarrow refused: wrong field count or a non-numeric needed field."""
    cols = [header.index(c) for c in needed]
    for lineno, line in enumerate(text.splitlines()[1:], start=2):
        if not line.strip():
            return BadLineError(str(path), lineno, "empty line")
        fields = line.split(",")
        if len(fields) != len(header):
            return BadLineError(str(path), lineno, f"expected {len(header)} fields, got {len(fields)}")
        for i, c in enumerate(cols):
            try:
                v = float(fields[c])
            except ValueError:
                return BadLineError(str(path), lineno, f"non-numeric {header[c]} {fields[c]!r}")
            if not np.isfinite(v):
                return BadLineError(str(path), lineno, f"non-finite {header[c]} {fields[c]!r}")
            if i < 2 and v != int(v):  # id and frame
                return BadLineError(str(path), lineno, f"{header[c]} {fields[c]!r} is not an integer")
    return BadLineError(str(path), None, "not a readable VCI trajectory CSV")


def _convert(cols: tuple[str, ...]) -> pacsv.ConvertOptions:
    """pyarrow options reading the id, frame, x, y columns `cols` typed (int, int, float, float), nothing else."""
    types = dict(zip(cols, (pa.int64(), pa.int64(), pa.float64(), pa.float64()), strict=True))
    return pacsv.ConvertOptions(column_types=types, include_columns=list(cols), strings_can_be_null=False)


def read_file(f: VciFile | Path, root: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One VCI CSV: columns id, frame, x, y (metres) as arrays sorted by (id, frame), and its provenance (path,
    sha256, bytes, rows). Errors name the file and line: a missing needed column, a malformed or non-numeric line,
    a duplicate (id, frame), an id other than the file name's. Clean files take one typed pyarrow parse; only a
    refused file is scanned line by line."""
    f = f if isinstance(f, VciFile) else VciFile(Path(f), "ped")
    path, needed = f.path, f.columns
    raw = read_bytes(path)
    end = raw.find(b"\n")
    first = raw[: end if end >= 0 else len(raw)].decode("utf-8", errors="replace").strip()
    if not first:
        raise TrajkitError(f"{path}: empty file (a header line {','.join(needed)},... is expected)")
    header = [h.strip() for h in first.split(",")]
    missing = [c for c in needed if c not in header]
    if missing:
        raise BadLineError(str(path), 1, f"header lacks column(s) {missing} (has {header})")

    def bad() -> BadLineError:
        return _bad_line(path, raw.decode("utf-8", errors="replace"), header, needed)

    try:
        t = pacsv.read_csv(io.BytesIO(raw), convert_options=_convert(needed))
    except pa.ArrowInvalid:
        raise bad() from None
    if any(t.column(c).null_count for c in needed):
        raise bad()
    ids, frame, x, y = (t.column(c).to_numpy() for c in needed)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise bad()
    line = np.arange(2, len(ids) + 2)
    if f.agent is not None and (ids != f.agent).any():
        i = int(np.flatnonzero(ids != f.agent)[0])
        raise BadLineError(str(path), int(line[i]), f"id {ids[i]} is not the id {f.agent} of the file name")
    if not ((ids[1:] > ids[:-1]) | ((ids[1:] == ids[:-1]) & (frame[1:] >= frame[:-1]))).all():
        order = np.lexsort((frame, ids))
        ids, frame, x, y, line = ids[order], frame[order], x[order], y[order], line[order]
    dup = np.flatnonzero((ids[1:] == ids[:-1]) & (frame[1:] == frame[:-1]))
    if len(dup):
        i = int(dup[0]) + 1
        raise BadLineError(str(path), int(line[i]), f"duplicate row for id {ids[i]} frame {frame[i]} "
                                                    f"(first at line {line[i - 1]})")
    if f.pixels_per_metre is not None:
        x, y = x / f.pixels_per_metre, y / f.pixels_per_metre
    src = {**SourceFile.of(path, raw, root).record(), "rows": len(ids)}
    return {"id": ids, "frame": frame, "x": x, "y": y}, src


def _parse_each(dataset: str, plans: list[ClipPlan], root: Path) -> list[list[tuple[dict[str, np.ndarray], dict]]]:
    """Every file, one at a time in scene order: the first problem raised is the first in that order."""
    out = []
    for plan in plans:
        try:
            if plan.error:
                raise TrajkitError(plan.error)
            out.append([read_file(f, root) for f in plan.files])
        except BadLineError:
            raise  # already names the file and line
        except TrajkitError as e:
            raise TrajkitError(f"{dataset} clip {plan.scene}: {e}") from None
    return out


# --- all files at once: the fast path for clean files -------------------------------------------------------------


def _batchable(raw: bytes, f: VciFile) -> bytes | None:
    """The header line of a file that can join others in one parse (a plain header naming the needed columns, no
    quotes), else None."""
    end = raw.find(b"\n")
    if end <= 0 or b'"' in raw:
        return None
    head = raw[:end]
    names = head.decode("utf-8", errors="replace").split(",")
    if any(n != n.strip() for n in names) or not set(f.columns) <= set(names):
        return None
    return head


def _order(which: np.ndarray, ids: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The stable order by (file, id, frame): one sort of a packed key where the values fit in 63 bits (4x faster
    than the lexsort it equals), else the lexsort."""
    if len(ids) and ids.min() >= 0 and frame.min() >= 0:
        bw, bi, bf = (int(a.max()).bit_length() for a in (which, ids, frame))
        if bw + bi + bf <= 63:
            return np.argsort((which << (bi + bf)) | (ids << bf) | frame, kind="stable")
    return np.lexsort((frame, ids, which))


_SENTINEL = -(2**62)
"""The id and frame of the line that ends each file in a joint parse (no real row has it: the count is checked)."""


def _parse_group(head: bytes, cols: tuple[str, ...], raws: list[bytes], files: list[VciFile]
                 ) -> list[dict[str, np.ndarray]] | None:
    """Files with the same header parsed as one CSV (pyarrow's per-call cost paid once, its threads over all of
    them; a sentinel line after each file marks where it ends), split back into per-file arrays sorted by
    (id, frame); None when anything is off (the per-file parse then says what)."""
    sentinel = b",".join([str(_SENTINEL).encode()] * (head.count(b",") + 1)) + b"\n"
    pieces = [head, b"\n"]
    for raw in raws:
        pieces.append(memoryview(raw)[len(head) + 1:])
        pieces.append(sentinel if raw.endswith(b"\n") or len(raw) == len(head) + 1 else b"\n" + sentinel)
    t = pacsv.read_csv(pa.BufferReader(b"".join(pieces)), convert_options=_convert(cols))
    if any(t.column(c).null_count for c in cols):
        return None
    ids, frame, x, y = (t.column(c).to_numpy() for c in cols)
    ends = np.flatnonzero(frame == _SENTINEL)
    if len(ends) != len(raws) or (ids[ends] != _SENTINEL).any() or ends[-1] != len(ids) - 1:
        return None
    counts = np.diff(np.r_[-1, ends]) - 1
    keep = np.ones(len(ids), bool)
    keep[ends] = False
    ids, frame, x, y = ids[keep], frame[keep], x[keep], y[keep]
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        return None
    which = np.repeat(np.arange(len(raws)), counts)
    same = which[1:] == which[:-1]
    agent = np.array([-1 if f.agent is None else f.agent for f in files], np.int64)[which]
    if ((agent >= 0) & (ids != agent)).any():
        return None
    if not ((ids[1:] > ids[:-1]) | ((ids[1:] == ids[:-1]) & (frame[1:] >= frame[:-1])) | ~same).all():
        order = _order(which, ids, frame)  # within each file; files keep their place
        ids, frame, x, y = ids[order], frame[order], x[order], y[order]
    if (same & (ids[1:] == ids[:-1]) & (frame[1:] == frame[:-1])).any():
        return None
    bounds = np.r_[0, np.cumsum(counts)]
    out = []
    for k, f in enumerate(files):
        s = slice(bounds[k], bounds[k + 1])
        xs, ys = x[s], y[s]
        if f.pixels_per_metre is not None:
            xs, ys = xs / f.pixels_per_metre, ys / f.pixels_per_metre
        out.append({"id": ids[s], "frame": frame[s], "x": xs, "y": ys})
    return out


def _hash_all(raws: list[bytes]) -> list[str]:
    return [hashlib.sha256(r).hexdigest() for r in raws]


def _parse_batched(plans: list[ClipPlan], root: Path) -> list[list[tuple[dict[str, np.ndarray], dict]]] | None:
    """Every file of every clip, files with the same header in one parse, hashed meanwhile in another thread;
    None when any clip or file has a problem (the per-file parse then names the first one)."""
    if any(p.error for p in plans):
        return None
    files = [f for p in plans for f in p.files]
    workers = max(1, min(len(files), os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        try:
            raws = list(pool.map(lambda f: read_bytes(f.path), files))
        except TrajkitError:
            return None
        digests = pool.submit(_hash_all, raws)
        parsed: list[dict[str, np.ndarray] | None] = [None] * len(files)
        groups: dict[tuple[bytes, tuple[str, ...]], list[int]] = {}
        for i, (f, raw) in enumerate(zip(files, raws, strict=True)):
            head = _batchable(raw, f)
            if head is None:  # parsed alone: valid but unusual (quotes, CRLF), or a problem to name
                try:
                    parsed[i] = read_file(f, root)[0]
                except TrajkitError:
                    return None
            else:
                groups.setdefault((head, f.columns), []).append(i)
        for (head, cols), idx in groups.items():
            try:
                part = _parse_group(head, cols, [raws[i] for i in idx], [files[i] for i in idx])
            except pa.ArrowException:
                part = None
            if part is None:
                return None
            for i, a in zip(idx, part, strict=True):
                parsed[i] = a
        sha = digests.result()
    records = iter([(a, {**SourceFile.of(f.path, raw, root, sha256=h).record(), "rows": len(a["id"])})
                    for f, raw, a, h in zip(files, raws, parsed, sha, strict=True)])
    return [[next(records) for _ in p.files] for p in plans]


# --- tracks and metadata ------------------------------------------------------------------------------------------


def read_clips(dataset: str, root: Path, plans: list[ClipPlan], fps: float, source: str = "filtered"
               ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """World-frame tracks of the clips of `plans` as one mapping of stage columns (t = source frame / fps, seconds
    since frame 0; rows in scene order, then file order), and the metadata: every file's provenance, the reader's
    counts, and (where plans record them) the transforms to metres."""
    if not plans:
        raise TrajkitError(f"no {dataset} clips to read")
    parsed = _parse_batched(plans, root)
    if parsed is None:
        parsed = _parse_each(dataset, plans, root)
    code = {s: i for i, s in enumerate(dict.fromkeys(p.scene for p in plans))}
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("scene", "id", "frame", "x", "y", "veh")}
    sources, counts = [], {}
    for plan, files in zip(plans, parsed, strict=True):
        n_veh = 0
        for f, (a, src) in zip(plan.files, files, strict=True):
            veh = f.kind == "veh"
            n = len(a["id"])
            cols["scene"].append(np.full(n, code[plan.scene], np.int32))
            cols["id"].append(a["id"] + (VEHICLE_ID_OFFSET if veh else 0))
            cols["veh"].append(np.full(n, veh))
            for k in ("frame", "x", "y"):
                cols[k].append(a[k])
            sources.append({"scene": plan.scene, **src})
            agents = int(np.count_nonzero(a["id"][1:] != a["id"][:-1])) + (n > 0)  # ids sorted in the file
            for k, v in ((f"{KINDS[f.kind]}_rows", n), (f"{KINDS[f.kind]}s", agents)):
                counts[k] = counts.get(k, 0) + v
            n_veh += n if veh else 0
        counts["scenes_with_vehicle"] = counts.get("scenes_with_vehicle", 0) + int(n_veh > 0)
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    vehicle = cat["veh"].astype(bool)
    types = np.where(vehicle, AGENT_TYPES.index("vehicle"), AGENT_TYPES.index("pedestrian")).astype(np.int8)
    tracks = {
        "dataset": pd.Categorical.from_codes(np.zeros(len(vehicle), np.int8), categories=[dataset], validate=False),
        "scene": pd.Categorical.from_codes(cat["scene"], categories=list(code), validate=False),
        "agent_id": cat["id"].astype(np.int64),
        "agent_type": pd.Categorical.from_codes(types, categories=list(AGENT_TYPES), validate=False),
        "controlled": vehicle,
        "t": cat["frame"].astype(np.int64) / fps,
        "x": cat["x"].astype(np.float64),
        "y": cat["y"].astype(np.float64),
    }
    reader: dict[str, Any] = {"source_fps": fps, **counts}
    if source != "filtered":  # the filtered table's metadata stays as it was before the option existed
        reader["source"] = source
    meta: dict[str, Any] = {"sources": sources, "reader": reader}
    if any(p.transform is not None for p in plans):
        meta["transforms"] = {p.scene: p.transform for p in plans if p.transform is not None}
    return [tracks], meta
