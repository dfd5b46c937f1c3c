"""ETH (BIWI walking pedestrians, Pellegrini et al., ICCV 2009) and UCY (crowds-by-example, Lerner et al., 2007):
pedestrians only, none controlled, in the world frame of the standard ETH/UCY trajectory benchmark.

Scenes are the folders `<root>/eth/<scene>/` and `<root>/ucy/<scene>/` (`seq_eth`, `seq_hotel`, `zara02`, ...,
and any other a user has: zara01, students03, ...); a name must be unique across the two. A scene folder is read
from ONE file, chosen in this order:

1. `annotation.vsp` (UCY splines, trajkit.datasets.ucy_vsp): pixels with (0, 0) at the frame centre, 25 fps video
   frames; people move linearly between control points, so each spline is sampled at the table's grid points
   (at every video frame where the grid step exceeds [stages] max_gap_s), then pixels -> world
   metres through the spec's `[transform]` (the shared trajkit.datasets.geometry code; the spec's matrices are
   fitted to the benchmark's own files by bench/fit_ucy_transform.py). t = frame / video_fps. The static obstacles
   some files hold after their splines (walls and cylinders, the UNIV scenes among them) go, through the same
   transform, to the table metadata's `static_map` (docs/format.md), for planning and collision metrics.
2. `obsmat.txt` (ETH): `frame id pos_x pos_z pos_y v_x v_z v_y`, world metres; x = pos_x, y = pos_y.
3. else the one other `.txt` of the folder (not `H.txt`, `info.txt`, `readme.txt`), in the benchmark's world
   format `frame id x y` (tab or space separated, metres), e.g. `students001.txt`.

The raw annotation comes first: where a folder holds both (zara03: `annotation.vsp` and `crowds_zara03.txt`), the
`.txt` is the benchmark's 2.5 Hz resampling of it (cut into 8 s pieces with new ids) and is not read.

Time of the annotation files (2. and 3.): they hold one annotation every `annotation_period_s` (0.4 s, ETH's
info.txt) of each person, on every `frame_step`-th video frame: 6 in seq_eth, 10 in seq_hotel and in the UCY
`.txt` files. The step is derived from the data (the gcd of the differences between a person's consecutive
frames, which must also be the most common one) unless the spec gives it per scene (then checked: every person's
frame differences a multiple of it). The video clock is t = frame / fps with fps = step / period; each annotation
is put on its nearest 0.4 s slot: t = floor((frame + step // 2) / step) * period, so every annotation lies on the
2.5 Hz grid and the table's rows are the annotations themselves. The rounding moves an annotation by under half
a step (at most 0.2 s), and by the same amount for all annotations on one phase (frame mod step); a person's
frames all share one phase (their differences are multiples of the step), so a person's own timing is unchanged.
seq_hotel's annotations are all on frames 1, 11, 21, ... (moved 0.04 s earlier); seq_eth's change phase (0, 5,
3) at gaps where nobody is annotated. The step, the phases and the largest shift are in the metadata.

Bad input: every malformed line is a BadLineError naming the file and line (there is no skip option: a broken
spline structure cannot be skipped safely); duplicate (id, frame) rows name both lines.
"""

from __future__ import annotations

import io
import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from pydantic import BaseModel, Field

from trajkit.core.config import STRICT
from trajkit.core.errors import BadLineError, TrajkitError
from trajkit.core.progress import progress
from trajkit.datasets import ucy_vsp
from trajkit.datasets.geometry import PixelToWorld, TransformResolver, TransformSpec
from trajkit.datasets.registry import DatasetReader, ReadResult, SourceFile, read_bytes, register_reader
from trajkit.table.schema import AGENT_TYPES
from trajkit.table.stages import StageSettings

GROUPS = ("eth", "ucy")
"""The folders under the root whose sub-folders are scenes."""
NOT_TRACKS = {"h.txt", "info.txt", "readme.txt", "obsmat.txt"}
"""`.txt` files of a scene folder that are not world-coordinate tracks (case-insensitive)."""
OBSMAT = ("frame", "id", "pos_x", "pos_z", "pos_y", "v_x", "v_z", "v_y")
WORLD_TXT = ("frame", "id", "x", "y")


class SceneSettings(BaseModel):
    """`[reader.scenes.<scene>]`: what one scene needs beyond the defaults."""

    model_config = STRICT

    frame_step: int | None = Field(default=None, gt=0)
    """Video frames between two annotations (obsmat / world .txt); derived from the data when unset."""
    annotation_period_s: float | None = Field(default=None, gt=0)
    video_fps: float | None = Field(default=None, gt=0)


class EthUcyReaderSettings(BaseModel):
    """The [reader] table of an ETH/UCY spec."""

    model_config = STRICT

    annotation_period_s: float = Field(default=0.4, gt=0)
    """Seconds between two annotations of an obsmat or world .txt file."""
    video_fps: float = Field(default=25.0, gt=0)
    """Rate of the video frames a vsp file counts."""
    scenes: dict[str, SceneSettings] = {}

    def of(self, scene: str) -> tuple[SceneSettings, float, float]:
        """The scene's own settings, its annotation period and its video rate."""
        s = self.scenes.get(scene, SceneSettings())
        return s, s.annotation_period_s or self.annotation_period_s, s.video_fps or self.video_fps


# --- whitespace-separated numeric files (obsmat.txt, the benchmark's .txt) ---------------------------------------


def _scan(raw: bytes, path: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Line-by-line parse naming the first bad line: values [n, k] and each row's line number. Blank lines are
    skipped; `frame` and `id` must be integers >= 0."""
    vals, lines = [], []
    for lineno, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), start=1):
        tok = line.split()
        if not tok:
            continue
        row = ucy_vsp.numeric_fields(path, lineno, tok, names)
        for name, s, f in zip(names, tok, row, strict=True):
            if name in ("frame", "id") and (f != int(f) or not 0 <= f < 2**31):
                raise BadLineError(path, lineno, f"{name} {s!r} is not an integer in 0 .. 2^31-1")
        vals.append(row)
        lines.append(lineno)
    if not vals:
        raise TrajkitError(f"{path}: empty file (expected lines of {' '.join(names)})")
    return np.asarray(vals, np.float64).reshape(-1, len(names)), np.asarray(lines, np.int64)


def read_numeric(raw: bytes, path: str, names: tuple[str, ...]) -> np.ndarray:
    """A whitespace-separated numeric file with the columns `names`: one pandas C parse when clean, else the line
    scan (which names the line at fault)."""
    first = re.match(rb"\s*([^\r\n]*)", raw)
    if first is not None and len(first.group(1).split()) == len(names):
        try:
            a = pd.read_csv(io.BytesIO(raw), sep=r"\s+", header=None, names=range(len(names) + 1), index_col=False,
                            dtype=np.float64, engine="c").to_numpy()
        except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
            a = None
        if a is not None and len(a) and np.isnan(a[:, -1]).all():
            a = a[:, :-1]
            ints = a[:, [names.index("frame"), names.index("id")]]
            if np.isfinite(a).all() and (ints == np.round(ints)).all() and (ints >= 0).all() and (ints < 2**31).all():
                return a
    return _scan(raw, path, names)[0]


# --- the scenes --------------------------------------------------------------------------------------------------


@dataclass
class Scene:
    """One scene read: world-frame samples (any order), the provenance of its file, its counts and clock."""

    agent_id: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    source: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)
    static_map: dict[str, Any] | None = None  # a vsp file's obstacles in metres (ucy_vsp.static_map)


def _clock(fo: np.ndarray, io_: np.ndarray, same: np.ndarray, d: np.ndarray, given: int | None, period: float,
           line_of: Any, path: str, scene: str) -> tuple[np.ndarray, dict[str, Any]]:
    """t of each annotation (see the module docstring) and the clock's record, for rows sorted by (id, frame):
    `same[i]` says rows i and i + 1 are one person's, `d` is their frame difference; `line_of(i)` gives the line of
    sorted row i (computed only for an error)."""
    dp = d[same]  # each person's frame differences

    def off_grid(step: int, why: str) -> BadLineError:
        j = int(np.flatnonzero(same)[np.flatnonzero(dp % step)[0]])
        return BadLineError(path, line_of(j + 1), f"id {int(io_[j + 1])}: frame {int(fo[j + 1])} is {int(d[j])} "
                                                  f"frames after its annotation at line {line_of(j)}, not a multiple "
                                                  f"of {why}")

    if given is None:
        if not len(dp):
            raise TrajkitError(f"{path}: nobody is annotated twice: the frame step cannot be derived from the data "
                               f"(set [reader.scenes.{scene}] frame_step)")
        steps, n = np.unique(dp, return_counts=True)
        step, common = int(np.gcd.reduce(steps)), int(steps[np.argmax(n)])
        if step != common:
            raise off_grid(common, f"the step of {common} frames between the other annotations (set "
                                   f"[reader.scenes.{scene}] frame_step if it is right)")
    else:
        step = given
        if (dp % step).any():
            raise off_grid(step, f"the spec's frame_step {step}")
    phase = fo % step
    if len(np.unique(phase)) > 1:  # slots are per phase: phases sharing a stretch of time would shift people apart
        spans = sorted((int(fo[phase == q].min()), int(fo[phase == q].max()), int(q)) for q in np.unique(phase))
        for (a0, a1, qa), (b0, b1, qb) in zip(spans, spans[1:], strict=False):
            if b0 <= a1:
                raise TrajkitError(f"{path}: annotations on frame phase {qa} (frames {a0}-{a1}) and phase {qb} "
                                   f"(frames {b0}-{b1}) overlap in time: their 0.4 s slots would not be one clock")
    k = (fo + step // 2) // step
    t = k / (1.0 / period)  # k / 2.5: bit for bit the grid's own times
    shift = np.abs(t - fo * (period / step))
    return t, {"frame_step": step, "frame_step_from": "data" if given is None else "spec (checked)",
               "annotation_period_s": period, "fps": step / period,
               "time": f"t = floor((frame + {step // 2}) / {step}) * {period:g} (frame / {step / period:g}, "
                       f"on its nearest {period:g} s slot)",
               "frame_phases": [int(p) for p in np.flatnonzero(np.bincount(fo % step, minlength=step))],
               "max_shift_s": round(float(shift.max()), 9)}


def _tracks(a: np.ndarray, raw: bytes, path: str, names: tuple[str, ...], xy: tuple[str, str],
            s: SceneSettings, period: float, scene: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                                  dict[str, Any]]:
    """An annotation file's rows as (id, t, x, y) sorted by id then frame, duplicates refused, and its clock."""
    frame, ids = a[:, names.index("frame")].astype(np.int64), a[:, names.index("id")].astype(np.int64)
    order = np.lexsort((frame, ids))
    fo, io_ = frame[order], ids[order]
    same = io_[1:] == io_[:-1]
    d = fo[1:] - fo[:-1]
    cache: dict[str, np.ndarray] = {}

    def line_of(i: int) -> int:
        """The line of sorted row i."""
        if "l" not in cache:
            cache["l"] = _scan(raw, path, names)[1]
        return int(cache["l"][order[i]])

    dup = np.flatnonzero(same & (d == 0))
    if len(dup):
        first, again = sorted((line_of(int(dup[0])), line_of(int(dup[0]) + 1)))
        i = int(dup[0])
        raise BadLineError(path, again, f"duplicate row for id {io_[i]} frame {fo[i]} (first at line {first})")
    t, clock = _clock(fo, io_, same, d, s.frame_step, period, line_of, path, scene)
    x, y = a[order, names.index(xy[0])], a[order, names.index(xy[1])]
    frames = np.sort(frame) if (frame[1:] < frame[:-1]).any() else frame
    return io_, t, x, y, {**clock, "frames": int(1 + np.count_nonzero(frames[1:] != frames[:-1])),
                          "agents": int(1 + np.count_nonzero(~same))}


def read_scene(scene: str, path: Path, root: Path, rs: EthUcyReaderSettings, transform: PixelToWorld | None,
               grid: tuple[float, float] | None = None) -> Scene:
    """One scene from its file (the kind by its name, see the module docstring). `grid` = (hz, max_gap_s) of the
    table: splines are then sampled at the grid's points only (the same positions, see ucy_vsp.sample_grid),
    unless its step is longer than max_gap_s (the stages would cut every track there): then at every video
    frame."""
    raw = read_bytes(path)
    source = SourceFile.of(path, raw, root).record()
    s, period, fps = rs.of(scene)
    p = str(path)
    if path.name == "annotation.vsp":
        if transform is None:
            raise TrajkitError(f"{p}: a UCY spline file needs a pixel -> world transform ([transform] in the spec)")
        sp = ucy_vsp.parse_vsp(raw, p)
        if sp.n_splines == 0:
            raise TrajkitError(f"{p}: no splines")
        on_grid = grid is not None and 1.0 / grid[0] <= grid[1]
        if on_grid:
            hz = grid[0]  # type: ignore[index]

            def sample(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
                ids, k, x, y = ucy_vsp.sample_grid(sp, fps / hz, u, v)
                return ids, k / hz, x, y
            sampled = f"at the {hz:g} Hz grid's points, video frames k * {fps / hz:g}"
        else:
            def sample(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
                ids, frame, x, y = ucy_vsp.densify(sp, u, v)
                return ids, frame / fps, x, y
            sampled = "at every video frame"
        m = transform.matrix
        if m[2, 0] == 0.0 and m[2, 1] == 0.0:  # affine: map the control points, then interpolate in metres
            ids, t, x, y = sample(*transform.apply(sp.u, sp.v))
        else:  # a homography bends straight lines' timing: interpolate in pixels, as the format says
            ids, t, u, v = sample(sp.u, sp.v)
            x, y = transform.apply(u, v)
        info = {"format": "vsp", "lines": sp.lines, "splines": sp.n_splines, "control_points": len(sp),
                "video_fps": fps, "time": f"t = frame / {fps:g}", "sampled": sampled}
        smap = None
        if sp.obstacles is not None:
            smap = ucy_vsp.static_map(sp.obstacles, transform)
            info.update(line_obstacles=len(smap["lines"]), cylinder_obstacles=len(smap["cylinders"]))
        return Scene(ids, t, x, y, {**source, "format": "vsp"}, {**info, "agents": sp.n_splines, "samples": len(ids)},
                     smap)
    kind, names, xy = ("obsmat", OBSMAT, ("pos_x", "pos_y")) if path.name == "obsmat.txt" else \
        ("world_txt", WORLD_TXT, ("x", "y"))
    a = read_numeric(raw, p, names)
    ids, t, x, y, clock = _tracks(a, raw, p, names, xy, s, period, scene)
    info = {"format": kind, "lines": len(a), **clock, "samples": len(ids)}
    return Scene(ids, t, x, y, {**source, "format": kind}, info)


_DATASET = pd.CategoricalDtype(["eth_ucy"])
_TYPES = pd.CategoricalDtype(list(AGENT_TYPES))
_PEDESTRIAN = AGENT_TYPES.index("pedestrian")


def scene_tracks(sc: Scene, scene: str) -> dict[str, Any]:
    """A scene as stage columns (stages.TRACK_COLUMNS): pedestrians, none controlled."""
    n = len(sc.t)
    zeros = np.zeros(n, np.int8)
    return {
        "dataset": pd.Categorical.from_codes(zeros, dtype=_DATASET, validate=False),
        "scene": pd.Categorical.from_codes(zeros, categories=pd.Index([scene], dtype=object), validate=False),
        "agent_id": np.asarray(sc.agent_id, np.int64),
        "agent_type": pd.Categorical.from_codes(np.full(n, _PEDESTRIAN, np.int8), dtype=_TYPES, validate=False),
        "controlled": np.zeros(n, bool),
        "t": np.asarray(sc.t, np.float64),
        "x": np.asarray(sc.x, np.float64),
        "y": np.asarray(sc.y, np.float64),
    }


def scene_file(folder: Path) -> Path | None:
    """The file a scene folder is read from (vsp, then obsmat, then its one world .txt); None when it has none."""
    for name in ("annotation.vsp", "obsmat.txt"):
        if (folder / name).is_file():
            return folder / name
    txt = sorted(p for p in folder.glob("*.txt") if p.is_file() and p.name.lower() not in NOT_TRACKS)
    if len(txt) > 1:
        raise TrajkitError(f"{folder} holds several world-coordinate .txt files ({', '.join(p.name for p in txt)}) "
                           "and no annotation.vsp or obsmat.txt: keep one per scene folder")
    return txt[0] if txt else None


def scene_files(root: Path) -> dict[str, Path]:
    """Every scene under `root` -> its file, sorted by scene name."""
    out: dict[str, Path] = {}
    for group in GROUPS:
        base = Path(root) / group
        for folder in sorted(p for p in base.glob("*") if p.is_dir()) if base.is_dir() else []:
            f = scene_file(folder)
            if f is None:
                continue
            if folder.name in out:
                raise TrajkitError(f"scene {folder.name} is in both {out[folder.name].parent} and {folder}")
            out[folder.name] = f
    return dict(sorted(out.items()))


IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


@register_reader("eth_ucy")
class EthUcyReader(DatasetReader):
    """ETH and UCY scenes from `<root>/eth/<scene>/` and `<root>/ucy/<scene>/`."""

    dataset = "eth_ucy"
    sections = {"reader": EthUcyReaderSettings, "transform": TransformSpec}
    takes_stages = True  # splines are sampled at the table's grid

    def scenes(self, root: Path) -> list[str]:
        return list(scene_files(root))

    def scene_path(self, root: Path, scene: str) -> Path:
        if not scene or scene in (".", "..") or "/" in scene or "\\" in scene:
            raise TrajkitError(f"scene name {scene!r} is not a scene folder's name (e.g. seq_eth, zara02)")
        for group in GROUPS:
            folder = Path(root) / group / scene
            if folder.is_dir() and (f := scene_file(folder)) is not None:
                return f
        return Path(root) / "{eth,ucy}" / scene  # not a file: select_scenes reports it missing

    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path,
             stages: StageSettings | None = None) -> ReadResult:
        """Parse the scenes on all cores (pandas' parser and hashlib release the GIL), in scene order; UCY splines
        are sampled at the grid of `stages` when given (see read_scene)."""
        root = Path(root)
        rs: EthUcyReaderSettings = settings["reader"]
        spec: TransformSpec = settings["transform"]
        files = {s: self.scene_path(root, s) for s in scenes}
        pixel = [s for s in scenes if files[s].name == "annotation.vsp"]
        if pixel and not spec.model_fields_set:
            raise TrajkitError(f"{spec_path}: UCY scene(s) {', '.join(pixel)} are in pixels, and the spec has no "
                               "[transform] (a 3x3 matrix, a matrix file or correspondences)")
        resolver = TransformResolver(spec, root, spec_path.parent, str(spec_path))
        transforms = {s: resolver.get(s) for s in pixel}  # fail early, before parsing anything
        grid = None if stages is None else (stages.hz, stages.max_gap_s)

        def one(scene: str) -> Scene:
            try:
                return read_scene(scene, files[scene], root, rs, transforms.get(scene), grid)
            except BadLineError:
                raise  # already names the file and line
            except TrajkitError as e:
                raise TrajkitError(f"eth_ucy scene {scene}: {e}") from None

        # The biggest files first, so that the cores finish together; the results are kept in scene order.
        big_first = sorted(scenes, key=lambda s: -files[s].stat().st_size)
        with ThreadPoolExecutor(max_workers=min(len(scenes), os.cpu_count() or 1) or 1) as pool:
            done = dict(zip(big_first, progress(pool.map(one, big_first), desc="ETH/UCY scenes", total=len(scenes)),
                            strict=True))
        read = [done[s] for s in scenes]
        tracks, sources, per_scene, records, static = [], [], {}, {}, {}
        totals = dict.fromkeys(("lines", "splines", "control_points", "samples"), 0)
        for scene, sc in zip(scenes, read, strict=True):
            tracks.append(scene_tracks(sc, scene))
            sources.append({"scene": scene, **sc.source, "rows": sc.info["lines"]})
            per_scene[scene] = sc.info
            if sc.static_map is not None:
                static[scene] = sc.static_map
            for k in totals:
                totals[k] += int(sc.info.get(k, 0))
            records[scene] = transforms[scene].record() if scene in transforms else {
                "matrix": IDENTITY, "method": "world", "estimate": False,
                "source": f"{sc.source['path']} is in world metres"
                          + (" (x = pos_x, y = pos_y)" if sc.info["format"] == "obsmat" else "")}
        meta = {
            "sources": sources,
            "transforms": records,
            "reader": {"annotation_period_s": rs.annotation_period_s, "video_fps": rs.video_fps, **totals,
                       "scenes": per_scene},
            "dropped": {},
            **({"static_map": static} if static else {}),  # only where a file has obstacles: old tables' bytes
        }
        return ReadResult(tracks=tracks, meta=meta)

    def summary(self, meta: dict[str, Any]) -> list[str]:
        lines = []
        for scene, info in meta["reader"]["scenes"].items():
            rec = meta["transforms"][scene]
            how = f"{info['format']}, {info['time']}, {info['agents']} people, {info['samples']} samples"
            how += f", sampled {info['sampled']}" if "sampled" in info else ""
            if "line_obstacles" in info:
                how += f", static map of {info['line_obstacles']} lines and {info['cylinder_obstacles']} cylinders"
            if rec["method"] != "world":
                how += f", pixels -> metres by {rec['method']}"
                fit = (rec.get("provenance") or {}).get("fit_rms_m")
                how += f" (fit RMS {fit * 1e3:.2f} mm)" if isinstance(fit, float) else ""
            lines.append(f"  {scene}: {how}, {meta['rows_by_scene'].get(scene, 0)} rows")
        return lines
