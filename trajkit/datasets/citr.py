"""CITR (Yang et al., IV 2019): controlled experiments of pedestrians and a golf cart at Ohio State, drone video at
29.97 fps, in metres: `<root>/trajectories_filtered/<scenario>/<clip>_traj_{ped,veh}_filtered.csv`
(trajkit.datasets.vci). Scenarios `vci_*` have the cart (the controlled agent); `p2p_*` have none, so their clips
are scenes without a controlled agent. Scenes are the clips (names are unique across scenarios)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.datasets import vci
from trajkit.datasets.registry import DatasetReader, ReadResult, register_reader


@register_reader("citr")
class CitrReader(DatasetReader):
    """CITR clips from the scenario folders under `<root>/trajectories_filtered/`."""

    dataset = "citr"
    sections = {"reader": vci.VciReaderSettings}

    def _folders(self, root: Path) -> dict[str, Path]:
        """Clip name -> its scenario folder."""
        out: dict[str, Path] = {}
        for folder in sorted(p for p in (Path(root) / "trajectories_filtered").glob("*") if p.is_dir()):
            for clip in vci.clips_in(folder):
                if clip in out:
                    raise TrajkitError(f"CITR clip {clip} is in both {out[clip]} and {folder}")
                out[clip] = folder
        return out

    def scenes(self, root: Path) -> list[str]:
        return sorted(self._folders(root))

    def scene_path(self, root: Path, scene: str) -> Path:
        folder = self._folders(root).get(scene, Path(root) / "trajectories_filtered" / "(no scenario)")
        return folder / f"{scene}_traj_ped_filtered.csv"

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        folders = self._folders(root)
        tracks, meta = vci.read_clips("citr", Path(root), scenes, folders.__getitem__, settings["reader"].source_fps)
        return ReadResult(tracks=tracks, meta=meta)
