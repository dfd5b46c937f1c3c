"""DUT (Yang et al., IV 2019): pedestrians and cars in two crowded spaces of the Dalian University of Technology
campus (a crosswalk without signals, `intersection_NN`, and a shared space, `roundabout_NN`), drone video at 23.98
fps. The car is the controlled agent. Scenes are the clips.

`[reader] source = "filtered"` (default): `<root>/trajectories_filtered/<clip>_traj_{ped,veh}_filtered.csv`, already
metres (trajkit.datasets.vci). `source = "raw"`: the tracker output `<root>/trajectories/<clip>_traj_ped.csv`
(`id,x,y,frame,label`) and `<clip>_traj_veh.csv` (`id,x_c,y_c,<corner points>,frame,label`; the centre is read), in
PIXELS of the stabilised 1920x1080 frame: metres = pixels / r, with r from `<root>/ratios/<clip>_ratio_pixel2meter.txt`
(despite the name, pixels per metre: 155.5 px / 28.008 = 5.552 m, the filtered x of the same person). Same axes as
the filtered files (x = pixel column / r, y = pixel row / r, no flip): raw and filtered positions of the same
person at the same frame agree to 0.015-0.02 m median on every shared clip. The ratio and its file's hash are
recorded in the table's `transforms` metadata.

Scene names come from `trajectories_filtered/` where that folder exists (so raw and filtered tables cover the same
clips), else from `trajectories/` (the readers' scene listing sees the root, not the [reader] table)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.datasets import vci
from trajkit.datasets.registry import DatasetReader, ReadResult, SourceFile, read_bytes, register_reader

FILTERED, RAW = "trajectories_filtered", "trajectories"
RAW_COLUMNS = {"ped": ("id", "frame", "x", "y"), "veh": ("id", "frame", "x_c", "y_c")}
"""The id, frame and position columns of a raw file by kind (found by the header: their order differs)."""


def _ratio(root: Path, clip: str) -> tuple[float | None, dict[str, Any] | None, str | None]:
    """The pixels per metre of a raw clip, its `transforms` record, or the problem with its ratio file."""
    path = root / "ratios" / f"{clip}_ratio_pixel2meter.txt"
    if not path.is_file():
        return None, None, f"no ratio file {path} (raw DUT positions are pixels: metres = pixels / its ratio)"
    try:
        raw = read_bytes(path)
        r = float(raw.decode("utf-8", errors="replace").strip())
    except TrajkitError as e:
        return None, None, str(e)
    except ValueError:
        return None, None, f"{path}: not one number (pixels per metre), got {raw[:40]!r}"
    if not (np.isfinite(r) and r > 0):
        return None, None, f"{path}: pixels per metre must be a positive number, got {r}"
    src = SourceFile.of(path, raw, root)
    return r, {"method": "pixels / ratio", "pixels_per_metre": r, "file": src.path, "sha256": src.sha256}, None


def raw_plan(root: Path, clip: str) -> vci.ClipPlan:
    """The raw files of a DUT clip, positions divided by its ratio."""
    r, rec, error = _ratio(root, clip)
    paths = {k: root / RAW / f"{clip}_traj_{k}.csv" for k in vci.KINDS}
    ped, veh = ([vci.VciFile(paths[k], k, RAW_COLUMNS[k], pixels_per_metre=r)] if paths[k].is_file() else []
                for k in vci.KINDS)
    return vci.plan_clip(clip, ped, veh, paths["ped"], transform=rec, error=error if ped else None)


@register_reader("dut")
class DutReader(DatasetReader):
    """DUT clips from `<root>/trajectories_filtered/` (or, with `source = "raw"`, `<root>/trajectories/`)."""

    dataset = "dut"
    sections = {"reader": vci.VciReaderSettings}

    def scenes(self, root: Path) -> list[str]:
        if (Path(root) / FILTERED).is_dir():
            return vci.clips_in(Path(root) / FILTERED)
        return vci.clips_in(Path(root) / RAW, "_traj_ped.csv")

    def scene_path(self, root: Path, scene: str) -> Path:
        if (Path(root) / FILTERED).is_dir() or not (Path(root) / RAW).is_dir():
            return Path(root) / FILTERED / f"{scene}_traj_ped_filtered.csv"
        return Path(root) / RAW / f"{scene}_traj_ped.csv"

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        rs: vci.VciReaderSettings = settings["reader"]
        root = Path(root)
        if rs.source == "raw":
            plans = [raw_plan(root, s) for s in scenes]
        else:
            plans = [vci.filtered_plan(root / FILTERED, s) for s in scenes]
        tracks, meta = vci.read_clips("dut", root, plans, rs.source_fps, rs.source)
        return ReadResult(tracks=tracks, meta=meta)
