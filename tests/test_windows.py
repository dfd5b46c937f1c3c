"""Windows from the canonical table: contents match the rows, breaks and folds are respected, targets follow the
paper's rule (checked against an independent pandas computation), splits are seeded and disjoint."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from helpers_tables import synthetic_table, synthetic_tracks

from trajkit.core.errors import TrajkitError
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, build_windows, spec_for_horizon, split_windows


@pytest.fixture(scope="module")
def table():
    tracks = synthetic_tracks(n_scenes=2, n_agents=5, duration_s=30, seed=3, robot=True)
    # an agent that comes and goes, so the target rule and masks have something to decide
    late = tracks[(tracks["scene"] == "scene0") & (tracks["agent_id"] == 0)].copy()
    late["agent_id"] = 50
    late = late[(late["t"] % 3.0) > 1.2]
    # a cart in a short span of scene1: the stages drop every frame it is seen in
    cart = tracks[(tracks["scene"] == "scene1") & (tracks["agent_id"] == 1)].copy()
    cart = cart[(cart["t"] > 10.0) & (cart["t"] < 10.5)]
    cart["agent_id"], cart["agent_type"] = 60, "cart"
    tracks = pd.concat([tracks, late, cart], ignore_index=True)
    return build_table(tracks, StageSettings(exclude_types=("cart",)), {})


def test_batch_matches_rows_and_targets_follow_rule(table):
    spec = WindowSpec(12, 8)
    ws = build_windows([table], spec)
    df = table.df
    rng = np.random.default_rng(0)
    idx = rng.choice(len(ws), 25, replace=False)
    b = ws.batch(idx)
    present = b.mask[:, :, :12].any(-1)
    assert (present & ~b.target).any() and b.target.any()  # the rule keeps some agents as inputs only
    assert b.pos.shape[2] == 20 and b.obs_len == 12
    for j, w in enumerate(idx):
        f0 = int(ws.start_frame[w])
        rows = df[(df["scene"] == b.scene[j]) & (df["frame"] >= f0) & (df["frame"] < f0 + 20)]
        ped = rows[~rows["controlled"]]
        obs_agents = sorted(ped.loc[ped["frame"] < f0 + 12, "agent_id"].unique())
        n = len(obs_agents)
        assert int(b.mask[j].any(-1).sum()) == n
        for a_local, aid in enumerate(obs_agents):
            r = ped[ped["agent_id"] == aid]
            steps = (r["frame"] - f0).to_numpy().copy()
            np.testing.assert_allclose(b.pos[j, a_local, steps].numpy(), r[["x", "y"]].to_numpy(), atol=1e-4)
            assert int(b.mask[j, a_local].sum()) == len(r)
            n_obs = int((steps < 12).sum())
            expect_target = (11 in steps) and n_obs >= math.ceil(0.5 * 12)
            assert bool(b.target[j, a_local]) == expect_target
        robot = rows[rows["controlled"]]
        np.testing.assert_allclose(b.robot_pos[j, (robot["frame"] - f0).to_numpy().copy()].numpy(),
                                   robot[["x", "y"]].to_numpy(), atol=1e-4)
        assert int(b.robot_mask[j].sum()) == len(robot)


def test_windows_respect_breaks_and_folds(table):
    df = table.df
    ws = build_windows([table], spec_for_horizon(8))
    assert ws.filter_report["spanning_empty_frame"] > 0  # the cart's frames were dropped
    for w in range(len(ws)):
        scene = ws.rows.scene_names[ws.scene[w]]
        frames = ws.rows.frame[ws.row_start[w]: ws.row_end[w]]
        assert set(np.unique(frames)) == set(range(int(ws.start_frame[w]), int(ws.start_frame[w]) + 20))
        assert len(np.unique(ws.rows.fold[ws.row_start[w]: ws.row_end[w]])) == 1
        assert ws.rows.scene_names[ws.scene[w]] == scene
    present = df.groupby("scene")["frame"].apply(lambda s: set(s))
    gaps = {s: set(range(min(f), max(f) + 1)) - f for s, f in present.items()}
    assert any(gaps.values())
    for w in range(len(ws)):
        s = ws.rows.scene_names[ws.scene[w]]
        span = set(range(int(ws.start_frame[w]), int(ws.start_frame[w]) + 20))
        assert not span & gaps[s]


def _frames(ws, i):
    return set(range(int(ws.start_frame[i]), int(ws.start_frame[i]) + ws.spec.total))


def test_split_is_a_held_out_time_block_disjoint_from_training(table):
    ws = build_windows([table], spec_for_horizon(8))
    sp = split_windows(ws)
    keys = [set(zip(s.scene.tolist(), s.start_frame.tolist(), strict=True)) for s in (sp.train, sp.val, sp.test)]
    assert not keys[0] & keys[1] and not keys[0] & keys[2] and not keys[1] & keys[2]
    assert sum(map(len, keys)) + sp.gap == len(ws) and sp.gap > 0
    assert (sp.test.fold == table.test_fold).all() and (sp.train.fold != table.test_fold).all()
    assert (sp.val.fold != table.test_fold).all()
    assert 0.1 < len(sp.val) / (len(sp.train) + len(sp.val)) < 0.3
    for sc in np.unique(ws.scene):
        tr = [i for i in range(len(sp.train)) if sp.train.scene[i] == sc]
        va = [i for i in range(len(sp.val)) if sp.val.scene[i] == sc]
        assert tr and va
        train_frames = set().union(*(_frames(sp.train, i) for i in tr))
        val_frames = set().union(*(_frames(sp.val, i) for i in va))
        assert not train_frames & val_frames  # no shared frame
        assert min(val_frames) - max(train_frames) > ws.spec.total  # and a gap of a window length
        assert max(train_frames) < min(val_frames)  # validation is the later block
    again = split_windows(ws)
    np.testing.assert_array_equal(again.val.start_frame, sp.val.start_frame)


def test_stride_and_several_tables():
    t1 = synthetic_table(n_scenes=1, seed=1, dataset="a")
    t2 = synthetic_table(n_scenes=1, seed=2, dataset="b")
    ws = build_windows([t1, t2], WindowSpec(12, 8, stride=4))
    assert ws.datasets == ["a", "b"]
    assert (ws.start_frame % 4 == 0).all()
    assert set(ws.where_dataset("b").batch(range(3)).dataset) == {"b"}


def test_horizon_longer_than_any_scene_is_an_error():
    t = synthetic_table(duration_s=5)
    with pytest.raises(TrajkitError, match="longer than any scene"):
        build_windows([t], WindowSpec(60, 40))


def test_no_windows_names_the_filters():
    tracks = synthetic_tracks(duration_s=20)
    t = build_table(tracks, StageSettings(), {})
    t.df = t.df[t.df["frame"] % 15 != 7].reset_index(drop=True)  # a missing frame every second
    with pytest.raises(TrajkitError, match="span a frame with no rows"):
        build_windows([t], spec_for_horizon(12))
