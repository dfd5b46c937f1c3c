"""CITR (Yang et al., IV 2019): controlled experiments of pedestrians and a golf cart at Ohio State, drone video at
29.97 fps, in metres. Scenarios `vci_*` have the cart (the controlled agent); `p2p_*` have none, so their clips are
scenes without a controlled agent. Scenes are the clips (names are unique across scenarios).

`[reader] source = "filtered"` (default): `<root>/trajectories_filtered/<scenario>/<clip>_traj_{ped,veh}_filtered.csv`
(trajkit.datasets.vci). `source = "raw"`: the tracker output, one file per agent,
`<root>/trajectories/<scenario>/<clip>/p<N>.csv` (`frame,id,x,y,type`) and `v<N>.csv` (`frame,id,x_c,y_c,x_1,y_1,
x_2,y_2,type`: the centre P_c is read, not the markers), already metres (they match the filtered positions to
0.015 m median); every row of `p<N>.csv` must carry id N. Scene names come from `trajectories_filtered/` where that
folder exists (so raw and filtered tables cover the same clips), else from the clip folders of `trajectories/`."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError
from trajkit.datasets import vci
from trajkit.datasets.registry import DatasetReader, ReadResult, register_reader

FILTERED, RAW = "trajectories_filtered", "trajectories"
RAW_COLUMNS = {"ped": ("id", "frame", "x", "y"), "veh": ("id", "frame", "x_c", "y_c")}
"""The id, frame and position columns of a raw file by kind (found by the header: their order differs)."""
RAW_FILE = re.compile(r"^([pv])(\d+)\.csv$")
RAW_TRANSFORM = {"method": "identity", "note": "raw CITR positions are metres (they match trajectories_filtered)"}


def _index(folders: list[tuple[str, Path]]) -> dict[str, Path]:
    """Clip name -> its folder, refusing a name in two scenarios."""
    out: dict[str, Path] = {}
    for clip, folder in folders:
        if clip in out:
            raise TrajkitError(f"CITR clip {clip} is in both {out[clip]} and {folder}")
        out[clip] = folder
    return out


def _filtered_folders(root: Path) -> dict[str, Path]:
    """Clip name -> its scenario folder of filtered files."""
    scenarios = sorted(p for p in (Path(root) / FILTERED).glob("*") if p.is_dir())
    return _index([(clip, folder) for folder in scenarios for clip in vci.clips_in(folder)])


def _raw_folders(root: Path) -> dict[str, Path]:
    """Clip name -> its folder of raw per-agent files (`trajectories/<scenario>/<clip>/`)."""
    clips = sorted(p for p in (Path(root) / RAW).glob("*/*") if p.is_dir())
    return _index([(p.name, p) for p in clips])


def raw_plan(folder: Path, clip: str) -> vci.ClipPlan:
    """The per-agent raw files of a CITR clip, by kind and then agent id."""
    found = sorted((m.group(1), int(m.group(2)), p) for p in folder.glob("*.csv") if (m := RAW_FILE.match(p.name)))
    files = {k: [vci.VciFile(p, k, RAW_COLUMNS[k], agent=n) for kind, n, p in found if kind == k[0]]
             for k in vci.KINDS}
    return vci.plan_clip(clip, files["ped"], files["veh"], folder / "p<N>.csv", transform=dict(RAW_TRANSFORM))


@register_reader("citr")
class CitrReader(DatasetReader):
    """CITR clips from the scenario folders under `<root>/trajectories_filtered/` (or, with `source = "raw"`,
    the clip folders under `<root>/trajectories/`)."""

    dataset = "citr"
    sections = {"reader": vci.VciReaderSettings}

    def _listing(self, root: Path) -> bool:
        """True when scenes are listed from the filtered files."""
        return (Path(root) / FILTERED).is_dir() or not (Path(root) / RAW).is_dir()

    def scenes(self, root: Path) -> list[str]:
        if self._listing(root):
            return sorted(_filtered_folders(root))
        return sorted(c for c, f in _raw_folders(root).items() if any(p.stat().st_size for p in f.glob("p*.csv")))

    def scene_path(self, root: Path, scene: str) -> Path:
        if self._listing(root):
            folder = _filtered_folders(root).get(scene, Path(root) / FILTERED / "(no scenario)")
            return folder / f"{scene}_traj_ped_filtered.csv"
        folder = _raw_folders(root).get(scene, Path(root) / RAW / "(no scenario)" / scene)
        return min(folder.glob("p*.csv"), default=folder / "p1.csv")

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        rs: vci.VciReaderSettings = settings["reader"]
        root = Path(root)
        if rs.source == "raw":
            folders = _raw_folders(root)
            missing = Path(root) / RAW / "(no scenario)"
            plans = [raw_plan(folders.get(s, missing / s), s) for s in scenes]
        else:
            folders = _filtered_folders(root)
            plans = [vci.filtered_plan(folders[s], s) for s in scenes]
        tracks, meta = vci.read_clips("citr", root, plans, rs.source_fps, rs.source)
        return ReadResult(tracks=tracks, meta=meta)
