"""`trajkit plan`'s fast scoring (issue 13): ResponseRNN's `predict_branches` runs the observed steps that every
candidate robot path shares once, and only the last observed step (where the robot's input, its next position, is
already the path's first) and the roll-out per path. It must give what one `predict` over the window repeated once
per path gives, for every registered model that has it, through the fused C++ roll-out and the torch path, with a
radius graph, agents entering at the last observed step and a window without an observed robot."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_fused import require_kernels
from tests.test_response_rnn import _mixed_batch, _model
from trajkit.models import registry
from trajkit.planning.lattice import lattice_paths
from trajkit.planning.scoring import predict_paths
from trajkit.sim.scenes import crowd_batch
from trajkit.table.batch import Batch, repeat_batch, slice_batch

TOL = 1e-5
BRANCHING = [n for n in registry.names() if hasattr(registry.get(n), "predict_branches")]


def _windows() -> list[Batch]:
    """One-window batches: mixed types with gaps (one agent leaves at the last observed step, one appears
    mid-window), the window without an observed robot, an agent that appears at the last observed step, and the
    shortest observation that has a step to share (2)."""
    mixed = _mixed_batch()
    out = [slice_batch(mixed, slice(0, 1)), slice_batch(mixed, slice(1, 2))]
    late = crowd_batch(1, 4, 5, 3, gaps=True, extent=4.0, seed=5)
    late.mask[0, 2, :4] = False
    late.pos[0, 2, :4] = 0
    out.append(late)
    out.append(crowd_batch(1, 3, 2, 3, extent=4.0, seed=6))
    return [b.observed() for b in out]


def _futures(b: Batch, p: int = 4) -> torch.Tensor:
    """p robot paths [p, pred_len, 2] fanning out from somewhere in the scene."""
    g = torch.Generator().manual_seed(1)
    start = b.pos[0, 0, b.obs_len - 1]
    steps = torch.randn(p, b.pred_len, 2, generator=g) * 0.4
    return (start + 0.5 + steps.cumsum(dim=1)).float()


def test_every_response_rnn_model_branches():
    assert {"rrnn_vel", "rrnn_pos", "rrnn_pos_res", "rrnn_vel_norobot"} <= set(BRANCHING)
    assert "ctrv" not in BRANCHING and "red" not in BRANCHING and "slstm" not in BRANCHING


@pytest.mark.parametrize("name", BRANCHING)
@pytest.mark.parametrize("config", [{}, {"radius": 2.0}, {"radius": 2.0, "radius_robot": False}, {"fused": False},
                                    {"fused": False, "radius": 2.0}, {"fused": False, "radius": 2.0,
                                                                      "radius_robot": False}])
def test_branches_equal_the_repeated_window(name, config):
    if config.get("fused", True):
        require_kernels()
    cls = registry.get(name)
    model = _model(cls, **{k: v for k, v in config.items() if k not in cls.fixed_config})  # a variant keeps its own
    for b in _windows():
        fut = _futures(b)
        want = model.predict(repeat_batch(b, len(fut)), robot_future=fut).params
        got = model.predict_branches(b, fut).params
        assert got.shape == want.shape
        torch.testing.assert_close(got, want, atol=TOL, rtol=0)
        if model.reads_robot_plan:  # the paths matter, well beyond the tolerance: equality is not trivially met
            assert float((want - want[:1]).abs().max()) > 1e-4


def test_branches_chunk_like_predict(monkeypatch):
    from trajkit.models.response_rnn import model as rrnn_model

    monkeypatch.setattr(rrnn_model, "MAX_EDGES_PER_PASS", 20)  # several passes over the copies
    model = _model(registry.get("rrnn_vel"), radius=2.0)
    b = _windows()[0]
    fut = _futures(b, 7)
    torch.testing.assert_close(model.predict_branches(b, fut).params,
                               model.predict(repeat_batch(b, 7), robot_future=fut).params, atol=TOL, rtol=0)


def test_plan_predict_paths_shared_equals_repeated():
    model = _model(registry.get("rrnn_vel"))
    b = crowd_batch(1, 5, 6, 4, extent=5.0, seed=2)
    pos = b.robot_pos[0, b.obs_len - 1].double().numpy()
    paths = lattice_paths(pos, np.array([1.0, 0.0]), b.pred_len, 1 / 15, 3, 3)
    np.testing.assert_allclose(predict_paths(model, b, paths, shared=True),
                               predict_paths(model, b, paths, shared=False), atol=TOL, rtol=0)


def test_radius_robot_false_keeps_every_agents_edge_to_the_robot():
    b = crowd_batch(1, 3, 6, 4, extent=2.0, seed=3).observed()  # agents within 3 m of each other
    far = b.pos[0, 0, b.obs_len - 1] + torch.tensor([30.0, 0.0])  # robot paths 30 m away from everyone
    fut = torch.stack([far + torch.arange(1, b.pred_len + 1)[:, None] * torch.tensor([0.1, 0.0]) * s
                       for s in (1.0, -1.0)])
    for radius_robot, moves in ((True, False), (False, True)):
        model = _model(registry.get("rrnn_vel"), radius=4.0, radius_robot=radius_robot)
        p = model.predict_branches(b, fut).params
        assert (float((p[0] - p[1]).abs().max()) > 1e-6) == moves
        torch.testing.assert_close(p, model.predict(repeat_batch(b, 2), robot_future=fut).params, atol=TOL, rtol=0)
