"""Fit the pixel -> world transforms of the UCY scenes to the standard ETH/UCY benchmark's own world files, and print
the `[transform.overrides.<scene>]` tables of pipelines/eth_ucy.toml (this is how its matrices were obtained).

For each scene with a reference file (students01: `students001.txt`, zara03: `crowds_zara03.txt`, `frame id x y`
in metres, every 10th 25 fps frame) the scene's `annotation.vsp` is parsed and densified by the reader's own code
(trajkit.datasets.ucy_vsp), and each reference track is matched to the spline it comes from: candidates are the
splines whose frame span covers at least half of the track's frames; a first affine fit uses the tracks with one
candidate only (where there are too few of those, as in the crowded students01, the i-th spline is taken as
reference id i), then every track takes the candidate nearest under the current fit and the fit is redone until the
matching stops changing. (crowds_zara03.txt cuts people into 8 s pieces with new ids, so ids cannot be matched by
number.) The fit is least-squares affine over every matched sample inside its spline's span (reference samples
outside it, which the benchmark extrapolates up to 5 frames beyond a spline's first and last control points, are
left out and counted); cv2.findHomography (least squares, no RANSAC) is fitted too, for comparison: it does no
better.

    python bench/fit_ucy_transform.py [--root DIR]     # DIR: the eth_ucy folder (default: $TRAJKIT_DATA/eth_ucy)
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from trajkit.core.settings import data_root
from trajkit.datasets import ucy_vsp
from trajkit.datasets.eth_ucy import WORLD_TXT, read_numeric

REFERENCES = {"students01": "students001.txt", "zara03": "crowds_zara03.txt"}
"""The UCY scenes with a benchmark world file beside their annotation.vsp."""


@dataclass
class Fit:
    """One scene's fitted affine pixel -> world matrix and how well it fits."""

    scene: str
    matrix: np.ndarray
    rms_m: float
    max_m: float
    homography_rms_m: float
    samples: int
    outside_span: int
    tracks: int
    files: list[str]

    def provenance(self) -> dict[str, Any]:
        return {"fitted_from": self.files, "fit": "least-squares affine, bench/fit_ucy_transform.py",
                "fit_rms_m": round(self.rms_m, 6), "fit_max_m": round(self.max_m, 6), "fit_samples": self.samples,
                "reference_tracks": self.tracks}


def _affine(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Least-squares affine map of pixels `p` [n, 2] to world `w` [n, 2], as a 3x3 matrix."""
    a = np.c_[p, np.ones(len(p))]
    m = np.linalg.lstsq(a, w, rcond=None)[0].T
    return np.vstack([m, [0.0, 0.0, 1.0]])


def _err(m: np.ndarray, p: np.ndarray, w: np.ndarray) -> np.ndarray:
    q = cv2.perspectiveTransform(p.reshape(-1, 1, 2).astype(np.float64), m).reshape(-1, 2)
    return np.linalg.norm(q - w, axis=1)


def fit_scene(root: Path, scene: str, ref_name: str) -> Fit:
    """Match the reference tracks of `scene` to its splines and fit the transform (see the module docstring)."""
    vsp, ref = root / "ucy" / scene / "annotation.vsp", root / "ucy" / scene / ref_name
    ids, frame, u, v = ucy_vsp.densify(ucy_vsp.parse_vsp(vsp.read_bytes(), str(vsp)))
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    f0, f1 = frame[starts], frame[np.r_[starts[1:], len(ids)] - 1]
    a = read_numeric(ref.read_bytes(), str(ref), WORLD_TXT)
    tracks = []  # (frames, world [n, 2]) per reference id
    for i in np.unique(a[:, 1]):
        r = a[a[:, 1] == i]
        r = r[np.argsort(r[:, 0])]
        tracks.append((r[:, 0].astype(np.int64), r[:, 2:4]))

    def at(s: int, fr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Spline s's pixels at the frames it covers, and which frames those are."""
        inside = (fr >= f0[s]) & (fr <= f1[s])
        j = starts[s] + (fr[inside] - f0[s])
        return np.c_[u[j], v[j]], inside

    cands = [[s for s in range(len(starts)) if ((fr >= f0[s]) & (fr <= f1[s])).mean() >= 0.5] for fr, _ in tracks]

    def pairs(choice: list[int | None]) -> tuple[np.ndarray, np.ndarray, int]:
        ps, ws, outside = [], [], 0
        for (fr, w), s in zip(tracks, choice, strict=True):
            if s is None:
                continue
            p, inside = at(s, fr)
            ps.append(p), ws.append(w[inside])
            outside += int((~inside).sum())
        return np.concatenate(ps), np.concatenate(ws), outside

    choice: list[int | None] = [c[0] if len(c) == 1 else None for c in cands]
    if sum(c is not None for c in choice) < 3:  # crowded: start from the ids instead (id i = the i-th spline)
        choice = [int(i) - 1 if int(i) - 1 in c else None for i, c in zip(np.unique(a[:, 1]), cands, strict=True)]
    if sum(c is not None for c in choice) < 3:
        raise SystemExit(f"{scene}: fewer than 3 reference tracks to start the fit from")
    m = _affine(*pairs(choice)[:2])
    for _ in range(20):
        new: list[int | None] = []
        for (fr, w), c in zip(tracks, cands, strict=True):
            best = min(((float(_err(m, p, w[inside]).mean()), s) for s in c for p, inside in [at(s, fr)]),
                       default=(np.inf, None))
            new.append(best[1])
        if new == choice:
            break
        choice = new
        m = _affine(*pairs(choice)[:2])
    p, w, outside = pairs(choice)
    e = _err(m, p, w)
    h, _ = cv2.findHomography(p, w, 0)
    return Fit(scene=scene, matrix=m, rms_m=float(np.sqrt(np.mean(e**2))), max_m=float(e.max()),
               homography_rms_m=float(np.sqrt(np.mean(_err(h, p, w) ** 2))), samples=len(p), outside_span=outside,
               tracks=sum(c is not None for c in choice),
               files=[f"ucy/{scene}/annotation.vsp", f"ucy/{scene}/{ref_name}"])


def toml_matrix(m: np.ndarray) -> str:
    """A 3x3 matrix as a TOML array, 10 significant digits."""
    rows = ", ".join("[" + ", ".join(f"{float(x):.10g}" for x in row) + "]" for row in m)
    return f"[{rows}]"


def toml_value(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=None, help="the eth_ucy folder (default: $TRAJKIT_DATA/eth_ucy)")
    args = ap.parse_args()
    root = args.root or ((data_root() or Path("/nonexistent")) / "eth_ucy")
    if not (root / "ucy").is_dir():
        print(f"no UCY data under {root}: nothing to fit")
        return
    for scene, ref in REFERENCES.items():
        if not (root / "ucy" / scene / ref).is_file():
            print(f"# {scene}: no {ref}, skipped")
            continue
        f = fit_scene(root, scene, ref)
        print(f"# {scene}: {f.tracks} reference tracks, {f.samples} samples, {f.outside_span} reference samples "
              f"outside their spline's span left out; affine RMS {f.rms_m * 1e3:.2f} mm (max {f.max_m * 1e3:.2f} mm),"
              f" homography RMS {f.homography_rms_m * 1e3:.2f} mm")
        print(f"[transform.overrides.{scene}]\nmatrix = {toml_matrix(f.matrix)}")
        prov = ", ".join(f"{k} = {toml_value(v)}" for k, v in f.provenance().items())
        print(f"provenance = {{ {prov} }}\n")


if __name__ == "__main__":
    main()
