"""No future leakage, for every registered model: changing any position after the last observed step (other than
the controlled agent's planned path) leaves predictions and samples unchanged; and windows are cut from the past."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers_tables import synthetic_table

from trajkit.models import registry
from trajkit.models.training import TrainConfig
from trajkit.table.windows import WindowSpec, build_windows, split_windows

SPEC = WindowSpec(12, 8)


@pytest.fixture(scope="module")
def splits():
    table = synthetic_table(n_scenes=1, n_agents=5, duration_s=30, seed=11, robot=True)
    return split_windows(build_windows([table], SPEC))


def _perturb_future(batch, seed: int):
    """A copy of `batch` whose non-controlled agents' future is replaced by noise and partly masked out."""
    g = torch.Generator().manual_seed(seed)
    obs = batch.obs_len
    pos, mask = batch.pos.clone(), batch.mask.clone()
    fut = pos[:, :, obs:]
    pos[:, :, obs:] = fut + 50.0 * torch.randn(fut.shape, generator=g)
    mask[:, :, obs:] = torch.rand(mask[:, :, obs:].shape, generator=g) > 0.5
    return type(batch)(**{**batch.__dict__, "pos": pos, "mask": mask})


@pytest.mark.parametrize("name", registry.names())
def test_prediction_ignores_the_future(name, splits):
    torch.manual_seed(0)
    model = registry.get(name)()
    model.fit(splits.train, splits.val, TrainConfig(epochs=1, max_train_windows=32, max_val_windows=16,
                                                    batch_size=16))
    batch = splits.test.batch(range(min(8, len(splits.test))))
    assert batch.has_robot.all()
    base = model.predict(batch).params
    for seed in range(3):
        changed = _perturb_future(batch, seed)
        assert torch.equal(model.predict(changed).params, base), f"{name} reads future positions"
        assert torch.equal(model.sample(changed, 4, seed=5), model.sample(batch, 4, seed=5))
    # the test can see a change: moving an observed position does change the prediction
    moved = batch.pos.clone()
    moved[:, :, batch.obs_len - 1] += 1.0
    moved_batch = type(batch)(**{**batch.__dict__, "pos": moved})
    assert not torch.equal(model.predict(moved_batch).params, base)
    # the robot's planned path is an input that may be fed in (any path, real or simulated): a model that reads it
    # (ResponseRNN) responds to another plan, one that cannot (CTRV, RED, Social-LSTM) predicts exactly the same
    plan = batch.robot_pos[:, batch.obs_len :] + 2.0
    replanned = model.predict(batch, robot_future=plan).params
    assert replanned.shape == base.shape
    if model.reads_robot_plan:
        moved_by = (replanned[..., :2] - base[..., :2]).abs()[batch.target].max()
        assert moved_by > 1e-4, f"{name} ignores the robot's plan"
        assert not torch.equal(model.sample(batch, 4, robot_future=plan, seed=5), model.sample(batch, 4, seed=5))
    else:
        assert torch.equal(replanned, base), f"{name} claims to ignore the robot's plan but does not"
        assert torch.equal(model.sample(batch, 4, robot_future=plan, seed=5), model.sample(batch, 4, seed=5))
    assert {n for n in registry.names() if registry.get(n).reads_robot_plan} == {"rrnn_vel", "rrnn_pos", "rrnn_pos_res",
                                                                               "rrnn_vel_allsteps", "rrnn_vel_r4",
                                                                               "rrnn_vel_r4_e64", "rrnn_vel_es"}


def test_window_contents_do_not_depend_on_the_future():
    table = synthetic_table(n_scenes=1, n_agents=5, duration_s=30, seed=12)
    ws = build_windows([table], SPEC)
    w = len(ws) // 2
    f0 = int(ws.start_frame[w])
    df = table.df.copy()
    fut = (df["frame"] >= f0 + SPEC.obs_len) & (df["frame"] < f0 + SPEC.total)
    df.loc[fut, "x"] += 100.0
    # drop the future rows of one agent: it leaves the scene after the observation
    gone = fut & (df["agent_id"] == df.loc[fut, "agent_id"].min()) & (df["frame"] >= f0 + SPEC.obs_len + 2)
    df = df[~gone].reset_index(drop=True)
    table2 = type(table)(df=df, meta=table.meta)
    ws2 = build_windows([table2], SPEC)
    j = int(np.flatnonzero(ws2.start_frame == f0)[0])
    a, b = ws.batch([w]), ws2.batch([j])
    obs = SPEC.obs_len
    assert torch.equal(a.pos[:, :, :obs], b.pos[:, :, :obs]) and torch.equal(a.mask[:, :, :obs], b.mask[:, :, :obs])
    assert torch.equal(a.target, b.target) and torch.equal(a.types, b.types) and torch.equal(a.agent_id, b.agent_id)
    assert not torch.equal(a.pos[:, :, obs:], b.pos[:, :, obs:])


@pytest.mark.parametrize("name", registry.names())
def test_non_finite_inputs_are_a_clear_error(name, splits):
    """Every model refuses a NaN observed position or a NaN planned robot position, naming the field."""
    from trajkit.core.errors import TrajkitError

    model = registry.get(name)()
    model.fit(splits.train, splits.val, TrainConfig(epochs=1, max_train_windows=16, max_val_windows=8, batch_size=16))
    batch = splits.test.batch(range(min(4, len(splits.test))))
    bad = batch.pos.clone()
    b, n = (int(i[0]) for i in batch.mask[:, :, batch.obs_len - 1].nonzero(as_tuple=True))
    bad[b, n, batch.obs_len - 1, 0] = float("nan")
    dirty = type(batch)(**{**batch.__dict__, "pos": bad})
    for call in (lambda: model.predict(dirty), lambda: model.sample(dirty, 2)):
        with pytest.raises(TrajkitError, match=r"non-finite observed position in the batch \(pos\["):
            call()
    plan = batch.robot_pos[:, batch.obs_len :].clone()
    plan[0, 0, 1] = float("inf")
    with pytest.raises(TrajkitError, match=r"non-finite planned robot position \(robot_future\[0, 0\]"):
        model.predict(batch, robot_future=plan)
