"""DUT (Yang et al., IV 2019): pedestrians and cars in two crowded spaces of the Dalian University of Technology
campus (a crosswalk without signals, `intersection_NN`, and a shared space, `roundabout_NN`), drone video at 23.98
fps, already in metres: `<root>/trajectories_filtered/<clip>_traj_{ped,veh}_filtered.csv` (trajkit.datasets.vci).
The car is the controlled agent. Scenes are the clips."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trajkit.datasets import vci
from trajkit.datasets.registry import DatasetReader, ReadResult, register_reader


@register_reader("dut")
class DutReader(DatasetReader):
    """DUT clips from `<root>/trajectories_filtered/`."""

    dataset = "dut"
    sections = {"reader": vci.VciReaderSettings}

    def scenes(self, root: Path) -> list[str]:
        return vci.clips_in(Path(root) / "trajectories_filtered")

    def scene_path(self, root: Path, scene: str) -> Path:
        return Path(root) / "trajectories_filtered" / f"{scene}_traj_ped_filtered.csv"

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        tracks, meta = vci.read_clips("dut", Path(root), scenes, lambda s: Path(root) / "trajectories_filtered",
                                      settings["reader"].source_fps)
        return ReadResult(tracks=tracks, meta=meta)
