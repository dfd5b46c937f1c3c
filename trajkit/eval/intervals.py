"""Uncertainty of a claim (issue 22, item 6): a 95 % interval of a mean over several training seeds and the scenes
scored, by a two-level bootstrap. The seeds are scored on the same test scenes (a crossed design), so each
replicate draws the scenes once with replacement, the same draw for every seed (scenes, not targets, are the
independent units: the targets of one scene share its crowd), and the seeds with replacement; the statistic is the
mean over the drawn seeds of each one's mean over the drawn scenes' records. The interval is the replicates'
percentile range. With 3 seeds the seed part of a percentile interval is coarse (it undercovers when the seeds
disagree): read it as the spread the seeds and scenes show, not as an exact 95 %. For a paired comparison (the same
targets under two settings) pass the per-record differences: an interval that holds 0 means "not measurably
apart".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real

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
    two-level bootstrap interval (module docstring); `scenes` labels each record's scene (the same labels across
    seeds name the same scene). Seeded: the same inputs give the same interval, and k identical seeds give the
    interval of one."""
    if len(values) != len(scenes) or not values:
        raise ValueError("seed_scene_interval: one array of values and one of scene labels per seed")
    vals, labels = [], []
    for v, s in zip(values, scenes, strict=True):
        v, s = np.asarray(v, np.float64), np.asarray(s)
        ok = np.isfinite(v)
        if not ok.any():
            raise ValueError("seed_scene_interval: a seed without a finite value")
        vals.append(v[ok])
        labels.append(s[ok])
    names = np.unique(np.concatenate(labels))
    sums = np.zeros((len(vals), len(names)))
    counts = np.zeros((len(vals), len(names)))
    for k, (v, s) in enumerate(zip(vals, labels, strict=True)):
        code = np.searchsorted(names, s)
        sums[k] = np.bincount(code, weights=v, minlength=len(names))
        counts[k] = np.bincount(code, minlength=len(names))
    per_seed = sums.sum(axis=1) / counts.sum(axis=1)
    rng = np.random.default_rng(seed)
    scene_draw = rng.integers(0, len(names), (n_boot, len(names)))  # shared by the seeds (crossed design)
    seed_draw = rng.integers(0, len(vals), (n_boot, len(vals)))
    s_tot = np.stack([sums[:, d].sum(axis=1) for d in scene_draw])  # [n_boot, seeds]
    c_tot = np.stack([counts[:, d].sum(axis=1) for d in scene_draw])
    with np.errstate(invalid="ignore", divide="ignore"):
        per = s_tot / c_tot  # a seed without records in a draw's scenes: NaN, left out of that replicate
    boot = np.nanmean(np.take_along_axis(per, seed_draw, axis=1), axis=1)
    a = (1.0 - level) / 2
    lo, hi = np.nanquantile(boot, [a, 1.0 - a])
    return Interval(mean=float(per_seed.mean()), lo=float(lo), hi=float(hi), seeds=len(vals), scenes=len(names),
                    level=level)


def t_interval(values: Sequence[float], level: float = 0.95) -> Interval:
    """The mean of `values` (one per training seed, e.g. each seed's test ADE, or a paired per-seed difference) with
    its Student t interval, mean +- t(n - 1) s / sqrt(n): the seeds are the only replicate (scenes = 0). Needs 2 or
    more values, all finite."""
    from scipy import stats

    v = np.asarray(values, np.float64)
    if v.ndim != 1 or len(v) < 2 or not np.isfinite(v).all():
        raise ValueError("t_interval: 2 or more finite values, one per seed")
    mean = float(v.mean())
    half = float(stats.t.ppf(0.5 + level / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return Interval(mean=mean, lo=mean - half, hi=mean + half, seeds=len(v), scenes=0, level=level)


def seed_interval(values: Sequence[object], level: float = 0.95) -> Interval | None:
    """A per-seed figure over the seeds whose value is a finite number (a missing or NaN one left out): the t
    interval of 2 or more (`t_interval`), the value alone for one (an Interval with lo = hi = mean, seeds = 1),
    None for none."""
    vals = [float(v) for v in values if isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(v)]
    if len(vals) >= 2:
        return t_interval(vals, level)
    return Interval(vals[0], vals[0], vals[0], seeds=1, scenes=0, level=level) if vals else None
