"""Collision metrics (Trajnet++ Col-I and Col-II, and with the robot) on a hand-built scene, through
trajkit.eval.metrics and evaluate_model's records, and the robot futures of --robot-future on a hand-built batch."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trajkit.core.errors import TrajkitError
from trajkit.eval import metrics, robot_futures
from trajkit.eval.evaluation import evaluate_model
from trajkit.table.batch import Batch, Prediction


def _t(rows: list[list[tuple[float, float]]]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


# window 0: A walks along y = 0; B walks up x = 2 and meets A at step 2; C walks 1 m beside A (y = 1); slot 3 is not
# predicted (absent at the last observed step) and its "prediction" sits on C's path.
# window 1: D and E walk head-on through each other between steps 0 and 1 (they meet at a midpoint only).
PRED = torch.stack([
    _t([[(0, 0), (1, 0), (2, 0), (3, 0)], [(2, -2), (2, -1), (2, 0), (2, 1)], [(0, 1), (1, 1), (2, 1), (3, 1)],
        [(0, 1), (1, 1), (2, 1), (3, 1)]]),
    _t([[(0, 10), (2, 10), (4, 10), (6, 10)], [(2, 10), (0, 10), (-2, 10), (-4, 10)], [(50, 50)] * 4,
        [(60, 60)] * 4]),
])
# the truth: A and B slower than predicted, C's true path ends 0.15 m from A's predicted last position
GT = torch.stack([
    _t([[(0, 0), (0.5, 0), (1, 0), (1.5, 0)], [(2, -2), (2, -1.5), (2, -1), (2, -0.5)],
        [(3, 3), (3, 2), (3, 1), (3, 0.15)], [(9, 9)] * 4]),
    _t([[(0, 10), (1, 10), (2, 10), (3, 10)], [(9, 20), (8, 20), (7, 20), (6, 20)], [(50, 50)] * 4,
        [(60, 60)] * 4]),
])
GT_MASK = torch.tensor([[[True] * 4, [True] * 4, [True] * 4, [False] * 4],
                        [[True] * 4, [True] * 4, [False] * 4, [False] * 4]])
PREDICTED = torch.tensor([[True, True, True, False], [True, True, False, False]])
# the robot's actual future: 0.4 m from B's predicted step 1 in window 0; no robot in window 1
ROBOT = torch.stack([_t([[(6, -1), (2.4, -1), (6, -3), (8, -3)]])[0], torch.zeros(4, 2)])
ROBOT_MASK = torch.tensor([[True] * 4, [False] * 4])


def test_min_separation_samples_steps_and_midpoints():
    a, c = PRED[0, 0], PRED[0, 2]
    full = torch.ones(4, dtype=torch.bool)
    assert float(metrics.min_separation(a, c, full)) == pytest.approx(1.0)  # passes 1 m away
    assert float(metrics.min_separation(a, PRED[0, 1], full)) == 0.0  # they meet at step 2
    d, e = PRED[1, 0], PRED[1, 1]
    assert float(metrics.displacement(d, e).min()) == pytest.approx(2.0)  # never within 2 m at a step ...
    assert float(metrics.min_separation(d, e, full)) == 0.0  # ... but they pass through each other in between
    assert math.isinf(float(metrics.min_separation(a, c, torch.zeros(4, dtype=torch.bool))))


def test_col_i_col_ii_and_robot_collisions_of_a_hand_built_scene():
    col = metrics.collisions(PRED, PREDICTED, GT, GT_MASK, ROBOT, ROBOT_MASK)
    # Col-I: A and B meet at step 2; C passes 1 m from A (and the unpredicted slot 3 on C's path is no agent to
    # collide with); D and E meet between steps 0 and 1
    assert col["col_i"][:, :2].tolist() == [[1.0, 1.0], [1.0, 1.0]] and col["col_i"][0, 2] == 0.0
    # Col-II: only A's prediction meets a true path (C's, 0.15 m away at the last step, within 2 x 0.1 m)
    assert col["col_ii"][0, :3].tolist() == [1.0, 0.0, 0.0] and col["col_ii"][1, :2].tolist() == [0.0, 0.0]
    # the robot passes 0.4 m from B's step 1: a collision within 0.5 m (the default), none within 0.3 m
    assert col["col_robot"][0, :3].tolist() == [0.0, 1.0, 0.0]
    assert torch.isnan(col["col_robot"][1]).all()  # no robot in window 1
    tight = metrics.collisions(PRED, PREDICTED, GT, GT_MASK, ROBOT, ROBOT_MASK, robot_radius=0.3)
    assert tight["col_robot"][0, :3].tolist() == [0.0, 0.0, 0.0]
    # C's true last step absent: A's prediction collides with nothing true
    gm = GT_MASK.clone()
    gm[0, 2, 3] = False
    assert metrics.collisions(PRED, PREDICTED, GT, gm, ROBOT, ROBOT_MASK)["col_ii"][0, 0] == 0.0
    # a person radius of 0.05 m: A and C's true path 0.15 m apart no longer collide
    assert metrics.collisions(PRED, PREDICTED, GT, GT_MASK, ROBOT, ROBOT_MASK, person_radius=0.05)["col_ii"][0, 0] == 0


def _scene_batch() -> Batch:
    """The scene as an evaluation batch (obs 2: every agent of PREDICTED present at the last observed step)."""
    b, n, obs = 2, 4, 2
    pos = torch.zeros(b, n, obs + 4, 2)
    pos[:, :, obs:] = GT
    pos[:, :, 0], pos[:, :, 1] = PRED[:, :, 0] - 1.0, PRED[:, :, 0] - 0.5
    mask = torch.zeros(b, n, obs + 4, dtype=torch.bool)
    mask[:, :, :obs] = PREDICTED[..., None]
    mask[:, :, obs:] = GT_MASK
    robot_pos = torch.zeros(b, obs + 4, 2)
    robot_pos[:, obs:] = ROBOT
    robot_pos[0, :obs] = torch.tensor([[6.0, 1.0], [6.0, 0.0]])
    robot_mask = torch.zeros(b, obs + 4, dtype=torch.bool)
    robot_mask[:, obs:] = ROBOT_MASK
    robot_mask[0, :obs] = True
    return Batch(pos=pos, mask=mask, types=torch.zeros(b, n, dtype=torch.long), target=PREDICTED.clone(),
                 robot_pos=robot_pos, robot_mask=robot_mask, obs_len=obs, pred_len=4, scene=["s0", "s1"],
                 dataset=["hand"] * 2, start_frame=torch.tensor([0, 10]),
                 agent_id=torch.arange(n).expand(b, -1).clone())


class _Fixed:
    """A deterministic model whose prediction is PRED, whatever the batch."""

    name, display_name, generative, horizon = "fixed", "Fixed", False, {}

    def predict(self, batch, robot_future=None):
        params = torch.cat([PRED, torch.ones(*PRED.shape[:3], 2), torch.zeros(*PRED.shape[:3], 1)], dim=-1)
        return Prediction(params=params)

    def sample(self, batch, k, robot_future=None, seed=0):
        raise AssertionError("a deterministic model is never sampled")


class _One:
    hz = 15.0

    def __init__(self, batch):
        self.b = batch

    def batches(self, size):
        yield self.b

    def n_batches(self, size):
        return 1


def test_evaluation_records_carry_the_collisions():
    rec = evaluate_model(_Fixed(), _One(_scene_batch()), k=5)
    got = {(r.scene, r.agent_id): (r.col_i, r.col_ii, r.col_robot) for r in rec.itertuples()}
    assert set(got) == {("s0", 0), ("s0", 1), ("s0", 2), ("s1", 0), ("s1", 1)}  # the scored targets
    assert got[("s0", 0)] == (1.0, 1.0, 0.0) and got[("s0", 1)] == (1.0, 0.0, 1.0) and got[("s0", 2)] == (0, 0, 0)
    assert got[("s1", 0)][:2] == (1.0, 0.0) and np.isnan(got[("s1", 1)][2])
    rec = evaluate_model(_Fixed(), _One(_scene_batch()), k=5, robot_radius=0.3)
    assert rec["col_robot"].iloc[:3].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(TrajkitError, match="--robot-radius must be > 0 m"):
        evaluate_model(_Fixed(), _One(_scene_batch()), robot_radius=0.0)


def _robot_batch() -> Batch:
    """Four windows, obs 3 + pred 4, one agent each; the robot: (0) present throughout, moving +1 m/step in x;
    (1) absent at observed step 1 and at the final step; (2) none; (3) present at the last observed step only."""
    b, obs, p = 4, 3, 4
    rp = torch.zeros(b, obs + p, 2)
    rm = torch.zeros(b, obs + p, dtype=torch.bool)
    rp[0] = torch.tensor([(0, 0), (1, 0), (2, 0), (3, 1), (1, 1), (0, 3), (6, 4)], dtype=torch.float32)
    rm[0] = True
    rp[1] = torch.tensor([(0, 0), (9, 9), (4, 2), (5, 2), (6, 2), (7, 2), (0, 0)], dtype=torch.float32)
    rm[1] = torch.tensor([True, False, True, True, True, True, False])
    rp[3] = torch.tensor([(0, 0), (0, 0), (1, 1), (1, 2), (1, 3), (1, 4), (1, 5)], dtype=torch.float32)
    rm[3] = torch.tensor([False, False, True, True, True, True, True])
    pos = torch.zeros(b, 1, obs + p, 2)
    return Batch(pos=pos, mask=torch.ones(b, 1, obs + p, dtype=torch.bool), types=torch.zeros(b, 1, dtype=torch.long),
                 target=torch.ones(b, 1, dtype=torch.bool), robot_pos=rp, robot_mask=rm, obs_len=obs, pred_len=p)


def test_cv_and_goal_robot_futures_are_exactly_as_described():
    batch = _robot_batch()
    same, none = robot_futures.with_robot_future(batch, "actual")
    assert same is batch and not none.any()
    cv, rep = robot_futures.with_robot_future(batch, "cv")
    assert rep.tolist() == [True, True, False, False]
    # (0) last velocity (1, 0) per step from (2, 0); (1) from its last two present observed steps, 0 and 2:
    # ((4, 2) - (0, 0)) / 2 = (2, 1) per step from (4, 2)
    assert cv.robot_pos[0, 3:].tolist() == [[3, 0], [4, 0], [5, 0], [6, 0]]
    assert cv.robot_pos[1, 3:].tolist() == [[6, 3], [8, 4], [10, 5], [12, 6]]
    assert cv.robot_mask[:2, 3:].all()  # a replaced future is present at every step (window 1's last step too)
    for w in (2, 3):  # no robot; no earlier observed step: the actual future, as it was
        assert torch.equal(cv.robot_pos[w], batch.robot_pos[w]) and torch.equal(cv.robot_mask[w], batch.robot_mask[w])
    assert torch.equal(cv.robot_pos[:, :3], batch.robot_pos[:, :3])  # the past is untouched
    goal, rep = robot_futures.with_robot_future(batch, "goal")
    assert rep.tolist() == [True, False, False, True]
    # (0) from (2, 0) to its actual end (6, 4) at constant speed; (3) from (1, 1) to (1, 5)
    assert goal.robot_pos[0, 3:].tolist() == [[3, 1], [4, 2], [5, 3], [6, 4]]
    assert goal.robot_pos[3, 3:].tolist() == [[1, 2], [1, 3], [1, 4], [1, 5]]
    for w in (1, 2):  # no actual end position; no robot: kept
        assert torch.equal(goal.robot_pos[w], batch.robot_pos[w]) and torch.equal(goal.robot_mask[w],
                                                                                  batch.robot_mask[w])
    assert not goal.robot_mask[2].any()  # no robot is invented where there is none
    with pytest.raises(TrajkitError, match="unknown robot future 'plan'"):
        robot_futures.with_robot_future(batch, "plan")
