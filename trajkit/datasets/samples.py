"""Small generated datasets in the raw formats (SDD annotations + landmark table), for the demo and the tests.

Agents move on straight lines at known pixel velocities, so a test can check world-frame displacements exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trajkit.core.io import write_text_atomic

SDD_LANDMARK_HEADER = "\t".join(
    ["File", "Dataset", "Nr", "Version", "Feet", "Inch", "Meters", "Pixel X", "Pixel Y", "Pixel Dist", "Average",
     "Diff", "Ratio"]
)


@dataclass(frozen=True)
class SyntheticAgent:
    """One generated SDD track: start pixel, pixel velocity per frame, frame span and label."""

    track_id: int
    label: str
    u0: float
    v0: float
    du: float
    dv: float
    first: int
    last: int


def synthetic_sdd_agents(n_agents: int = 12, n_frames: int = 900, seed: int = 0,
                         cart_frames: tuple[int, int] | None = (300, 360)) -> list[SyntheticAgent]:
    """Straight-line pedestrians, bikers and a skater (plus a cart seen in `cart_frames`), seeded."""
    rng = np.random.default_rng(seed)
    labels = ["Pedestrian"] * 3 + ["Biker", "Skater"]
    agents = []
    for i in range(n_agents):
        label = labels[i % len(labels)]
        speed = {"Pedestrian": 0.7, "Biker": 2.5, "Skater": 1.6}[label]  # pixels per frame
        ang = rng.uniform(0, 2 * np.pi)
        first = int(rng.integers(0, n_frames // 3))
        last = int(min(n_frames - 1, first + rng.integers(n_frames // 3, n_frames)))
        agents.append(SyntheticAgent(i, label, float(rng.uniform(200, 1200)), float(rng.uniform(200, 1000)),
                                     float(speed * np.cos(ang)), float(speed * np.sin(ang)), first, last))
    if cart_frames is not None:
        agents.append(SyntheticAgent(n_agents, "Cart", 100.0, 500.0, 3.0, 0.0, cart_frames[0], cart_frames[1]))
    return agents


def sdd_annotation_lines(agents: list[SyntheticAgent], box: float = 20.0, lost_tail: int = 5) -> list[str]:
    """SDD `annotations.txt` lines for `agents`; the last `lost_tail` frames of each track are marked lost."""
    lines = []
    for a in agents:
        for f in range(a.first, a.last + 1 + lost_tail):
            u = a.u0 + a.du * (f - a.first)
            v = a.v0 + a.dv * (f - a.first)
            lost = int(f > a.last)
            gen = int(f % 5 != 0)
            lines.append(
                f"{a.track_id} {u - box / 2:.0f} {v - box / 2:.0f} {u + box / 2:.0f} {v + box / 2:.0f} "
                f"{f} {lost} 0 {gen} \"{a.label}\""
            )
    return lines


def write_synthetic_sdd(root: str | Path, videos: dict[str, float] | None = None, n_agents: int = 12,
                        n_frames: int = 900, seed: int = 0) -> Path:
    """Write an SDD-format tree under `root`: <scene>/video<N>/annotations.txt and H_SDD.txt; return `root`.

    `videos` maps a video name (e.g. "hyang_7") to its metres-per-pixel scale; the landmark table gets two
    measured distances (A and B) per video that average to that scale.
    """
    root = Path(root)
    videos = videos or {"synth_0": 0.035, "synth_1": 0.045}
    rows = [SDD_LANDMARK_HEADER]
    for i, (video, scale) in enumerate(sorted(videos.items())):
        scene, _, n = video.rpartition("_")
        agents = synthetic_sdd_agents(n_agents, n_frames, seed=seed + i)
        d = root / scene / f"video{n}"
        d.mkdir(parents=True, exist_ok=True)
        write_text_atomic(d / "annotations.txt", "\n".join(sdd_annotation_lines(agents)) + "\n")
        for version, px in (("A", 200.0), ("B", 202.0)):
            # Choose metres so that A and B give scale*(1 -/+ 0.5%) -> mean exactly `scale`.
            ratio = scale * (0.995 if version == "A" else 1.005)
            metres = ratio * px
            rows.append(f"{video}.jpg\t{scene}\t{n}\t{version}\t0\t0\t{metres:.10f}\t{px:.0f}\t0\t{px:.1f}\t0\t0\t"
                        f"{ratio:.10f}")
    write_text_atomic(root / "H_SDD.txt", "\n".join(rows) + "\n")
    return root
