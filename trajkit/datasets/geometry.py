"""Pixel -> world transforms: one type (a 3x3 homography) however it was obtained.

Three sources, as the SDD pipeline needs: a landmark-distance table in the `H_SDD.txt` format (two measured
distances per video give metres per pixel), a CSV of pixel<->world landmark correspondences fitted with
cv2.findHomography (RANSAC), or a 3x3 matrix (a file, or written in the spec as `matrix = [[...], ...]`, as the
ETH/UCY spec does). A spec may attach a `provenance` table (how the matrix was obtained), recorded with it in the
table metadata. World frame: x right, y up, metres; image v grows downwards, so scale-only transforms flip the
sign of y.
"""

from __future__ import annotations

import csv
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, model_validator

from trajkit.core.config import STRICT, parse
from trajkit.core.errors import TrajkitError


@dataclass(frozen=True)
class PixelToWorld:
    """A 3x3 homography mapping pixel (u, v) to world (x, y) metres, with a record of how it was obtained."""

    matrix: np.ndarray
    method: str
    source: str
    details: dict[str, Any] = field(default_factory=dict)
    estimate: bool = False

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=np.float64)
        if m.shape != (3, 3) or not np.isfinite(m).all():
            raise TrajkitError(f"{self.source}: a pixel->world transform must be a finite 3x3 matrix")
        if abs(np.linalg.det(m)) < 1e-15:
            raise TrajkitError(f"{self.source}: the 3x3 pixel->world matrix is singular")
        object.__setattr__(self, "matrix", m)

    def apply(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map pixel coordinate arrays to world metres (vectorised; exact for affine matrices)."""
        m = self.matrix
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if m[2, 0] == 0.0 and m[2, 1] == 0.0:
            w = m[2, 2]
            return (m[0, 0] * u + m[0, 1] * v + m[0, 2]) / w, (m[1, 0] * u + m[1, 1] * v + m[1, 2]) / w
        pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
        out = cv2.perspectiveTransform(pts, m).reshape(-1, 2)
        return out[:, 0], out[:, 1]

    def scale_at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Metres per pixel at pixels (u, v): sqrt|det J| of the map's Jacobian there, so that a small pixel disc
        of radius r covers the area of a world disc of radius r * scale (for sizes such as a cylinder's radius)."""
        m = self.matrix
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        w = m[2, 0] * u + m[2, 1] * v + m[2, 2]
        x, y = self.apply(u, v)
        det = ((m[0, 0] - x * m[2, 0]) * (m[1, 1] - y * m[2, 1]) - (m[0, 1] - x * m[2, 1]) * (m[1, 0] - y * m[2, 0]))
        return np.sqrt(np.abs(det)) / np.abs(w)

    def record(self) -> dict[str, Any]:
        """JSON-able description for the table metadata."""
        return {
            "matrix": [[float(x) for x in row] for row in self.matrix],
            "method": self.method,
            "source": self.source,
            "estimate": self.estimate,
            **self.details,
        }


def from_scale(
    metres_per_pixel: float, method: str, source: str, estimate: bool = False, **details: Any
) -> PixelToWorld:
    """A pure scale transform (x = s u, y = -s v): what a metres-per-pixel ratio of a nadir camera gives."""
    if not np.isfinite(metres_per_pixel) or metres_per_pixel <= 0:
        raise TrajkitError(f"{source}: metres per pixel must be positive, got {metres_per_pixel}")
    s = float(metres_per_pixel)
    return PixelToWorld(np.diag([s, -s, 1.0]), method=method, source=source, details=details, estimate=estimate)


@dataclass(frozen=True)
class LandmarkPair:
    """One measured landmark distance: real metres and the pixel offset between the two landmarks."""

    version: str
    metres: float
    pixel_x: float
    pixel_y: float
    line: int


def read_landmark_table(path: str | Path) -> dict[str, list[LandmarkPair]]:
    """Parse an `H_SDD.txt`-style tab-separated landmark table into {"hyang_7": [A, B], ...}."""
    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: landmark table not found")
    with path.open(newline="") as f:
        rows = list(csv.reader(f, delimiter="\t"))
    if not rows:
        raise TrajkitError(f"{path}: landmark table is empty")
    header = [h.strip() for h in rows[0]]
    need = ["File", "Version", "Meters", "Pixel X", "Pixel Y"]
    missing = [h for h in need if h not in header]
    if missing:
        raise TrajkitError(f"{path}:1: landmark table header lacks column(s) {missing}")
    idx = {h: header.index(h) for h in need}
    out: dict[str, list[LandmarkPair]] = {}
    for lineno, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise TrajkitError(f"{path}:{lineno}: expected {len(header)} tab-separated fields, got {len(row)}")
        video = Path(row[idx["File"]].strip()).stem
        try:
            pair = LandmarkPair(
                version=row[idx["Version"]].strip(),
                metres=float(row[idx["Meters"]]),
                pixel_x=float(row[idx["Pixel X"]]),
                pixel_y=float(row[idx["Pixel Y"]]),
                line=lineno,
            )
        except ValueError:
            raise TrajkitError(f"{path}:{lineno}: non-numeric Meters / Pixel X / Pixel Y field") from None
        out.setdefault(video, []).append(pair)
    return out


def from_landmark_distances(video: str, pairs: list[LandmarkPair], source: str) -> PixelToWorld:
    """Metres per pixel from measured landmark distances (averaged over A and B), recording their spread."""
    if not pairs:
        raise TrajkitError(f"{source}: no landmarks for video {video}")
    ratios = []
    for p in pairs:
        px = float(np.hypot(p.pixel_x, p.pixel_y))
        if px <= 0 or p.metres <= 0:
            raise TrajkitError(
                f"{source}:{p.line}: degenerate landmark {video} {p.version}: "
                f"{p.metres} m over {px} px (zero distance)"
            )
        ratios.append(p.metres / px)
    r = np.asarray(ratios)
    scale = float(r.mean())
    spread = float((r.max() - r.min()) / scale)
    return from_scale(
        scale,
        method="landmark_distances",
        source=source,
        video=video,
        scale_m_per_px=scale,
        per_landmark=[float(x) for x in r],
        landmarks=[p.version for p in pairs],
        spread_rel=spread,
    )


def from_correspondences(
    path: str | Path, max_reproj_error_m: float = 0.25, ransac_threshold_m: float = 0.2
) -> PixelToWorld:
    """Fit a homography to a CSV of >= 4 landmark correspondences (columns u, v, x, y) with RANSAC.

    Refuses collinear or too few points, and a fit whose RMS reprojection error (metres) exceeds the threshold.
    """
    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: correspondence file not found")
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64)
    except ValueError as e:
        raise TrajkitError(f"{path}: cannot parse correspondences ({e})") from None
    names = data.dtype.names or ()
    missing = [c for c in ("u", "v", "x", "y") if c not in names]
    if missing:
        raise TrajkitError(f"{path}:1: correspondence CSV needs columns u,v,x,y; missing {missing}")
    data = np.atleast_1d(data)
    px = np.column_stack([data["u"], data["v"]])
    world = np.column_stack([data["x"], data["y"]])
    bad = ~np.isfinite(px).all(1) | ~np.isfinite(world).all(1)
    if bad.any():
        raise TrajkitError(f"{path}:{int(np.flatnonzero(bad)[0]) + 2}: non-numeric correspondence")
    if len(px) < 4:
        raise TrajkitError(f"{path}: a homography needs at least 4 correspondences, got {len(px)}")
    for pts, what in ((px, "pixel"), (world, "world")):
        sv = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
        if sv[0] == 0 or sv[1] / sv[0] < 1e-6:
            raise TrajkitError(f"{path}: the {what} landmarks are collinear (or coincide): no homography")
    H, inliers = cv2.findHomography(px, world, cv2.RANSAC, ransac_threshold_m)
    if H is None:
        raise TrajkitError(f"{path}: cv2.findHomography found no homography for these landmarks")
    proj = cv2.perspectiveTransform(px.reshape(-1, 1, 2), H).reshape(-1, 2)
    err = np.linalg.norm(proj - world, axis=1)
    rms = float(np.sqrt(np.mean(err**2)))
    if rms > max_reproj_error_m:
        raise TrajkitError(
            f"{path}: homography reprojection error {rms:.3f} m (RMS over {len(px)} landmarks) exceeds "
            f"{max_reproj_error_m} m; check the landmarks"
        )
    return PixelToWorld(
        H,
        method="correspondences",
        source=str(path),
        details={
            "reprojection_rms_m": rms,
            "reprojection_max_m": float(err.max()),
            "n_landmarks": int(len(px)),
            "n_inliers": int(inliers.sum()) if inliers is not None else int(len(px)),
        },
    )


def from_matrix_file(path: str | Path) -> PixelToWorld:
    """Read a given 3x3 pixel->world matrix (whitespace or comma separated)."""
    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: matrix file not found")
    text = path.read_text().replace(",", " ")
    try:
        m = np.array([[float(x) for x in line.split()] for line in text.splitlines() if line.strip()])
    except ValueError:
        raise TrajkitError(f"{path}: matrix file holds a non-numeric entry") from None
    if m.shape != (3, 3):
        raise TrajkitError(f"{path}: expected a 3x3 matrix, got shape {m.shape}")
    return PixelToWorld(m, method="matrix", source=str(path))


def from_matrix(matrix: list[list[float]], source: str) -> PixelToWorld:
    """A 3x3 pixel->world matrix given in a spec (`source` names where)."""
    try:
        m = np.array(matrix, dtype=np.float64)
    except ValueError:
        raise TrajkitError(f"{source}: expected a 3x3 matrix (three rows of three numbers)") from None
    if m.shape != (3, 3):
        raise TrajkitError(f"{source}: expected a 3x3 matrix, got shape {m.shape}")
    return PixelToWorld(m, method="matrix", source=source)


def read_scale_yaml(path: str | Path) -> dict[str, dict[str, float]]:
    """Parse an `estimated_scales.yaml` fallback ({scene: {videoN: {scale, certainty}}}) into {"hyang_7": {...}}."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: scale file not found")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise TrajkitError(f"{path}: not valid YAML ({e})") from None
    out: dict[str, dict[str, float]] = {}
    for scene, videos in doc.items():
        for vid, rec in (videos or {}).items():
            n = str(vid).removeprefix("video")
            if isinstance(rec, dict) and "scale" in rec:
                out[f"{scene}_{n}"] = {"scale": float(rec["scale"]), "certainty": float(rec.get("certainty", 0))}
    return out


# --- the [transform] table of a pipeline spec --------------------------------------------------------------------

TRANSFORM_METHODS = ("landmarks", "correspondences", "matrix")


class TransformMethod(BaseModel):
    """How one video's pixel -> world transform is found: measured landmark distances (with an optional estimated
    fallback), a correspondence CSV (RANSAC homography), or a 3x3 matrix (a file `path`, or `matrix` itself).
    `provenance` (free-form: how the matrix was obtained) is recorded with the transform."""

    model_config = STRICT

    method: Literal["landmarks", "correspondences", "matrix"] = "landmarks"
    landmarks: str = "H_SDD.txt"
    fallback: str | None = None
    path: str | None = None
    matrix: list[list[float]] | None = None
    provenance: dict[str, Any] | None = None
    max_reproj_error_m: float = 0.25
    ransac_threshold_m: float = 0.2

    @model_validator(mode="after")
    def _needs_path(self) -> TransformMethod:
        if self.matrix is not None and self.method != "matrix":
            raise ValueError(f"'matrix' is for method = 'matrix', not {self.method!r}")
        if self.method == "matrix" and (self.path is None) == (self.matrix is None):
            raise ValueError("method = 'matrix' needs 'path' (a matrix file) or 'matrix' (the 3x3 matrix), not both")
        if self.method == "correspondences" and not self.path:
            raise ValueError("method = 'correspondences' needs 'path' (the correspondences file)")
        return self


class TransformOverride(BaseModel):
    """Per-video keys that replace the spec's [transform] defaults (unset keys keep them)."""

    model_config = STRICT

    method: Literal["landmarks", "correspondences", "matrix"] | None = None
    landmarks: str | None = None
    fallback: str | None = None
    path: str | None = None
    matrix: list[list[float]] | None = None
    provenance: dict[str, Any] | None = None
    max_reproj_error_m: float | None = None
    ransac_threshold_m: float | None = None


class TransformSpec(TransformMethod):
    """The [transform] table: defaults for every video, and `[transform.overrides.<video>]` tables."""

    overrides: dict[str, TransformOverride] = {}


@dataclass
class TransformResolver:
    """Finds the pixel->world transform of each video from a spec's typed [transform] table."""

    spec: TransformSpec
    root: Path
    spec_dir: Path
    source: str = "spec"

    def __post_init__(self) -> None:
        self._landmarks: dict[str, dict[str, list[LandmarkPair]]] = {}
        self._fallback: dict[str, dict[str, dict[str, float]]] = {}

    def _resolve_path(self, p: str) -> Path:
        """Paths in a spec are relative to the dataset root, else to the spec's folder. Each look-up is declared
        (the `trajkit.datasets.probe` audit event, trajkit.datasets.partials): a file appearing under the root
        changes what is read."""
        cand = Path(p)
        if cand.is_absolute():
            return cand
        for base in (self.root, self.spec_dir):
            sys.audit("trajkit.datasets.probe", str(base / cand))
            if (base / cand).exists():
                return base / cand
        return self.root / cand

    def method(self, video: str) -> TransformMethod:
        """The transform settings of `video`: the defaults with its override applied (checked as a whole)."""
        over = self.spec.overrides.get(video)
        if over is None:
            return self.spec
        base = self.spec.model_dump(exclude={"overrides"})
        given = over.model_dump(exclude_none=True)
        if "path" in given or "matrix" in given:  # a per-video matrix or file replaces the default one
            base.pop("matrix"), base.pop("path"), base.pop("provenance")
        merged = {**base, **given}
        return parse(TransformMethod, merged, self.source, f"transform.overrides.{video}")

    def get(self, video: str) -> PixelToWorld:
        """The transform for `video`; a video with no landmarks is an error unless the spec names a fallback."""
        m = self.method(video)
        t = self._get(video, m)
        return replace(t, details={**t.details, "provenance": m.provenance}) if m.provenance is not None else t

    def _get(self, video: str, m: TransformMethod) -> PixelToWorld:
        if m.method == "landmarks":
            if m.landmarks not in self._landmarks:
                self._landmarks[m.landmarks] = read_landmark_table(self._resolve_path(m.landmarks))
            pairs = self._landmarks[m.landmarks].get(video)
            if pairs:
                return from_landmark_distances(video, pairs, source=m.landmarks)
            if m.fallback:
                return self._from_fallback(video, m.fallback)
            raise TrajkitError(
                f"no measured landmarks for video {video} in {m.landmarks} "
                "(name a fallback in the spec's [transform] to use an estimate instead)"
            )
        if m.matrix is not None:
            over = self.spec.overrides.get(video)
            table = f"transform.overrides.{video}" if over is not None and over.matrix is not None else "transform"
            t = from_matrix(m.matrix, f"{self.source}: [{table}] matrix")  # an error names the spec file
            return replace(t, source=f"the spec's [{table}] matrix")  # the record is the same from any install
        assert m.path is not None  # checked by TransformMethod
        if m.method == "correspondences":
            return from_correspondences(self._resolve_path(m.path), max_reproj_error_m=m.max_reproj_error_m,
                                        ransac_threshold_m=m.ransac_threshold_m)
        return from_matrix_file(self._resolve_path(m.path))

    def _from_fallback(self, video: str, path: str) -> PixelToWorld:
        if path not in self._fallback:
            self._fallback[path] = read_scale_yaml(self._resolve_path(path))
        rec = self._fallback[path].get(video)
        if rec is None:
            raise TrajkitError(f"no measured landmarks and no fallback scale for video {video} (in {path})")
        return from_scale(rec["scale"], method="fallback_scale", source=path, estimate=True,
                          certainty=rec["certainty"], scale_m_per_px=rec["scale"])
