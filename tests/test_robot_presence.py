"""The robot's plan is fed step by step: an edge to the robot is on at a roll-out step only where the robot is
present there (a robot absent at the first future step but present later is seen from then on; one that leaves is
switched off and never replaced by a made-up position), in the fused roll-out and the torch path alike; and every
model that reads only relative positions predicts a translated scene translated (issue 22, item 1)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from helpers_tables import synthetic_table

from tests.test_fused import require_kernels
from tests.test_response_rnn import _model
from trajkit.core.resources import packaged
from trajkit.models import registry
from trajkit.models.response_rnn import RRNNVel
from trajkit.models.training import TrainConfig
from trajkit.sim.scenes import crowd_batch
from trajkit.table.windows import WindowSpec, build_windows, split_windows

OBS, PRED = 6, 8


def _batch():
    """One window of three walkers and a robot crossing it, present at every step."""
    b = crowd_batch(1, 3, OBS, PRED, extent=4.0, seed=1)
    assert b.robot_mask.all()
    return b


def _robot(b, mask=None, shift=None):
    """A copy of `b` whose robot mask is `mask` [T] (its positions zeroed where absent) and whose future positions
    from step OBS + shift[0] on are moved by shift[1] metres."""
    rp, rm = b.robot_pos.clone(), b.robot_mask.clone()
    if shift is not None:
        rp[:, OBS + shift[0]:] += torch.tensor(shift[1])
    if mask is not None:
        rm[0] = mask
        rp[~rm] = 0.0
    return replace(b, robot_pos=rp, robot_mask=rm)


def _paths(fused: bool, **config):
    """predict and a shared-observation sample of an untrained small RRNN-Vel, with the fused roll-out or not."""
    model = _model(RRNNVel, fused=fused, **config)
    return model, (lambda b: model.predict(b).params, lambda b: model.sample(b, 3, seed=4))


@pytest.fixture(params=[True, False], ids=["fused", "torch"])
def paths(request):
    if request.param:
        require_kernels()
    return _paths(request.param)


def _mask(absent: range) -> torch.Tensor:
    m = torch.ones(OBS + PRED, dtype=torch.bool)
    m[list(absent)] = False
    return m


def test_a_robot_absent_at_the_first_future_step_is_seen_later(paths):
    _, fns = paths
    b = _batch()
    gap = _robot(b, _mask(range(OBS, OBS + 1)))  # absent at t_obs + 1 only (step index OBS)
    moved = _robot(b, _mask(range(OBS, OBS + 1)), shift=(1, (1.5, -1.0)))  # another plan from the next step on
    for fn in fns:
        a, c = fn(gap), fn(moved)
        # the first predicted step comes from the last observed one, whose robot input R^{t_obs+1} is missing
        assert torch.equal(a[..., 0, :2], c[..., 0, :2])
        # every later step sees the plan: another plan, another prediction
        assert (a[..., 1:, :2] - c[..., 1:, :2]).abs().max() > 1e-5


def test_a_robot_absent_in_the_whole_past_is_seen_when_it_arrives(paths):
    _, fns = paths
    b = _batch()
    arrive = _mask(range(0, OBS + 3))  # never observed, present from future step 3 on
    for fn in fns:
        a = fn(_robot(b, arrive))
        c = fn(_robot(b, arrive, shift=(3, (2.0, 0.5))))
        assert torch.equal(a[..., :3, :2], c[..., :3, :2])
        assert (a[..., 3:, :2] - c[..., 3:, :2]).abs().max() > 1e-5


def test_a_robot_that_leaves_is_switched_off_not_moved(paths):
    _, fns = paths
    b = _batch()
    leave = _mask(range(OBS + 5, OBS + PRED))  # leaves at future step 5
    for fn in fns:
        stay, left = fn(b), fn(_robot(b, leave))
        # nothing it would do after leaving is read: its positions there may be anything
        far = _robot(b, leave)
        far.robot_pos[0, OBS + 5:] = torch.tensor([1e3, -1e3])
        assert torch.equal(fn(far), left)
        # the predictions before it leaves are those of the robot that stays; after, they differ
        assert torch.equal(left[..., :5, :2], stay[..., :5, :2])
        assert (left[..., 5:, :2] - stay[..., 5:, :2]).abs().max() > 1e-6
        # and they are not those of a robot parked at the world origin (the former zero fill)
        origin = replace(b, robot_pos=b.robot_pos.clone())
        origin.robot_pos[0, OBS + 5:] = 0.0
        assert (left[..., 5:, :2] - fn(origin)[..., 5:, :2]).abs().max() > 1e-6


@pytest.mark.parametrize("config", [{}, {"radius": 2.5}], ids=["full", "radius"])
def test_per_step_presence_fused_equals_torch(config):
    require_kernels()
    b = _batch()
    cases = [_robot(b, _mask(range(OBS, OBS + 1))), _robot(b, _mask(range(OBS + 5, OBS + PRED))),
             _robot(b, _mask(range(0, OBS + 3))), _robot(b, _mask(range(OBS + 1, OBS + PRED, 2)))]
    (_, fast), (_, slow) = _paths(True, **config), _paths(False, **config)
    for case in cases:
        torch.testing.assert_close(fast[0](case), slow[0](case), atol=1e-5, rtol=0)
        torch.testing.assert_close(fast[1](case), slow[1](case), atol=1e-5, rtol=0)


def test_branches_follow_the_robot_presence():
    """predict_branches (the planner's path) gives predict's answer, path by path, for a window whose robot is absent
    at t_obs+1 (a given plan replaces the whole future, the robot present at every step of it)."""
    model = _model(RRNNVel)
    b = _robot(_batch(), _mask(range(OBS, OBS + 1)))
    futures = b.robot_pos[0, OBS:][None] + torch.tensor([[0.0, 0.0], [1.0, 0.0]])[:, None]
    with torch.no_grad():
        br = model.predict_branches(b, futures).params
        for p in range(2):
            one = model.predict(b, robot_future=futures[p][None]).params
            torch.testing.assert_close(br[p : p + 1], one, atol=1e-5, rtol=0)


ABSOLUTE = {"rrnn_pos", "rrnn_pos_res", "rrnn_vel", "rrnn_vel_allsteps", "rrnn_vel_norobot", "rrnn_vel_r4",
            "rrnn_vel_r4_e64", "rrnn_vel_es", "slstm", "slstm_disp"}
"""Models whose inputs include absolute (standardised) positions: ResponseRNN's node input is the position itself (the
paper, section 3), Social-LSTM's embedding too. Their cards say so; every other model must be translation
equivariant."""


@pytest.fixture(scope="module")
def splits():
    table = synthetic_table(n_scenes=1, n_agents=5, duration_s=30, seed=11, robot=True)
    return split_windows(build_windows([table], WindowSpec(12, 8)))


def _shifted(batch, d: torch.Tensor):
    return replace(batch, pos=torch.where(batch.mask[..., None], batch.pos + d, batch.pos),
                   robot_pos=torch.where(batch.robot_mask[..., None], batch.robot_pos + d, batch.robot_pos))


@pytest.mark.parametrize("name", registry.names())
def test_translation_equivariance_or_a_card_that_says_absolute(name, splits):
    if name in ABSOLUTE:
        card = packaged("zoo", name, ".md").read_text()
        assert "absolute position" in card, f"{name}'s card must say it reads absolute positions"
        return
    torch.manual_seed(0)
    model = registry.get(name)()
    model.fit(splits.train, splits.val, TrainConfig(epochs=1, max_train_windows=32, max_val_windows=16,
                                                    batch_size=16))
    batch = splits.test.batch(range(min(8, len(splits.test))))
    batch.robot_mask[:, batch.obs_len + 3:] = False  # a robot that leaves, shifted too
    d = torch.tensor([100.0, -50.0])
    base, moved = model.predict(batch).params, model.predict(_shifted(batch, d)).params
    sel = batch.target
    torch.testing.assert_close(moved[..., :2][sel], base[..., :2][sel] + d, atol=1e-3, rtol=0)
    torch.testing.assert_close(moved[..., 2:][sel], base[..., 2:][sel], atol=1e-3, rtol=0)


def test_radius_robot_edges_follow_presence_and_distance():
    """With a radius that limits the robot's edges, a roll-out step's edge to the robot is on only where the robot is
    present and within the radius of the agent's last observed position: a robot parked far away at the steps after
    it leaves changes nothing, and moving the robot's plan out of everyone's reach gives the prediction of a robot
    that left."""
    model = _model(RRNNVel, radius=2.5)
    b = _batch()
    leave = _mask(range(OBS + 5, OBS + PRED))
    left = model.predict(_robot(b, leave)).params
    far = _robot(b, leave)
    far.robot_pos[0, OBS + 5:] = torch.tensor([-30.0, 40.0])
    assert torch.equal(model.predict(far).params, left)
    away = replace(b, robot_pos=b.robot_pos.clone())
    away.robot_pos[0, OBS + 5:] = torch.tensor([500.0, 500.0])  # present, but out of every agent's radius
    torch.testing.assert_close(model.predict(away).params, left, atol=1e-6, rtol=0)
