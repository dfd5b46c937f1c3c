"""The Stanford Drone Dataset reader: world-frame tracks with the columns of `trajkit.table.stages.TRACK_COLUMNS`,
ready for the shared stages.

Format: `annotations.txt` per video (`track_id xmin ymin xmax ymax frame lost occluded generated "label"`), parsed with
pyarrow.csv (a C parser, no Python loop over lines on clean input). A file with a problem is re-scanned line by line
only to name the offending lines exactly.
"""

from __future__ import annotations

import hashlib
import io
import os
from collections import Counter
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
from trajkit.core.progress import progress
from trajkit.datasets.geometry import PixelToWorld, TransformResolver, TransformSpec
from trajkit.datasets.registry import DatasetReader, ReadResult, SourceFile, read_bytes, register_reader
from trajkit.table.schema import AGENT_TYPES

OnBadLine = Literal["error", "skip"]

SDD_COLUMNS = ("track_id", "xmin", "ymin", "xmax", "ymax", "frame", "lost", "occluded", "generated", "label")
SDD_INT_COLUMNS = ("track_id", "frame", "lost", "occluded", "generated")
SDD_LABELS = {
    "Pedestrian": "pedestrian",
    "Biker": "biker",
    "Skater": "skater",
    "Cart": "cart",
    "Car": "car",
    "Bus": "bus",
}
"""SDD's labels and their canonical agent_type."""


_TYPE_CODE = {lb: AGENT_TYPES.index(t) for lb, t in SDD_LABELS.items()}


@dataclass
class SddAnnotations:
    """Parsed SDD boxes of one video, lost rows dropped: source frame, track, label and box-centre pixels."""

    track_id: np.ndarray
    frame: np.ndarray
    u: np.ndarray
    v: np.ndarray
    agent_type: np.ndarray  # int8 index into schema.AGENT_TYPES
    source: SourceFile
    counts: dict[str, int] = field(default_factory=dict)
    bad_lines: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame)


def _fast_parse(raw: bytes) -> pa.Table | None:
    """Typed pyarrow parse of a clean annotations file; None if any row is malformed (the slow path names it)."""
    bad: list[int] = []

    def handler(row: Any) -> str:
        bad.append(row.number)
        return "skip"

    types = {c: pa.int64() for c in SDD_INT_COLUMNS}
    types.update({c: pa.float64() for c in ("xmin", "ymin", "xmax", "ymax")})
    types["label"] = pa.dictionary(pa.int32(), pa.string())
    try:
        table = pacsv.read_csv(
            io.BytesIO(raw),
            read_options=pacsv.ReadOptions(column_names=list(SDD_COLUMNS), use_threads=True),
            # Blank lines are kept (as invalid rows) so that row i is always line i + 1.
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char='"', invalid_row_handler=handler,
                                             ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(column_types=types, strings_can_be_null=False,
                                                 quoted_strings_can_be_null=False),
        )
    except pa.ArrowInvalid:
        return None
    if bad:
        return None
    if any(table.column(c).null_count for c in table.column_names):
        return None
    return table


def _slow_parse(raw: bytes, path: str, on_bad_line: OnBadLine) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Line-by-line parse that names each bad line; raises on the first one unless `on_bad_line == "skip"`."""
    cols: dict[str, list[Any]] = {c: [] for c in SDD_COLUMNS}
    cols["line"] = []
    bad: Counter[str] = Counter()
    text = raw.decode("utf-8", errors="replace")
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            bad["blank"] += 1
            continue
        tok = line.split()
        reason = None
        if len(tok) != len(SDD_COLUMNS):
            reason, kind = f"expected {len(SDD_COLUMNS)} fields, got {len(tok)}", "wrong_field_count"
        else:
            label = tok[9].strip('"')
            try:
                ints = [int(tok[i]) for i in (0, 5, 6, 7, 8)]
                box = [float(tok[i]) for i in (1, 2, 3, 4)]
            except ValueError:
                reason, kind = "non-numeric field", "non_numeric"
            else:
                if label not in SDD_LABELS:
                    reason, kind = f"unknown label {label!r} (known: {', '.join(SDD_LABELS)})", "unknown_label"
                elif not np.isfinite(box).all():
                    reason, kind = "non-finite box coordinate", "non_numeric"
        if reason is not None:
            if on_bad_line == "error":
                raise BadLineError(path, lineno, reason)
            bad[kind] += 1
            continue
        for c, val in zip(("track_id", "frame", "lost", "occluded", "generated"), ints, strict=True):
            cols[c].append(val)
        for c, val in zip(("xmin", "ymin", "xmax", "ymax"), box, strict=True):
            cols[c].append(val)
        cols["label"].append(label)
        cols["line"].append(lineno)
    out = {c: np.asarray(v) for c, v in cols.items()}
    return out, dict(bad)


def read_sdd_annotations(
    path: str | Path, on_bad_line: OnBadLine = "error", root: str | Path | None = None
) -> SddAnnotations:
    """Read one SDD `annotations.txt`: drop `lost == 1`, position = box centre (pixels), label -> agent_type.

    Malformed lines (field count, non-numeric, unknown label) are an error naming file and line, or skipped and
    counted with `on_bad_line="skip"`. Duplicate (track, frame) rows are an error naming both lines (skip keeps
    the first). Frames out of order are sorted and counted: no data is lost.
    """
    path = Path(path)
    raw = read_bytes(path)
    # Hash in a second thread while pyarrow parses (both release the GIL).
    with ThreadPoolExecutor(max_workers=1) as pool:
        digest = pool.submit(lambda: hashlib.sha256(raw).hexdigest())
        table = _fast_parse(raw) if raw else None
        source = SourceFile.of(path, raw, root, sha256=digest.result())
    if (table is None or table.num_rows == 0) and not raw.strip():
        raise TrajkitError(f"{path}: empty annotations file")
    bad_lines: dict[str, int] = {}
    if table is not None:
        labels = table.column("label").unify_dictionaries()
        vocab = [str(x) for x in labels.chunk(0).dictionary.to_pylist()] if labels.num_chunks else []
        if any(lb not in SDD_LABELS for lb in vocab):
            table = None
    if table is not None:
        a = {c: table.column(c).to_numpy() for c in SDD_COLUMNS if c not in ("label", "occluded")}
        codes = np.concatenate([c.indices.to_numpy(zero_copy_only=False) for c in labels.chunks])
        a["agent_type"] = np.array([_TYPE_CODE[lb] for lb in vocab], dtype=np.int8)[codes]
        a["line"] = np.arange(1, table.num_rows + 1)
    else:
        a, bad_lines = _slow_parse(raw, str(path), on_bad_line)
        a["agent_type"] = np.array([_TYPE_CODE[lb] for lb in a.pop("label")], dtype=np.int8)

    n_parsed = len(a["frame"])
    if n_parsed == 0:
        raise TrajkitError(f"{path}: no valid annotation lines")
    keep = a["lost"] != 1
    lost = int((~keep).sum())
    a = {k: v[keep] for k, v in a.items()}

    # Sort by (track, frame) if needed; count rows that were out of order.
    tid, fr = a["track_id"], a["frame"]
    reordered = 0
    if not ((tid[1:] > tid[:-1]) | ((tid[1:] == tid[:-1]) & (fr[1:] >= fr[:-1]))).all():
        order = np.lexsort((fr, tid))
        reordered = int((order != np.arange(len(order))).sum())
        a = {k: v[order] for k, v in a.items()}
    dup = np.r_[False, (a["track_id"][1:] == a["track_id"][:-1]) & (a["frame"][1:] == a["frame"][:-1])]
    duplicates = int(dup.sum())
    if duplicates:
        if on_bad_line == "error":
            i = int(np.flatnonzero(dup)[0])
            raise BadLineError(
                str(path),
                int(a["line"][i]),
                f"duplicate row for track {a['track_id'][i]} frame {a['frame'][i]} (first at line {a['line'][i - 1]})",
            )
        a = {k: v[~dup] for k, v in a.items()}

    u = (a["xmin"] + a["xmax"]) * 0.5
    v = (a["ymin"] + a["ymax"]) * 0.5
    counts = {
        "lines": n_parsed + sum(bad_lines.values()),
        "lost_rows": lost,
        "duplicate_rows": duplicates,
        "reordered_rows": reordered,
        "generated_rows": int(a["generated"].sum()),
        "kept_rows": int(len(u)),
    }
    return SddAnnotations(
        track_id=a["track_id"].astype(np.int64),
        frame=a["frame"].astype(np.int64),
        u=u.astype(np.float64),
        v=v.astype(np.float64),
        agent_type=a["agent_type"],
        source=source,
        counts=counts,
        bad_lines=bad_lines,
    )


def sdd_video_path(root: str | Path, video: str) -> Path:
    """Path of `annotations.txt` for a video named `<scene>_<n>` (e.g. hyang_7 -> hyang/video7/annotations.txt)."""
    scene, sep, n = video.rpartition("_")
    if not sep or not scene or not n.isdigit():
        raise TrajkitError(f"video name {video!r} is not of the form <scene>_<number>, e.g. hyang_7")
    return Path(root) / scene / f"video{n}" / "annotations.txt"


def sdd_world_tracks(ann: SddAnnotations, transform: PixelToWorld, video: str, fps: float) -> dict[str, Any]:
    """World-frame tracks of one SDD video as columns (stages.TRACK_COLUMNS): t = frame / fps, (x, y) = H (u, v)."""
    if fps <= 0:
        raise TrajkitError(f"source_fps must be positive, got {fps}")
    x, y = transform.apply(ann.u, ann.v)
    n = len(x)
    zeros = np.zeros(n, np.int8)
    return {
        "dataset": pd.Categorical.from_codes(zeros, categories=["sdd"], validate=False),
        "scene": pd.Categorical.from_codes(zeros, categories=[video], validate=False),
        "agent_id": ann.track_id,
        "agent_type": pd.Categorical.from_codes(ann.agent_type, categories=list(AGENT_TYPES), validate=False),
        "controlled": np.zeros(n, bool),
        "t": ann.frame / fps,
        "x": x,
        "y": y,
    }


# --- the reader of `pipelines/sdd.toml` --------------------------------------------------------------------------


class SddReaderSettings(BaseModel):
    """The [reader] table of an SDD spec."""

    model_config = STRICT

    source_fps: float = Field(default=29.97, gt=0)
    on_bad_line: OnBadLine = "error"


@register_reader("sdd")
class SddReader(DatasetReader):
    """Stanford Drone Dataset: `<root>/<scene>/video<N>/annotations.txt` per video (scene name `<scene>_<N>`),
    pixel boxes -> world metres through the spec's [transform] (measured landmarks by default)."""

    dataset = "sdd"
    scene_word = "videos"
    sections = {"reader": SddReaderSettings, "transform": TransformSpec}
    options = ("on_bad_line",)

    def scenes(self, root: Path) -> list[str]:
        """Every `<scene>_<n>` under an SDD root that has an annotations.txt, sorted."""
        return sorted(f"{p.parent.parent.name}_{p.parent.name.removeprefix('video')}"
                      for p in Path(root).glob("*/video*/annotations.txt"))

    def scene_path(self, root: Path, scene: str) -> Path:
        return sdd_video_path(root, scene)

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        """Parse every video (on all cores: pyarrow and hashlib release the GIL), then pixels -> metres."""
        rs: SddReaderSettings = settings["reader"]
        resolver = TransformResolver(settings["transform"], root, spec_path.parent, str(spec_path))
        transforms = {v: resolver.get(v) for v in scenes}  # fail early, before parsing anything
        paths = {v: sdd_video_path(root, v) for v in scenes}
        with ThreadPoolExecutor(max_workers=min(len(scenes), os.cpu_count() or 1)) as pool:
            parsed = pool.map(lambda v: read_sdd_annotations(paths[v], on_bad_line=rs.on_bad_line, root=root), scenes)
            anns = list(progress(parsed, desc="SDD videos", total=len(scenes)))
        tracks, sources, counts, bad_lines = [], [], Counter(), Counter()
        for v, ann in zip(scenes, anns, strict=True):
            tracks.append(sdd_world_tracks(ann, transforms[v], v, rs.source_fps))
            sources.append({"scene": v, **ann.source.record()})
            counts.update(ann.counts)
            bad_lines.update(ann.bad_lines)
        meta = {
            "sources": sources,
            "transforms": {v: t.record() for v, t in transforms.items()},
            "reader": {"source_fps": rs.source_fps, **{k: counts[k] for k in ("lines", "generated_rows", "kept_rows",
                                                                             "reordered_rows")}},
            "dropped": {"lost_rows": counts["lost_rows"], "duplicate_rows": counts["duplicate_rows"],
                        "bad_lines": dict(bad_lines)},
        }
        return ReadResult(tracks=tracks, meta=meta)

    def summary(self, meta: dict[str, Any]) -> list[str]:
        lines = []
        for scene, rec in meta["transforms"].items():
            how = rec["method"] + (" (ESTIMATE)" if rec["estimate"] else "")
            extra = f", A/B spread {100 * rec['spread_rel']:.1f}%" if "spread_rel" in rec else ""
            extra += f", reprojection RMS {rec['reprojection_rms_m']:.3f} m" if "reprojection_rms_m" in rec else ""
            lines.append(f"  {scene}: {how}{extra}")
        d = meta["dropped"]
        lines.append(
            f"dropped: {d['lost_rows']} lost rows, {d['rows_in_frames_with_excluded_types']} rows in "
            f"{d['frames_with_excluded_types']} steps with excluded types, {sum(d['bad_lines'].values())} bad lines, "
            f"{len(d['missing_videos'])} missing videos"
        )
        return lines
