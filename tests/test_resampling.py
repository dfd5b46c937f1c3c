"""15 Hz resampling: exact decimation for 30 fps, exact interpolation of linear motion, gaps, no extrapolation."""

import numpy as np
import pandas as pd
import pytest

from trajkit.core.errors import TrajkitError
from trajkit.table.resampling import resample_arrays, resample_tracks


def _tracks(frames, fps, agent=0, scene="s"):
    f = np.asarray(frames)
    return pd.DataFrame({"scene": scene, "agent_id": agent, "t": f / fps, "x": f * 0.1 + 0.01 * f**2, "y": -f * 0.2})


def test_30_to_15_hz_is_every_other_frame():
    src = _tracks(np.arange(3, 301), 30.0)
    out, stats = resample_tracks(src, hz=15.0)
    even = src[src["t"].mul(30).round().astype(int) % 2 == 0]
    assert out["frame"].tolist() == (even["t"] * 15).round().astype(int).tolist()
    np.testing.assert_array_equal(out["x"].to_numpy(), even["x"].to_numpy())
    np.testing.assert_array_equal(out["y"].to_numpy(), even["y"].to_numpy())
    assert stats.splits_at_gaps == 0 and stats.segments == 1


def test_linear_motion_is_interpolated_exactly_at_29_97():
    f = np.arange(0, 600)
    src = pd.DataFrame({"scene": "s", "agent_id": 1, "t": f / 29.97, "x": 2.0 + 1.5 * f / 29.97, "y": 0.5 * f / 29.97})
    out, _ = resample_tracks(src, hz=15.0)
    np.testing.assert_allclose(out["x"], 2.0 + 1.5 * out["t"], atol=1e-9)
    np.testing.assert_allclose(out["y"], 0.5 * out["t"], atol=1e-9)
    assert out["t"].iloc[-1] <= src["t"].iloc[-1] + 1e-12  # never extrapolated past the last sample
    assert out["t"].iloc[0] >= src["t"].iloc[0] - 1e-12


def test_gap_longer_than_max_gap_splits_and_is_not_bridged():
    frames = np.r_[np.arange(0, 60), np.arange(120, 180)]  # a 2 s hole at 30 fps
    out, stats = resample_tracks(_tracks(frames, 30.0), hz=15.0, max_gap_s=0.5)
    assert stats.splits_at_gaps == 1 and stats.segments == 2
    t = out["t"].to_numpy()
    assert not ((t > 59 / 30 + 1e-9) & (t < 120 / 30 - 1e-9)).any()
    # a short gap is interpolated across
    frames = np.r_[np.arange(0, 60), np.arange(66, 120)]
    out, stats = resample_tracks(_tracks(frames, 30.0), hz=15.0, max_gap_s=0.5)
    assert stats.splits_at_gaps == 0
    assert out["frame"].diff().dropna().eq(1).all()


def test_many_agents_unsorted_input_matches_per_agent_runs():
    parts = [_tracks(np.arange(a * 7, a * 7 + 50 + a), 30.0, agent=a, scene=f"s{a % 2}") for a in range(6)]
    src = pd.concat(parts, ignore_index=True).sample(frac=1.0, random_state=1)
    out, _ = resample_tracks(src, hz=15.0)
    for a, p in enumerate(parts):
        one, _ = resample_tracks(p, hz=15.0)
        got = out[(out["agent_id"] == a)].reset_index(drop=True)
        np.testing.assert_array_equal(got["x"], one["x"])
        np.testing.assert_array_equal(got["y"], one["y"])
        np.testing.assert_array_equal(got["frame"], one["frame"])
        assert (got["scene"] == f"s{a % 2}").all()
    assert len(out) == sum(len(resample_tracks(p, hz=15.0)[0]) for p in parts)  # nothing lost or made up


def test_duplicate_samples_are_an_error():
    with pytest.raises(TrajkitError, match="duplicate sample"):
        resample_arrays(np.array([1, 1]), np.array([0.5, 0.5]), np.zeros((2, 2)))
