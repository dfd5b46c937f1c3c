"""The VCI trajectory format shared by DUT and CITR (Yang et al., IV 2019): one CSV per clip and agent kind,
`<clip>_traj_ped_filtered.csv` (`id,frame,label,x_est,y_est,vx_est,vy_est`) and `<clip>_traj_veh_filtered.csv`
(`id,frame,label,x_est,y_est,psi_est,vel_est`: an EKF with a bicycle model), world metres. Columns are found by the
header line (their order differs between files). Pedestrians become `pedestrian`; vehicles `vehicle`, the controlled
agent (the robot of this project's question), with agent ids offset by VEHICLE_ID_OFFSET so they never meet a
pedestrian's id. The dataset readers (trajkit.datasets.dut, .citr) say where the files of a clip lie.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
from pydantic import BaseModel, Field

from trajkit.core.config import STRICT
from trajkit.core.errors import BadLineError, TrajkitError
from trajkit.core.progress import progress
from trajkit.datasets.registry import SourceFile, read_bytes
from trajkit.table.schema import AGENT_TYPES


class VciReaderSettings(BaseModel):
    """The [reader] table of a DUT or CITR spec."""

    model_config = STRICT

    source_fps: float = Field(gt=0)


VEHICLE_ID_OFFSET = 1_000_000
"""Added to a vehicle's id in its clip: pedestrians and vehicles are numbered independently in the source."""
KINDS = {"ped": "pedestrian", "veh": "vehicle"}
"""The file kinds (`_traj_<kind>_filtered.csv`) and their agent_type."""
NEEDED = ("id", "frame", "x_est", "y_est")


@dataclass
class Clip:
    """The parsed files of one clip: world-frame rows of every agent, and each file's provenance."""

    agent_id: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vehicle: np.ndarray  # bool
    sources: list[dict[str, Any]]
    counts: dict[str, int]


def _bad_line(path: Path, text: str, header: list[str]) -> BadLineError:
    """The first malformed line of a file that pyarrow refused: wrong field count or a non-numeric needed field."""
    cols = [header.index(c) for c in NEEDED]
    for lineno, line in enumerate(text.splitlines()[1:], start=2):
        if not line.strip():
            return BadLineError(str(path), lineno, "empty line")
        fields = line.split(",")
        if len(fields) != len(header):
            return BadLineError(str(path), lineno, f"expected {len(header)} fields, got {len(fields)}")
        for c in cols:
            try:
                v = float(fields[c])
            except ValueError:
                return BadLineError(str(path), lineno, f"non-numeric {header[c]} {fields[c]!r}")
            if not np.isfinite(v):
                return BadLineError(str(path), lineno, f"non-finite {header[c]} {fields[c]!r}")
            if header[c] in ("id", "frame") and v != int(v):
                return BadLineError(str(path), lineno, f"{header[c]} {fields[c]!r} is not an integer")
    return BadLineError(str(path), None, "not a readable VCI trajectory CSV")


def read_file(path: Path, root: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One VCI CSV: columns id, frame, x, y as arrays sorted by (id, frame), and its provenance (path, sha256,
    bytes). Errors name the file and line: a missing needed column, a malformed or non-numeric line, a duplicate
    (id, frame). Clean files take one typed pyarrow parse; only a refused file is scanned line by line."""
    raw = read_bytes(path)
    end = raw.find(b"\n")
    first = raw[: end if end >= 0 else len(raw)].decode("utf-8", errors="replace").strip()
    if not first:
        raise TrajkitError(f"{path}: empty file (a header line id,frame,label,x_est,y_est,... is expected)")
    header = [h.strip() for h in first.split(",")]
    missing = [c for c in NEEDED if c not in header]
    if missing:
        raise BadLineError(str(path), 1, f"header lacks column(s) {missing} (has {header})")
    types = {"id": pa.int64(), "frame": pa.int64(), "x_est": pa.float64(), "y_est": pa.float64()}

    def bad() -> BadLineError:
        return _bad_line(path, raw.decode("utf-8", errors="replace"), header)

    try:
        t = pacsv.read_csv(io.BytesIO(raw), convert_options=pacsv.ConvertOptions(
            column_types=types, include_columns=list(NEEDED), strings_can_be_null=False))
    except pa.ArrowInvalid:
        raise bad() from None
    if any(t.column(c).null_count for c in NEEDED):
        raise bad()
    ids, frame = t.column("id").to_numpy(), t.column("frame").to_numpy()
    x, y = t.column("x_est").to_numpy(), t.column("y_est").to_numpy()
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise bad()
    line = np.arange(2, len(ids) + 2)
    if not ((ids[1:] > ids[:-1]) | ((ids[1:] == ids[:-1]) & (frame[1:] >= frame[:-1]))).all():
        order = np.lexsort((frame, ids))
        ids, frame, x, y, line = ids[order], frame[order], x[order], y[order], line[order]
    dup = np.flatnonzero((ids[1:] == ids[:-1]) & (frame[1:] == frame[:-1]))
    if len(dup):
        i = int(dup[0]) + 1
        raise BadLineError(str(path), int(line[i]), f"duplicate row for id {ids[i]} frame {frame[i]} "
                                                    f"(first at line {line[i - 1]})")
    src = {**SourceFile.of(path, raw, root).record(), "rows": len(ids)}
    return {"id": ids, "frame": frame, "x": x, "y": y}, src


def clip_files(folder: Path, clip: str) -> dict[str, Path]:
    """The files of `clip` in `folder` by kind ("ped", "veh"), those that exist."""
    return {k: folder / f"{clip}_traj_{k}_filtered.csv" for k in KINDS
            if (folder / f"{clip}_traj_{k}_filtered.csv").is_file()}


def clips_in(folder: Path) -> list[str]:
    """Every clip with a pedestrian file in `folder`, sorted."""
    return sorted(p.name.removesuffix("_traj_ped_filtered.csv") for p in folder.glob("*_traj_ped_filtered.csv"))


def read_clip(files: dict[str, Path], root: Path) -> Clip:
    """The pedestrians and vehicles of one clip (a clip needs its pedestrian file; the vehicle file is optional)."""
    if "ped" not in files:
        raise TrajkitError(f"no pedestrian file for this clip (expected {'/'.join(map(str, files.values()))})")
    parts, sources, counts = [], [], {}
    for kind, path in files.items():
        a, src = read_file(path, root)
        ids = a["id"] + (VEHICLE_ID_OFFSET if kind == "veh" else 0)
        parts.append((ids, a["frame"], a["x"], a["y"], np.full(len(ids), kind == "veh")))
        sources.append(src)
        counts[f"{KINDS[kind]}_rows"] = len(ids)
        counts[f"{KINDS[kind]}s"] = len(np.unique(a["id"]))
    cat = [np.concatenate(c) for c in zip(*parts, strict=True)]
    return Clip(agent_id=cat[0].astype(np.int64), frame=cat[1].astype(np.int64), x=cat[2], y=cat[3],
                vehicle=cat[4].astype(bool), sources=sources, counts=counts)


def world_tracks(clip: Clip, dataset: str, scene: str, fps: float) -> dict[str, Any]:
    """World-frame tracks of one clip as stage columns: t = source frame / fps (seconds since frame 0)."""
    n = len(clip.frame)
    zeros = np.zeros(n, np.int8)
    types = np.where(clip.vehicle, AGENT_TYPES.index("vehicle"), AGENT_TYPES.index("pedestrian")).astype(np.int8)
    return {
        "dataset": pd.Categorical.from_codes(zeros, categories=[dataset], validate=False),
        "scene": pd.Categorical.from_codes(zeros, categories=[scene], validate=False),
        "agent_id": clip.agent_id,
        "agent_type": pd.Categorical.from_codes(types, categories=list(AGENT_TYPES), validate=False),
        "controlled": clip.vehicle.copy(),
        "t": clip.frame / fps,
        "x": clip.x.astype(np.float64),
        "y": clip.y.astype(np.float64),
    }


def read_clips(dataset: str, root: Path, scenes: list[str], folder_of: Callable[[str], Path], fps: float
               ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Tracks and metadata of several clips (`folder_of(scene)` gives the folder of a clip's files)."""
    def one(scene: str) -> Clip:
        try:
            return read_clip(clip_files(folder_of(scene), scene), root)
        except BadLineError:
            raise  # already names the file and line
        except TrajkitError as e:
            raise TrajkitError(f"{dataset} clip {scene}: {e}") from None

    # Parse clips on all cores (pyarrow and hashlib release the GIL); results come back in scene order.
    with ThreadPoolExecutor(max_workers=min(len(scenes), os.cpu_count() or 1) or 1) as pool:
        clips = list(progress(pool.map(one, scenes), desc=f"{dataset} clips", total=len(scenes)))
    tracks, sources, counts = [], [], {}
    for scene, clip in zip(scenes, clips, strict=True):
        tracks.append(world_tracks(clip, dataset, scene, fps))
        sources += [{"scene": scene, **s} for s in clip.sources]
        for k, v in clip.counts.items():
            counts[k] = counts.get(k, 0) + v
        counts["scenes_with_vehicle"] = counts.get("scenes_with_vehicle", 0) + int(clip.vehicle.any())
    return tracks, {"sources": sources, "reader": {"source_fps": fps, **counts}}
