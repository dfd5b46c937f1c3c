"""Uncertainty of a claim (issue 22, item 6): a 95 % interval of a mean over several training seeds and the scenes
scored, by a two-level bootstrap. Each replicate draws the seeds with replacement and, within each drawn seed, that
seed's scenes with replacement (scenes, not targets, are the independent units: the targets of one scene share its
crowd); the statistic is the mean over the drawn seeds of each one's mean over its drawn scenes' records. The
interval is the replicates' percentile range. For a paired comparison (the same targets under two settings) pass the
per-record differences: an interval that holds 0 means "not measurably apart"."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """A mean over seeds with its bootstrap interval [lo, hi] at `level`, and the seed and scene counts it rests on."""

    mean: float
    lo: float
    hi: float
    seeds: int
    scenes: int
    level: float = 0.95

    def holds(self, value: float = 0.0) -> bool:
        """Whether `value` lies inside the interval (for a difference: the two settings are not measurably apart)."""
        return self.lo <= value <= self.hi

    def text(self, fmt: str = "{:.3f}") -> str:
        """'mean [lo, hi]'."""
        return f"{fmt.format(self.mean)} [{fmt.format(self.lo)}, {fmt.format(self.hi)}]"


def seed_scene_interval(values: Sequence[np.ndarray], scenes: Sequence[np.ndarray], n_boot: int = 2000,
                        level: float = 0.95, seed: int = 0) -> Interval:
    """The mean of `values` (one array of per-record values per training seed, NaNs dropped) over seeds, with the
    two-level bootstrap interval (module docstring); `scenes` labels each record's scene. Seeded: the same inputs
    give the same interval."""
    if len(values) != len(scenes) or not values:
        raise ValueError("seed_scene_interval: one array of values and one of scene labels per seed")
    sums, counts = [], []
    for v, s in zip(values, scenes, strict=True):
        v, s = np.asarray(v, np.float64), np.asarray(s)
        ok = np.isfinite(v)
        if not ok.any():
            raise ValueError("seed_scene_interval: a seed without a finite value")
        codes, inv = np.unique(s[ok], return_inverse=True)
        sums.append(np.bincount(inv, weights=v[ok], minlength=len(codes)))
        counts.append(np.bincount(inv, minlength=len(codes)).astype(np.float64))
    per_seed = np.array([s.sum() / c.sum() for s, c in zip(sums, counts, strict=True)])
    rng = np.random.default_rng(seed)
    n_seeds = len(sums)
    boot = np.zeros(n_boot)
    for i, si in enumerate(rng.integers(0, n_seeds, (n_boot, n_seeds))):
        tot = 0.0
        for k in si:
            pick = rng.integers(0, len(sums[k]), len(sums[k]))
            tot += sums[k][pick].sum() / max(counts[k][pick].sum(), 1.0)
        boot[i] = tot / n_seeds
    a = (1.0 - level) / 2
    lo, hi = np.quantile(boot, [a, 1.0 - a])
    return Interval(mean=float(per_seed.mean()), lo=float(lo), hi=float(hi), seeds=n_seeds,
                    scenes=int(max(len(s) for s in sums)), level=level)
