"""The two-level (seeds, scenes) bootstrap interval of trajkit.eval.intervals."""

from __future__ import annotations

import numpy as np
import pytest

from trajkit.eval.intervals import seed_scene_interval


def _seeds(shift: float, n_seeds: int = 3, n_scenes: int = 12, per: int = 20, seed_sd: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    vals, scenes = [], []
    for _ in range(n_seeds):
        offset = rng.normal(0, seed_sd)
        scene_mean = rng.normal(shift + offset, 0.2, n_scenes)
        vals.append(np.repeat(scene_mean, per) + rng.normal(0, 0.05, n_scenes * per))
        scenes.append(np.repeat([f"s{i}" for i in range(n_scenes)], per))
    return vals, scenes


def test_interval_covers_the_mean_and_is_seeded():
    iv = seed_scene_interval(*_seeds(1.0))
    assert iv.lo < iv.mean < iv.hi and iv.holds(1.0) and not iv.holds(0.0)
    assert iv.seeds == 3 and iv.scenes == 12
    assert seed_scene_interval(*_seeds(1.0)) == iv
    # a mean is the mean over seeds of each seed's mean over its records
    vals, _ = _seeds(1.0)
    assert iv.mean == pytest.approx(np.mean([v.mean() for v in vals]))


def test_zero_difference_is_not_measurably_apart():
    assert seed_scene_interval(*_seeds(0.0)).holds(0.0)


def test_seed_spread_widens_the_interval():
    tight = seed_scene_interval(*_seeds(1.0, seed_sd=0.0, seed=1))
    wide = seed_scene_interval(*_seeds(1.0, seed_sd=0.5, seed=1))
    assert wide.hi - wide.lo > 2 * (tight.hi - tight.lo)


def test_nan_records_are_dropped_and_bad_input_refused():
    vals, scenes = _seeds(1.0)
    vals[0] = vals[0].copy()
    vals[0][:5] = np.nan
    assert np.isfinite(seed_scene_interval(vals, scenes).mean)
    with pytest.raises(ValueError):
        seed_scene_interval(vals, scenes[:2])
    with pytest.raises(ValueError):
        seed_scene_interval([np.full(3, np.nan)], [np.array(["a", "b", "c"])])


def test_seeds_share_the_scene_draw():
    """Seeds scored on the same scenes: k identical seeds give one seed's interval (the scene variance is not divided
    by the number of seeds, as independent scene draws per seed would)."""
    vals, scenes = _seeds(1.0, n_seeds=1)
    one = seed_scene_interval(vals, scenes)
    three = seed_scene_interval(vals * 3, scenes * 3)
    assert (three.lo, three.mean, three.hi) == pytest.approx((one.lo, one.mean, one.hi))
