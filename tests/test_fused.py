"""The fused C++ roll-outs (trajkit/models/kernels/fused_rollout.cpp) compute what the torch path computes:
predictions and seeded samples of ResponseRNN and Social-LSTM agree to 1e-5 on graphs with mixed types, gaps, padding, no robot, a
radius, the padded layout and shared observed steps; a failed build falls back to the torch path with a warning."""

from __future__ import annotations

import shutil

import pytest
import torch

from tests.test_response_rnn import _mixed_batch, _model
from trajkit.models import registry
from trajkit.models.kernels import fused, grouped
from trajkit.models.response_rnn import RRNNPos, RRNNVel
from trajkit.models.response_rnn import graph as rrnn_graph
from trajkit.sim.scenes import crowd_batch

needs_kernels = pytest.mark.skipif(fused.ops() is None, reason="fused kernels could not be built here")


def test_kernels_build_where_a_compiler_is():
    if shutil.which("g++") is None:
        pytest.skip("no g++ on this machine")
    assert fused.ops() is not None
    with torch.inference_mode():
        assert fused.applies(torch.zeros(1))
    assert not fused.applies(torch.zeros(1))  # autograd on: training uses the torch path
    assert not fused.applies(torch.zeros(1, dtype=torch.float64))


def _both(model, fn):
    """fn(model) with the fused kernel and with the torch path."""
    model.net.fused = True
    a = fn(model)
    model.net.fused = False
    b = fn(model)
    model.net.fused = True
    return a, b


@needs_kernels
@pytest.mark.parametrize("cls", [RRNNPos, RRNNVel])
@pytest.mark.parametrize("config", [{}, {"radius": 2.5}, {"zero_robot": True}, {"residual": False}, "padded"])
def test_rrnn_fused_equals_torch_path(cls, config, monkeypatch):
    if config == "padded":
        monkeypatch.setattr(grouped, "PAD_SLACK", 100.0)
        config = {}
    model = _model(cls, **config)
    for batch in (_mixed_batch(), crowd_batch(3, 6, 8, 6, types=("pedestrian", "biker"), gaps=True, seed=5)):
        fast, slow = _both(model, lambda m, b=batch: m.predict(b).params)
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
        # samples: the same noise in both paths; the observed steps run once and are shared by the k copies
        fast, slow = _both(model, lambda m, b=batch: m.sample(b, 4, seed=7))
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
        # a robot future other than the batch's own
        future = batch.robot_pos[:, batch.obs_len :].flip(-1)
        fast, slow = _both(model, lambda m, b=batch, f=future: m.predict(b, robot_future=f).params)
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)


@needs_kernels
def test_rrnn_fused_observed_steps_only_and_outputs_from():
    model = _model(RRNNVel)
    batch = _mixed_batch()
    gi = rrnn_graph.batch_graph(batch, steps=batch.obs_len, n_types=model.net.n_types, **model._args())
    real = gi.plan.node.real  # the layout's dummy rows are never read
    with torch.inference_mode():
        for outputs_from in (0, 3, batch.obs_len):
            (fast, _), (slow, _) = _both(model, lambda m, o=outputs_from: gi.run(m.net, outputs_from=o))
            assert fast.shape == slow.shape
            torch.testing.assert_close(fast[:, real], slow[:, real], atol=1e-5, rtol=1e-5)


def _slstm(**config):
    torch.manual_seed(0)
    m = registry.get("slstm")({"hidden": 32, "embed": 16, "social_embed": 16, "grid": 4, "neighbourhood": 3.0,
                               **config})
    m.stats = {"mean": [0.5, -0.3], "std": [2.0, 1.5]}
    m.extra["motion_std"] = [0.1, 0.3]
    return m


@needs_kernels
@pytest.mark.parametrize("config", [{}, {"grid": 2, "neighbourhood": 8.0}])
def test_slstm_fused_equals_torch_path(config):
    model = _slstm(**config)
    batch = crowd_batch(3, 7, 8, 6, gaps=True, extent=5.0, seed=4)
    batch.mask[2, 6] = False  # a padding slot
    fast, slow = _both(model, lambda m: m.predict(batch).params)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    fast, slow = _both(model, lambda m: m.sample(batch, 3, seed=2))
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)


def test_a_failed_build_falls_back_to_the_torch_path(monkeypatch):
    model = _slstm()
    batch = crowd_batch(2, 4, 6, 4, seed=1)
    expect = _both(model, lambda m: m.predict(batch).params)[1]

    def broken() -> None:
        raise RuntimeError("no compiler")

    monkeypatch.setattr(fused, "_state", {})
    monkeypatch.setattr(fused, "_build", broken)
    with pytest.warns(UserWarning, match="fused C\\+\\+ kernels unavailable.*no compiler"):
        got = model.predict(batch).params
    torch.testing.assert_close(got, expect, atol=1e-5, rtol=1e-5)
    monkeypatch.setenv("TRAJKIT_FUSED", "0")
    assert fused.ops() is None and not fused.enabled()


@needs_kernels
def test_fused_equals_torch_path_on_a_large_graph_with_threads():
    """Enough rows (900 edges, 30 nodes) for the kernel to share them between threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        batch = crowd_batch(1, 30, 6, 5, types=("pedestrian", "biker"), gaps=True, extent=8.0, seed=9)
        fast, slow = _both(_model(RRNNVel), lambda m: m.predict(batch).params)
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
        fast, slow = _both(_slstm(), lambda m: m.predict(batch).params)
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    finally:
        torch.set_num_threads(threads)


def _edge_batch(case: str):
    b = crowd_batch(2, 3, 1 if case == "obs 1" else 5, 1 if case == "pred 1" else 4, seed=1)
    if case == "one agent, no robot":
        b = crowd_batch(1, 1, 5, 4, seed=1)
        b.robot_mask[:] = False
        b.robot_pos[:] = 0
    elif case == "an empty window":
        b.mask[0] = False
    elif case == "nobody":
        b.mask[:] = False
    return b


@needs_kernels
@pytest.mark.parametrize("case", ["one agent, no robot", "an empty window", "nobody", "obs 1", "pred 1"])
def test_fused_edge_cases_equal_the_torch_path(case):
    batch = _edge_batch(case)
    for model in (_model(RRNNVel), _slstm()):
        fast, slow = _both(model, lambda m: m.predict(batch).params)
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
        fast, slow = _both(model, lambda m: m.sample(batch, 2, seed=1))
        torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)


@needs_kernels
def test_fused_lstm_cell_forward_and_backward_equal_autograd():
    torch.manual_seed(0)
    gates = (3 * torch.randn(37, 4 * 24)).requires_grad_()
    c = torch.randn(37, 24, requires_grad=True)
    fast, slow = grouped.lstm_pointwise(gates, c, 24), grouped.lstm_pointwise(gates, c, 24, use_fused=False)
    assert fast[0].grad_fn is not None and type(fast[0].grad_fn).__name__ != type(slow[0].grad_fn).__name__
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    w_h, w_c = torch.randn(37, 24), torch.randn(37, 24)
    for use_c in (True, False):  # with and without a gradient flowing into the new cell state
        grads = [torch.autograd.grad((h * w_h).sum() + ((cn * w_c).sum() if use_c else 0), (gates, c),
                                     retain_graph=True)
                 for h, cn in (fast, slow)]
        for a, b in zip(*grads, strict=True):
            torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


@needs_kernels
def test_training_gradients_equal_with_and_without_the_fused_cell():
    model = _model(RRNNVel)
    batch = crowd_batch(3, 5, 6, 4, types=("pedestrian", "biker"), gaps=True, seed=2)

    def grads(m):
        m.net.zero_grad()
        m.loss(batch).backward()
        return [p.grad.clone() for p in m.net.parameters()]

    fast, slow = _both(model, grads)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
