"""Social-LSTM: the vectorised pooling and roll-out equal a per-agent loop (position and displacement input), weights
round-trip, training learns; the displacement-input variant moves with the scene."""

from __future__ import annotations

import math

import pytest
import torch

from trajkit.models import registry
from trajkit.models.gaussian import params_from_raw
from trajkit.models.social_lstm import SocialLSTM, SocialLSTMDisplacement, SocialLSTMDisplacementOutput
from trajkit.sim.scenes import crowd_batch

SMALL = {"hidden": 16, "embed": 8, "social_embed": 8, "grid": 4, "neighbourhood": 4.0}


def reference(model, batch):
    """Raw outputs per (window, agent) [pred_len, 5] of the prediction pass, one agent and one neighbour at a time."""
    net = model.net
    mean, std = model.mean_t, model.std_t
    unit = model._unit()
    g, ext, hdim = net.grid, float(model.config["neighbourhood"]), net.hidden
    obs, pred = batch.obs_len, batch.pred_len
    out = {}
    for b in range(batch.size):
        n = batch.pos.shape[1]
        x = {(i, t): batch.pos[b, i, t] for i in range(n) for t in range(obs)}
        h = {i: torch.zeros(hdim) for i in range(n)}
        c = {i: torch.zeros(hdim) for i in range(n)}
        for t in range(obs + pred - 1):
            act = [i for i in range(n) if (batch.mask[b, i, t] if t < obs else batch.mask[b, i, obs - 1])]
            new = {}
            for i in act:
                social = torch.zeros(g * g, hdim)
                for j in act:
                    if j == i:
                        continue
                    off = x[j, t] - x[i, t]
                    cx = math.floor((float(off[0]) + ext / 2) * g / ext)
                    cy = math.floor((float(off[1]) + ext / 2) * g / ext)
                    if 0 <= cx < g and 0 <= cy < g:
                        social[cx * g + cy] += h[j]
                soc = torch.relu(net.social(social.reshape(-1)))
                if net.displacement:  # the displacement since the previous step, 0 after an absence
                    prev = t > 0 and bool(batch.mask[b, i, t - 1] if t - 1 < obs else batch.mask[b, i, obs - 1])
                    emb = torch.relu(net.embed((x[i, t] - x[i, t - 1]) / unit if prev else torch.zeros(2)))
                else:
                    emb = torch.relu(net.embed((x[i, t] - mean) / std))
                new[i] = net.cell(torch.cat([emb, soc])[None], (h[i][None], c[i][None]))
            for i, (hh, cc) in new.items():
                h[i], c[i] = hh[0], cc[0]
            if t >= obs - 1:
                for i in act:
                    raw = net.head(h[i])
                    out.setdefault((b, i), []).append(raw)
                    x[i, t + 1] = raw[:2] * std + mean if net.position_output else x[i, t] + raw[:2] * unit
    return {k: torch.stack(v) for k, v in out.items()}


def _batch():
    b = crowd_batch(2, 5, 5, 4, extent=5.0, gaps=True, seed=4)
    b.mask[1, 4] = False
    b.pos[1, 4] = 0
    return b


@pytest.mark.parametrize("cls", [SocialLSTM, SocialLSTMDisplacementOutput, SocialLSTMDisplacement])
def test_vectorised_equals_per_agent_reference(cls):
    torch.manual_seed(0)
    model = cls(SMALL)
    model.stats = {"mean": [0.3, -0.2], "std": [1.5, 2.0]}
    model.extra["motion_std"] = [0.1, 0.2]
    batch = _batch()
    with torch.no_grad():
        ref = reference(model, batch)
        pred = model.predict(batch).params
        checked = 0
        for (b, i), raw in ref.items():
            if not batch.mask[b, i, batch.obs_len - 1]:
                continue
            p = params_from_raw(raw)
            unit = model._unit()
            if model.net.position_output:  # Gaussians of the positions themselves, each axis in its own unit
                mu = p[:, :2] * model.std_t + model.mean_t
                sx, sy, rho = p[:, 2] * model.std_t[0], p[:, 3] * model.std_t[1], p[:, 4]
            else:  # of the displacements, independent steps: means, variances and the covariance add
                mu = batch.pos[b, i, batch.obs_len - 1] + torch.cumsum(p[:, :2] * unit, dim=0)
                dsx, dsy = p[:, 2] * unit[0], p[:, 3] * unit[1]
                vx, vy = torch.cumsum(dsx**2, 0), torch.cumsum(dsy**2, 0)
                sx, sy = torch.sqrt(vx), torch.sqrt(vy)
                rho = torch.cumsum(p[:, 4] * dsx * dsy, 0) / (sx * sy)
            torch.testing.assert_close(pred[b, i, :, :2], mu, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(pred[b, i, :, 2], sx, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(pred[b, i, :, 3], sy, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(pred[b, i, :, 4], rho, atol=1e-5, rtol=1e-5)
            checked += 1
        assert checked >= 6
        assert float(pred[..., 4].abs().max()) > 0.05  # rho is not trivially 0 here: its check can fail


def test_displacement_input_moves_with_the_scene():
    """Shifting a whole scene shifts the displacement variant's predictions by the same amount (it never sees where
    the scene is); the position-input SLSTM's depend on where the scene lies."""
    torch.manual_seed(0)
    batch = _batch()
    moved = _batch()
    shift = torch.tensor([40.0, -25.0])
    moved.pos = torch.where(moved.mask[..., None], moved.pos + shift, moved.pos)
    for cls, equal in ((SocialLSTMDisplacement, True), (SocialLSTM, False)):
        model = cls(SMALL)
        model.stats = {"mean": [0.3, -0.2], "std": [1.5, 2.0]}
        model.extra["motion_std"] = [0.1, 0.2]
        sel = batch.mask[:, :, batch.obs_len - 1]
        a, b = model.predict(batch).params[sel], model.predict(moved).params[sel]
        gap = (b[..., :2] - a[..., :2] - shift).abs().max()
        assert (gap < 1e-3) == equal, (cls.__name__, gap)
        if equal:
            torch.testing.assert_close(b[..., 2:], a[..., 2:], atol=1e-4, rtol=1e-4)


def test_displacement_variant_refuses_position_input():
    with pytest.raises(Exception, match="displacement-input variant"):
        SocialLSTMDisplacement({**SMALL, "input": "position"})
    with pytest.raises(Exception, match="input must be one of"):
        SocialLSTM({**SMALL, "input": "velocity"}).build()


@pytest.fixture(scope="module")
def trained():
    from tests.helpers_tables import synthetic_table
    from trajkit.models.training import TrainConfig
    from trajkit.table.windows import WindowSpec, build_windows, split_windows

    splits = split_windows(build_windows([synthetic_table(n_agents=5, duration_s=40.0)], WindowSpec(8, 6, stride=2)))
    # the displacement-output variant: the paper's position form cannot learn absolute positions from this small
    # table in a test's budget (see test_paper_form_predicts_the_next_position_itself)
    model = registry.get("slstm_disp")({**SMALL, "hidden": 32})
    model.fit(splits.train, splits.val, TrainConfig(epochs=4, batch_size=32, patience=4, seed=0))
    return model, splits


def test_paper_form_predicts_the_next_position_itself():
    """slstm (the paper's form) outputs the Gaussian of the next standardised position: its teacher-forced outputs
    are the positions the loss scores, and its roll-out feeds them back as they are."""
    torch.manual_seed(0)
    model = SocialLSTM(SMALL)
    model.stats = {"mean": [0.3, -0.2], "std": [1.5, 2.0]}
    model.extra["motion_std"] = [0.1, 0.2]
    batch = _batch()
    obs = batch.obs_len
    with torch.no_grad():
        raw, _ = model.net.run(model._inputs(batch.pos, batch.mask)[:, :, :obs], batch.pos[:, :, :obs],
                               batch.mask[:, :, :obs], 4.0, outputs_from=obs - 1)
        first = params_from_raw(raw)[:, :, 0]
        pred = model.predict(batch).params
    sel = batch.mask[:, :, obs - 1]
    torch.testing.assert_close(pred[:, :, 0, :2][sel], (first[..., :2] * model.std_t + model.mean_t)[sel])
    torch.testing.assert_close(pred[:, :, 0, 2:4][sel], (first[..., 2:4] * model.std_t)[sel])


def test_training_lowers_loss_and_beats_standing_still(trained):
    model, splits = trained
    losses = [h["train_loss"] for h in model.history]
    assert losses[-1] < losses[0]
    test = splits.test.batch(range(len(splits.test)))
    fut = test.pos[:, :, test.obs_len :]
    sel = test.target[..., None] & test.mask[:, :, test.obs_len :]
    err = torch.linalg.vector_norm(model.predict(test).mean - fut, dim=-1)[sel].mean()
    still = torch.linalg.vector_norm(test.pos[:, :, test.obs_len - 1 : test.obs_len] - fut, dim=-1)[sel].mean()
    assert err < still


def test_save_load_round_trip(trained, tmp_path):
    model, splits = trained
    batch = splits.test.batch(range(min(6, len(splits.test))))
    model.save(tmp_path / "s")
    loaded = registry.load(tmp_path / "s")
    assert isinstance(loaded, SocialLSTM) and loaded.stats == model.stats
    torch.testing.assert_close(loaded.predict(batch).params, model.predict(batch).params, rtol=0, atol=0)
    torch.testing.assert_close(loaded.sample(batch, 5, seed=2), model.sample(batch, 5, seed=2), rtol=0, atol=0)
