"""bfloat16 inference of ResponseRNN (`set_precision`, `--precision`): close to float32, not equal to it, refused
where it cannot run, and float32 only for the other models."""

from __future__ import annotations

import copy

import pytest
import torch

from tests.test_fused import fused_kernels, needs_kernels  # noqa: F401 (the fixture needs_kernels uses)
from tests.test_response_rnn import _mixed_batch, _model
from trajkit.core.errors import TrajkitError
from trajkit.models import registry
from trajkit.models.response_rnn import RRNNPos, RRNNVel
from trajkit.sim.scenes import crowd_batch

ROUNDED = ("edge_cell.", "node_cell.", "node_embed_h.")
"""The parameters whose products the fused kernel computes in bfloat16 (the edge and node LSTMs and the node's
input map, biases included: fused_rollout.cpp); the attention and the output head stay float32."""


def _bf16_weights(model):
    """A float32 copy of `model` with the ROUNDED weights rounded to bfloat16 (what bf16 inference multiplies by)."""
    m = copy.deepcopy(model)
    with torch.no_grad():
        for name, p in m.net.named_parameters():
            if name.startswith(ROUNDED):
                p.copy_(p.to(torch.bfloat16).float())
    return m


def _perturbed(model, rel: float):
    """A deliberately wrong model: the ROUNDED weights each off by up to `rel` relative (uniform, seeded)."""
    m = copy.deepcopy(model)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for name, p in m.net.named_parameters():
            if name.startswith(ROUNDED):
                p.mul_(1 + rel * (2 * torch.rand(p.shape, generator=g) - 1))
    return m


def _rms(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).pow(2).mean().sqrt())


BF16_EPS = 2.0**-8
"""bfloat16 keeps 8 significant bits: rounding to nearest moves a value by at most 2^-8 of it."""


@needs_kernels
@pytest.mark.parametrize("cls", [RRNNPos, RRNNVel])
def test_bfloat16_error_is_what_bfloat16_rounding_implies(cls):
    """The yardstick is the same model in float32 with its weights rounded to bfloat16 (`_bf16_weights`): the error
    that rounding alone causes through this network. bfloat16 inference also rounds the products' inputs, an error
    of the same size and independent of the weights' (about sqrt(2) of it together; measured 0.86-1.2x on these
    batches): its RMS error against float32 must stay within 2x the yardstick, and its largest error within 3x.
    A model whose weights are off by 2.5x the rounding (+-1 %, uniform) fails that bound (RMS errors 3.0-4.8x the
    yardstick here), though its largest error is under 0.2 % of the outputs' scale: the former tolerance, 5 % of
    that scale, let it pass; so does a bfloat16 path that truncates instead of rounding (2.5-3.3x)."""
    model = _model(cls)
    for batch in (_mixed_batch(), crowd_batch(2, 8, 8, 6, seed=4)):
        ref = model.predict(batch).params
        ref_s = model.sample(batch, 3, seed=2)
        model.set_precision("bfloat16")
        got = model.predict(batch).params
        got_s = model.sample(batch, 3, seed=2)
        model.set_precision("float32")
        assert torch.equal(model.predict(batch).params, ref)  # back to the float32 numbers exactly
        assert not torch.equal(got, ref)  # bfloat16 did run
        rounded = _bf16_weights(model)
        yard, yard_s = rounded.predict(batch).params, rounded.sample(batch, 3, seed=2)
        assert 0 < _rms(yard, ref) < 0.01 * float(ref.abs().max())
        for out, want, y in ((got, ref, yard), (got_s, ref_s, yard_s)):
            assert _rms(out, want) <= 2 * _rms(y, want)
            assert float((out - want).abs().max()) <= 3 * float((y - want).abs().max())
        wrong = _perturbed(model, 2.5 * BF16_EPS).predict(batch).params
        assert _rms(wrong, ref) > 2 * _rms(yard, ref)  # the bound rejects a slightly wrong model
        assert float((wrong - ref).abs().max()) < 0.05 * float(ref.abs().max())  # which the old 5 % bound let pass


@needs_kernels
def test_bfloat16_branches_match_bfloat16_repeated_windows():
    """The shared-prefix branches and the repeated windows do the same bfloat16 products on the same rounded
    inputs: equal to float32 summation-order rounding (1e-5 m at these magnitudes, ~5 m), where bfloat16 itself is
    a hundred times further from float32 (asserted, so the tolerance is far below the effect it could hide)."""
    from trajkit.table.batch import repeat_batch

    model = _model(RRNNVel)
    batch = crowd_batch(1, 5, 8, 6, seed=1)
    futures = batch.robot_pos[0, batch.obs_len:][None].repeat(4, 1, 1)
    futures = futures + torch.linspace(0, 1, 4)[:, None, None]
    f32 = model.predict(repeat_batch(batch, 4), futures).params
    model.set_precision("bfloat16")
    a = model.predict_branches(batch, futures).params
    b = model.predict(repeat_batch(batch, 4), futures).params
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    assert float((b - f32).abs().max()) > 1e-4


def test_bfloat16_is_refused_without_the_fused_roll_out_and_for_other_models():
    model = _model(RRNNVel, fused=False)
    with pytest.raises(TrajkitError, match="fused C.. roll-out"):
        model.set_precision("bfloat16")
    with pytest.raises(TrajkitError, match="not one of"):
        model.set_precision("float16")
    ctrv = registry.get("ctrv")({})
    ctrv.set_precision("float32")
    with pytest.raises(TrajkitError, match="float32 only"):
        ctrv.set_precision("bfloat16")


@needs_kernels
def test_the_precision_is_reported_and_bf16_available():
    from trajkit.models.kernels import fused

    assert fused.ops().bf16_available()  # MKL's bfloat16 product is in this torch (x86 CPU wheel)
    model = _model(RRNNVel)
    assert model.precision == "float32"
    model.set_precision("bfloat16")
    assert model.precision == "bfloat16"
    assert registry.get("ctrv")({}).precision == "float32"
