"""Declarative dataset pipelines: a TOML spec in pipelines/ names the reader, the pixel->world transforms and
the shared stage settings; `run_pipeline` turns raw files into one validated canonical Parquet table.
"""

from __future__ import annotations

import copy
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.core.io import ensure_writable_dir, read_toml
from trajkit.core.progress import progress
from trajkit.datasets import geometry
from trajkit.datasets.geometry import PixelToWorld
from trajkit.datasets.sdd import OnBadLine, read_sdd_annotations, sdd_video_path, sdd_world_tracks
from trajkit.table.schema import TrackTable, write_table
from trajkit.table.stages import StageSettings, build_table, concat_tracks

TRANSFORM_METHODS = ("landmarks", "correspondences", "matrix")


def load_spec(path: str | Path) -> dict[str, Any]:
    """Read a pipeline spec (TOML) and check its sections; errors name the file and the key."""
    path = Path(path)
    spec = read_toml(path, "pipeline spec")
    for section in ("pipeline", "stages"):
        if section not in spec:
            raise TrajkitError(f"{path}: missing [{section}] section")
    for key in ("name", "reader"):
        if key not in spec["pipeline"]:
            raise TrajkitError(f"{path}: [pipeline] lacks '{key}'")
    try:
        StageSettings(**spec["stages"]).check()
    except TypeError as e:
        raise TrajkitError(f"{path}: [stages] has an unknown key ({e})") from None
    except TrajkitError as e:
        raise TrajkitError(f"{path}: [stages]: {e}") from None
    spec["_path"] = str(path)
    return spec


@dataclass
class TransformResolver:
    """Finds the pixel->world transform of each video from the spec's [transform] section (and overrides)."""

    section: dict[str, Any]
    root: Path
    spec_dir: Path

    def __post_init__(self) -> None:
        self._landmarks: dict[str, list[geometry.LandmarkPair]] | None = None
        self._fallback: dict[str, dict[str, float]] | None = None

    def _resolve_path(self, p: str) -> Path:
        """Paths in a spec are relative to the dataset root, else to the spec's folder."""
        cand = Path(p)
        if cand.is_absolute():
            return cand
        for base in (self.root, self.spec_dir):
            if (base / cand).exists():
                return base / cand
        return self.root / cand

    def _method(self, video: str) -> dict[str, Any]:
        over = self.section.get("overrides", {}).get(video)
        return {**{k: v for k, v in self.section.items() if k != "overrides"}, **(over or {})}

    def get(self, video: str) -> PixelToWorld:
        """The transform for `video`; a video with no landmarks is an error unless the spec names a fallback."""
        m = self._method(video)
        method = m.get("method", "landmarks")
        if method == "landmarks":
            if self._landmarks is None:
                self._landmarks = geometry.read_landmark_table(self._resolve_path(m.get("landmarks", "H_SDD.txt")))
            pairs = self._landmarks.get(video)
            if pairs:
                src = str(m.get("landmarks", "H_SDD.txt"))
                return geometry.from_landmark_distances(video, pairs, source=src)
            if m.get("fallback"):
                return self._from_fallback(video, m["fallback"])
            raise TrajkitError(
                f"no measured landmarks for video {video} in {m.get('landmarks', 'H_SDD.txt')} "
                "(name a fallback in the spec's [transform] to use an estimate instead)"
            )
        if method == "correspondences":
            return geometry.from_correspondences(
                self._resolve_path(m["path"]),
                max_reproj_error_m=float(m.get("max_reproj_error_m", 0.25)),
                ransac_threshold_m=float(m.get("ransac_threshold_m", 0.2)),
            )
        if method == "matrix":
            return geometry.from_matrix_file(self._resolve_path(m["path"]))
        raise TrajkitError(f"unknown transform method {method!r} for {video}; known: {', '.join(TRANSFORM_METHODS)}")

    def _from_fallback(self, video: str, path: str) -> PixelToWorld:
        if self._fallback is None:
            self._fallback = geometry.read_scale_yaml(self._resolve_path(path))
        rec = self._fallback.get(video)
        if rec is None:
            raise TrajkitError(f"no measured landmarks and no fallback scale for video {video} (in {path})")
        return geometry.from_scale(
            rec["scale"], method="fallback_scale", source=path, estimate=True, certainty=rec["certainty"],
            scale_m_per_px=rec["scale"],
        )


def discover_sdd_videos(root: str | Path) -> list[str]:
    """Every `<scene>_<n>` under an SDD root that has an annotations.txt, sorted."""
    found = [f"{p.parent.parent.name}_{p.parent.name.removeprefix('video')}"
             for p in Path(root).glob("*/video*/annotations.txt")]
    return sorted(found)


def run_pipeline(*args: Any, **kwargs: Any) -> Path:
    """`run_pipeline_table`, returning only the path of the table written."""
    return run_pipeline_table(*args, **kwargs)[0]


def run_pipeline_table(
    spec_path: str | Path,
    root: str | Path,
    out_dir: str | Path,
    videos: list[str] | None = None,
    skip_missing: bool = False,
    on_bad_line: OnBadLine | None = None,
) -> tuple[Path, TrackTable]:
    """Run the spec's pipeline on the raw data under `root`; write `<out_dir>/<name>.parquet` atomically and
    return its path and the table (so callers need not read it back)."""
    spec = load_spec(spec_path)
    reader = spec["pipeline"]["reader"]
    if reader != "sdd":
        raise TrajkitError(f"{spec_path}: `trajkit run` handles reader 'sdd'; got {reader!r} (see `trajkit --help`)")
    root = Path(root)
    if not root.is_dir():
        raise TrajkitError(f"dataset root {root} is not a folder")
    out_dir = ensure_writable_dir(out_dir)
    rspec = spec.get("reader", {})
    fps = float(rspec.get("source_fps", 29.97))
    on_bad = on_bad_line or rspec.get("on_bad_line", "error")
    if on_bad not in ("error", "skip"):
        raise TrajkitError(f"on_bad_line must be 'error' or 'skip', got {on_bad!r}")
    videos = list(videos) if videos else list(spec["pipeline"].get("videos", []))
    if videos == ["all"]:
        videos = discover_sdd_videos(root)
    if not videos:
        raise TrajkitError(f"{spec_path}: no videos to process ([pipeline] videos, or --videos)")

    paths = {v: sdd_video_path(root, v) for v in videos}
    missing = [v for v, p in paths.items() if not p.is_file()]
    if missing and not skip_missing:
        listed = "\n  ".join(str(paths[v]) for v in missing)
        raise TrajkitError(f"{len(missing)} listed video(s) missing (use --skip-missing to skip them):\n  {listed}")
    present = [v for v in videos if v not in missing]
    if not present:
        raise TrajkitError("none of the listed videos is present")

    resolver = TransformResolver(spec.get("transform", {}), root, Path(spec_path).parent)
    transforms = {v: resolver.get(v) for v in present}  # fail early, before parsing anything

    frames = []
    sources, counts, bad_lines = [], {}, {}
    # Parse videos on all cores (pyarrow and hashlib release the GIL); results come back in list order.
    with ThreadPoolExecutor(max_workers=min(len(present), os.cpu_count() or 1)) as pool:
        parsed = pool.map(lambda v: read_sdd_annotations(paths[v], on_bad_line=on_bad, root=root), present)
        anns = list(progress(parsed, desc="SDD videos", total=len(present)))
    for v, ann in zip(present, anns, strict=True):
        frames.append(sdd_world_tracks(ann, transforms[v], v, fps))
        sources.append({"scene": v, **ann.source.record()})
        for k, n in ann.counts.items():
            counts[k] = counts.get(k, 0) + n
        for k, n in ann.bad_lines.items():
            bad_lines[k] = bad_lines.get(k, 0) + n

    public_spec = copy.deepcopy({k: v for k, v in spec.items() if not k.startswith("_")})
    public_spec["pipeline"]["videos"] = videos
    public_spec.setdefault("reader", {})["on_bad_line"] = on_bad
    meta: dict[str, Any] = {
        "dataset": "sdd",
        "pipeline": {"name": spec["pipeline"]["name"], "spec_file": str(spec_path), "spec": public_spec},
        "sources": sources,
        "transforms": {v: t.record() for v, t in transforms.items()},
        "reader": {"source_fps": fps, **{k: counts[k] for k in ("lines", "generated_rows", "kept_rows",
                                                                "reordered_rows")}},
        "dropped": {
            "lost_rows": counts["lost_rows"],
            "duplicate_rows": counts["duplicate_rows"],
            "bad_lines": bad_lines,
            "missing_videos": missing,
        },
    }
    table = build_table(concat_tracks(frames), StageSettings(**spec["stages"]), meta)
    return write_table(table, out_dir / f"{spec['pipeline']['name']}.parquet"), table
