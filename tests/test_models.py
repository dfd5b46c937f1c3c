"""CTRV against hand-computed circular motion; RED really trains (loss falls, beats zero motion); save/load,
determinism and resume of the shared training machinery; the metrics on hand-computed cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from helpers_tables import synthetic_table

from trajkit.core.errors import TrajkitError
from trajkit.eval import metrics
from trajkit.models import registry
from trajkit.models.gaussian import bivariate_nll
from trajkit.models.motion import fill_observed
from trajkit.models.training import TrainConfig, read_log
from trajkit.table.batch import Batch
from trajkit.table.windows import build_windows, spec_for_horizon, split_windows


def _batch_from_tracks(xy: np.ndarray, obs_len: int) -> Batch:
    """A Batch of one window holding the tracks xy [N, T, 2] (all present, no robot)."""
    n, t, _ = xy.shape
    return Batch(pos=torch.tensor(xy, dtype=torch.float32)[None], mask=torch.ones(1, n, t, dtype=torch.bool),
                 types=torch.zeros(1, n, dtype=torch.long), target=torch.ones(1, n, dtype=torch.bool),
                 robot_pos=torch.zeros(1, t, 2), robot_mask=torch.zeros(1, t, dtype=torch.bool),
                 obs_len=obs_len, pred_len=t - obs_len)


@pytest.fixture(scope="module")
def splits():
    table = synthetic_table(n_scenes=2, n_agents=5, duration_s=40, seed=7, robot=True)
    return split_windows(build_windows([table], spec_for_horizon(8)))


def test_ctrv_reproduces_circular_motion_by_hand():
    # agent on a circle of radius 4 m about (2, -1), 0.5 rad/s anticlockwise; a second one clockwise; a third still
    dt = 1 / 15
    t = np.arange(32 + 20) * dt
    r, omega, c = 4.0, 0.5, np.array([2.0, -1.0])
    ccw = c + r * np.stack([np.cos(0.3 + omega * t), np.sin(0.3 + omega * t)], axis=1)
    cw = c + 7.0 * np.stack([np.cos(1.0 - 0.2 * t), np.sin(1.0 - 0.2 * t)], axis=1)
    still = np.tile([5.0, 5.0], (len(t), 1))
    xy = np.stack([ccw, cw, still])
    model = registry.get("ctrv")()
    pred = model.predict(_batch_from_tracks(xy, 32))
    # hand-computed: the future of the same circles; float32 positions bound the error
    np.testing.assert_allclose(pred.mean[0, 0].numpy(), ccw[32:], atol=2e-4)
    np.testing.assert_allclose(pred.mean[0, 1].numpy(), cw[32:], atol=2e-4)
    np.testing.assert_allclose(pred.mean[0, 2].numpy(), still[32:], atol=1e-6)
    # straight line (zero turn rate): constant velocity
    line = np.stack([np.stack([1.3 * t, -0.4 * t + 2], axis=1)])
    pl = model.predict(_batch_from_tracks(line, 12))
    np.testing.assert_allclose(pl.mean[0, 0].numpy(), line[0, 12:], atol=1e-4)


class _Windows:
    """The few things CTRV's fit reads of a WindowSet, over one hand-built batch."""

    def __init__(self, batch: Batch) -> None:
        self.b, self.hz, self.data_hash = batch, 15.0, "hand"
        self.stats = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
        self.spec = type("Spec", (), {"obs_len": batch.obs_len, "pred_len": batch.pred_len})()

    def limit(self, n: int, seed: int = 0) -> _Windows:
        return self

    def batches(self, size: int):
        yield self.b

    def __len__(self) -> int:
        return 1


def test_ctrv_fit_measures_the_residual_sigmas_and_rho_by_hand(splits):
    """Two agents drive straight (CTRV's forecast: the straight line on), then leave it by k (a, b) metres at future
    step k: (0.1, 0.1) and (-0.2, -0.05). The fitted residual sigmas are then k sqrt(mean a^2) = k sqrt(0.025) and
    k sqrt(mean b^2) = k sqrt(0.00625), and rho = mean(ab) / (sigma_a sigma_b) = 0.01 / 0.0125 = 0.8 at every step;
    the NLL of each agent's truth follows in closed form (dx = a / sigma_a, dy = b / sigma_b: k cancels)."""
    obs, pred, dt = 12, 8, 1 / 15
    t = np.arange(obs + pred) * dt
    vel, start = np.array([[1.2, 0.3], [-0.5, 0.9]]), np.array([[0.0, 0.0], [5.0, -2.0]])
    off = np.array([[0.1, 0.1], [-0.2, -0.05]])
    k = np.clip(np.arange(obs + pred) - (obs - 1), 0, None)  # future step number, 0 while observed
    xy = start[:, None] + vel[:, None] * t[None, :, None] + k[None, :, None] * off[:, None]
    batch = _batch_from_tracks(xy, obs)
    model = registry.get("ctrv")()
    model.fit(_Windows(batch), None)
    steps = np.arange(1, pred + 1)
    sa, sb = math.sqrt(0.025), math.sqrt(0.00625)
    # float32 positions of a few metres: residuals good to ~1e-5 m
    np.testing.assert_allclose(model.sigma, np.stack([sa * steps, sb * steps], 1), rtol=1e-4)
    np.testing.assert_allclose(model.rho, np.full(pred, 0.8), atol=1e-4)
    params = model.predict(batch).params[0].double()  # [2, pred, 5]
    np.testing.assert_allclose(params[..., 2:4].numpy(), np.broadcast_to(model.sigma, (2, pred, 2)), rtol=1e-6)
    dx, dy, rho = off[:, 0] / sa, off[:, 1] / sb, 0.8
    want = 0.5 * (dx**2 + dy**2 - 2 * rho * dx * dy) / (1 - rho**2) \
        + np.log(2 * np.pi * sa * sb * np.sqrt(1 - rho**2))[None] + np.log(steps**2)[:, None]  # [pred, 2]
    got = metrics.nll(params, batch.pos[0, :, obs:].double(), torch.ones(2, pred, dtype=torch.bool))
    np.testing.assert_allclose(got.numpy(), want.mean(axis=0), rtol=1e-4)
    # on curved synthetic tracks the residuals grow with the horizon
    real = registry.get("ctrv")()
    real.fit(splits.train, splits.val)
    assert real.sigma.shape == (8, 2) and (np.diff(real.sigma, axis=0) > 0).all()


def test_red_trains_loss_falls_and_beats_zero_motion(splits, tmp_path):
    torch.manual_seed(0)
    model = registry.get("red")()  # the paper's position output learns slower than red_disp: 10 epochs
    cfg = TrainConfig(epochs=10, batch_size=32, max_val_windows=64, patience=10, out_dir=str(tmp_path / "run"))
    hist = model.fit(splits.train, splits.val, cfg)
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert min(h["val_loss"] for h in hist) < hist[0]["val_loss"]
    assert [h["epoch"] for h in read_log(tmp_path / "run")] == list(range(1, 11))
    test = splits.test.limit(100)
    b = test.batch(range(len(test)))
    obs = b.obs_len
    gt, m = b.pos[:, :, obs:][b.target], b.mask[:, :, obs:][b.target]
    red_ade = np.nanmean(metrics.ade(model.predict(b).mean[b.target], gt, m).numpy())
    zero = b.pos[:, :, obs - 1 : obs].expand(-1, -1, b.pred_len, -1)[b.target]
    zero_ade = np.nanmean(metrics.ade(zero, gt, m).numpy())
    assert red_ade < 0.5 * zero_ade
    # save/load round trip: same predictions, same samples
    model.save(tmp_path / "m")
    again = registry.load(tmp_path / "m")
    assert torch.equal(again.predict(b).params, model.predict(b).params)
    assert torch.equal(again.sample(b, 3, seed=4), model.sample(b, 3, seed=4))
    assert again.extra["motion_std"] == model.extra["motion_std"]


def test_training_is_deterministic_and_resume_continues(splits, tmp_path):
    base = dict(max_train_windows=96, max_val_windows=32, batch_size=32)
    a = registry.get("red")({"hidden": 16, "embed": 8})
    ha = a.fit(splits.train, splits.val, TrainConfig(epochs=3, **base))
    b = registry.get("red")({"hidden": 16, "embed": 8})
    b.fit(splits.train, splits.val, TrainConfig(epochs=2, out_dir=str(tmp_path), **base))
    c = registry.get("red")({"hidden": 16, "embed": 8})
    hc = c.fit(splits.train, splits.val, TrainConfig(epochs=3, out_dir=str(tmp_path), resume=True, **base))
    assert [h["train_loss"] for h in hc] == [h["train_loss"] for h in ha]
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, c.net.state_dict()[k])
    # a checkpoint of another config is refused
    d = registry.get("red")({"hidden": 8, "embed": 8})
    with pytest.raises(TrajkitError, match="another model, config"):
        d.fit(splits.train, splits.val, TrainConfig(epochs=3, out_dir=str(tmp_path), resume=True, **base))


def test_load_refuses_other_model_and_mismatched_weights(splits, tmp_path):
    ctrv = registry.get("ctrv")()
    ctrv.fit(splits.train, splits.val)
    ctrv.save(tmp_path / "ctrv")
    with pytest.raises(TrajkitError, match="holds a 'ctrv' model, not 'red'"):
        registry.get("red").load(tmp_path / "ctrv")
    red = registry.get("red")({"hidden": 8, "embed": 4})
    red.set_data(splits.train)
    red.save(tmp_path / "red")
    meta = json.loads((tmp_path / "red" / "model.json").read_text())
    meta["config"]["hidden"] = 16
    (tmp_path / "red" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(TrajkitError, match="weights do not fit"):
        registry.load(tmp_path / "red")
    with pytest.raises(TrajkitError, match="hiden: unknown key"):
        registry.get("red")({"hiden": 3})


def test_metrics_by_hand():
    pred = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    gt = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [2.0, 3.0]]])
    full = torch.ones(1, 3, dtype=torch.bool)
    assert metrics.ade(pred, gt, full).item() == pytest.approx((0 + 1 + 3) / 3)
    assert metrics.fde(pred, gt, full).item() == pytest.approx(3.0)
    part = torch.tensor([[True, True, False]])
    assert metrics.ade(pred, gt, part).item() == pytest.approx(0.5)
    assert math.isnan(metrics.fde(pred, gt, part).item())
    samples = torch.stack([pred, gt])
    assert metrics.min_ade(samples, gt, full).item() == pytest.approx(0.0)
    # NLL of a standard bivariate normal at its mean: log(2 pi)
    params = torch.tensor([[[0.0, 0.0, 1.0, 1.0, 0.0]]])
    assert bivariate_nll(params, torch.zeros(1, 1, 2)).item() == pytest.approx(math.log(2 * math.pi), rel=1e-6)
    d = metrics.robot_distance(torch.tensor([[[0.0, 4.9], [0.0, 5.1]]] * 2), torch.zeros(2, 2),
                               torch.tensor([True, False]))
    assert d[0].tolist() == pytest.approx([4.9, 5.1]) and torch.isinf(d[1]).all()


def test_fill_observed_uses_only_earlier_or_first_steps():
    pos = torch.tensor([[[9.0, 9.0], [1.0, 1.0], [0.0, 0.0], [3.0, 3.0]]])
    mask = torch.tensor([[False, True, False, True]])
    out = fill_observed(pos, mask)
    assert out[0, :, 0].tolist() == [1.0, 1.0, 1.0, 3.0]


def test_red_optimised_inference_equals_eager(splits):
    model = registry.get("red")({"hidden": 16, "embed": 8})
    model.fit(splits.train, splits.val, TrainConfig(epochs=1, max_train_windows=32, max_val_windows=8))
    b = splits.test.batch(range(6))
    eager = model.predict(b).params
    fast = model.optimise_inference().predict(b).params
    assert model._fast is not None
    torch.testing.assert_close(fast, eager, rtol=1e-5, atol=1e-5)


class _Payload:
    """An object whose unpickling would run code (os.system in a real attack)."""

    def __reduce__(self):
        return (print, ("unpickled!",))


def test_checkpoints_load_tensors_only(splits, tmp_path, capsys):
    base = dict(max_train_windows=64, max_val_windows=32, batch_size=32)
    m = registry.get("red")({"hidden": 8, "embed": 8})
    m.fit(splits.train, splits.val, TrainConfig(epochs=1, out_dir=str(tmp_path), **base))
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)  # what we write loads under weights_only
    ck["extra"]["evil"] = _Payload()
    torch.save(ck, tmp_path / "checkpoint.pt")
    again = registry.get("red")({"hidden": 8, "embed": 8})
    with pytest.raises(TrajkitError, match="checkpoint.pt: not a trajkit checkpoint"):
        again.fit(splits.train, splits.val, TrainConfig(epochs=2, out_dir=str(tmp_path), resume=True, **base))
    m.save(tmp_path / "model")
    torch.save({"w": _Payload()}, tmp_path / "model" / "weights.pt")
    with pytest.raises(TrajkitError, match="weights.pt: not a trajkit checkpoint"):
        registry.load(tmp_path / "model")
    assert "unpickled!" not in capsys.readouterr().out
