"""The paper's forms (issue 12): the loss spans the predicted steps only, RRNN-Pos outputs absolute positions, and
the evaluation scores sampled roll-outs (seeded) on one agent set for ADE and FDE."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_response_rnn import _mixed_batch, _model
from trajkit.models import registry
from trajkit.models.gaussian import params_from_raw
from trajkit.models.response_rnn import RRNNPos, RRNNVel
from trajkit.models.response_rnn import model as rrnn_model
from trajkit.models.response_rnn.graph import batch_graph, node_index
from trajkit.models.social_lstm import SocialLSTM
from trajkit.sim.scenes import crowd_batch


def _perturbing(monkeypatch, module, step_axis: int, obs_len: int):
    """Wrap `module.bivariate_nll` so that the targets of the observed steps (outputs t < obs_len - 1 predict the
    observed steps t + 1) are moved by 3 units: only the loss's targets change, never the network's inputs."""
    real = module.bivariate_nll

    def moved(params, target):
        target = target.clone()
        idx = [slice(None)] * target.dim()
        idx[step_axis] = slice(0, obs_len - 1)
        target[tuple(idx)] += 3.0
        return real(params, target)

    monkeypatch.setattr(module, "bivariate_nll", moved)


def _slstm(**config):
    torch.manual_seed(0)
    m = SocialLSTM({"hidden": 16, "embed": 8, "social_embed": 8, "grid": 4, "neighbourhood": 4.0, **config})
    m.stats = {"mean": [0.3, -0.2], "std": [1.5, 2.0]}
    m.extra["motion_std"] = [0.1, 0.2]
    return m


@pytest.mark.parametrize("make,module,axis,batch", [
    (lambda **c: _model(RRNNVel, **c), rrnn_model, 0, _mixed_batch),
    (lambda **c: _model(RRNNPos, **c), rrnn_model, 0, _mixed_batch),
    (_slstm, __import__("trajkit.models.social_lstm", fromlist=["x"]), 2, lambda: crowd_batch(2, 4, 5, 4, seed=3)),
])
def test_paper_loss_ignores_the_observed_steps_targets(make, module, axis, batch, monkeypatch):
    b = batch()
    for steps in ("future", "all"):
        model = make(loss_steps=steps)
        with torch.no_grad():
            plain, n_plain = model.loss_terms(b)
            with monkeypatch.context() as mp:
                _perturbing(mp, module, axis, b.obs_len)
                moved, n_moved = model.loss_terms(b)
        assert n_plain == n_moved
        if steps == "future":  # the paper: only t_obs+1 .. t_pred count
            torch.testing.assert_close(moved, plain, rtol=0, atol=0)
        else:
            assert float(moved) > float(plain) + 1.0
    # the future span counts only the predicted steps' transitions, and the first predicted step is in it
    n_future = make(loss_steps="future").loss_terms(b)[1]
    n_all = make(loss_steps="all").loss_terms(b)[1]
    assert 0 < int(n_future) < int(n_all)
    model = make(loss_steps="future")
    with torch.no_grad():
        plain = model.loss_terms(b)[0]
        for first in (b.obs_len - 1, b.pos.shape[2] - 2):  # outputs predicting t_obs+1 and t_pred
            with monkeypatch.context() as mp:
                real = module.bivariate_nll

                def one(params, target, first=first, real=real):
                    target = target.clone()
                    idx = [slice(None)] * target.dim()
                    idx[axis] = first
                    target[tuple(idx)] += 3.0
                    return real(params, target)

                mp.setattr(module, "bivariate_nll", one)
                assert float(model.loss_terms(b)[0]) > float(plain) + 1e-3, first


def test_rrnn_pos_outputs_absolute_positions_and_the_variant_a_step():
    batch = _mixed_batch()
    obs = batch.obs_len
    for residual in (False, True):
        model = _model(RRNNPos, residual=residual)
        args = model._args()
        with torch.no_grad():
            gi = batch_graph(batch, args["lookup"], model.net.n_types, args["mean"], args["std"], obs,
                             args["radius"], False, model.net.impl, args["vscale"])
            raw, _ = gi.run(model.net, outputs_from=obs - 1)
            rows, wb, wi = node_index(gi.plan)
            p = params_from_raw(raw[:, rows])[0]  # the first predicted step, standardised
            first = model.predict(batch).params[wb, wi, 0, :2]
        if residual:  # the current position plus a step in velocity units
            expect = batch.pos[wb, wi, obs - 1] + p[:, :2] * torch.tensor(model.extra["motion_std"])
        else:  # the paper (Eq. 9): the network's output is the position itself
            expect = p[:, :2] * model.std_t + model.mean_t
        here = batch.mask[wb, wi, obs - 1]  # agents gone at the last observed step are not predicted
        assert int(here.sum()) >= 4
        torch.testing.assert_close(first[here], expect[here], atol=1e-5, rtol=1e-5)
    assert registry.get("rrnn_pos")().config["residual"] is False
    assert registry.get("rrnn_pos_res")().config["residual"] is True


@pytest.fixture(scope="module")
def red_windows():
    from helpers_tables import synthetic_table

    from trajkit.models.training import TrainConfig
    from trajkit.table.windows import WindowSpec, build_windows, split_windows

    splits = split_windows(build_windows([synthetic_table(n_scenes=1, n_agents=6, duration_s=30, seed=3)],
                                         WindowSpec(8, 8, stride=4)))
    # a sampler (issue 22: red and red_disp are deterministic, scored on their one prediction): red_sampled with
    # the displacement output, the form and scoring red_disp had before
    model = registry.get("red_sampled")({"hidden": 16, "embed": 8, "output": "displacement"})
    model.fit(splits.train, splits.val, TrainConfig(epochs=2, batch_size=32, seed=0))
    return model, splits.test


def test_sampled_roll_outs_are_seeded_and_differ_from_the_mean_roll_out(red_windows):
    from trajkit.eval.evaluation import evaluate_model

    model, test = red_windows
    a = evaluate_model(model, test, k=5, seed=3)
    b = evaluate_model(model, test, k=5, seed=3)
    c = evaluate_model(model, test, k=5, seed=4)
    pd_cols = ["ade", "fde", "min_ade", "min_fde", "ade_mean_fb", "fde_mean_fb"]
    np.testing.assert_array_equal(a[pd_cols].to_numpy(), b[pd_cols].to_numpy())  # same seed, same numbers
    assert not np.array_equal(a["ade"].to_numpy(), c["ade"].to_numpy())  # another seed, other draws
    assert (a["ade"] != a["ade_mean_fb"]).all()  # the stochastic roll-outs are not the mean roll-out
    assert (a["min_ade"] <= a["ade"] + 1e-9).all()
    # k = 0: no sampling, so the paper's columns are undefined and the mean-feedback ones remain
    z = evaluate_model(model, test, k=0)
    assert z["ade"].isna().all() and np.isfinite(z["ade_mean_fb"]).all()


def test_ade_and_fde_score_the_same_agents(red_windows):
    """A target absent at the final step is not scored at all (it would count in ADE and not in FDE)."""
    from trajkit.eval.evaluation import evaluate_model

    model, test = red_windows
    full = evaluate_model(model, test, k=2)
    assert np.isfinite(full[["ade", "fde", "ade_mean_fb", "fde_mean_fb"]].to_numpy()).all()
    b = test.batch(range(len(test)))
    assert len(full) == int((b.target & b.mask[:, :, -1]).sum())
    # a target leaving before the final step is not scored: agent slot 0 leaves one step early in every window
    b.mask[:, 0, -1] = False

    class One:  # the windows as one batch, with slot 0 leaving early
        hz = test.hz

        def batches(self, size):
            yield b

        def n_batches(self, size):
            return 1

    left = evaluate_model(model, One(), k=2)
    assert b.target[:, 0].any() and len(left) == int((b.target & b.mask[:, :, -1]).sum()) < len(full)
    assert np.isfinite(left[["ade", "fde"]].to_numpy()).all()


def test_paper_protocol_records_its_departures_and_refuses_no_sampling(tmp_path):
    from click.testing import CliRunner

    from trajkit.cli import main
    from trajkit.eval.benchmark import BenchConfig, paper_departures

    assert paper_departures(BenchConfig(data="x", models=["red"], protocol="paper")) == []
    assert paper_departures(BenchConfig(data="x", models=["red"], protocol="paper", epochs=2, k=5,
                                        max_train_windows=100)) == ["--epochs 2", "--max-train-windows 100", "--k 5"]
    assert paper_departures(BenchConfig(data="x", models=["red"])) is None  # folds: no claim to be the paper's
    r = CliRunner().invoke(main, ["bench", "--models", "red", "--data", str(tmp_path), "--protocol", "paper",
                                  "--k", "0", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--k must be at least 1" in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_models_lists_paper_rows_then_labelled_variants():
    names = registry.paper_then_variants()
    paper = [n for n in names if registry.base_of(n) is None]
    assert paper == ["ctrv", "red", "rrnn_vel", "rrnn_pos", "slstm"]
    assert names[: len(paper)] == paper
    for n in names[len(paper):]:  # every variant says what differs in its display name
        assert registry.base_of(n) in names and "(" in registry.get(n).display_name


def test_learning_curves_command(tmp_path):
    import json

    from click.testing import CliRunner

    from trajkit.cli import main

    cache = tmp_path / "models"
    for name, vals in (("red-o12p8-0123456789abcdef", [3.0, 2.0, 2.5]), ("slstm-o12p8-fedcba9876543210", [3, 2, 1])):
        (cache / name).mkdir(parents=True)
        (cache / name / "train_log.jsonl").write_text("".join(
            json.dumps({"epoch": i + 1, "train_loss": v + 0.1, "val_loss": v}) + "\n" for i, v in enumerate(vals)))
    r = CliRunner().invoke(main, ["curves", str(cache), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # logs from before roll-out validation: kept by the validation loss, no roll-out figures
    assert "| red-o12p8 | 3 | val_loss | 2 | 2.000 | 2.500 | 2.000 | – / – | no better in the last 1 epoch |" \
        in r.output
    assert "| slstm-o12p8 | 3 | val_loss | 3 | 1.000 | 1.000 | 1.000 | – / – | not yet: best at the last epoch |" \
        in r.output
    from trajkit.eval.curves import Run, summary_markdown

    stopped = [{"epoch": i + 1, "train_loss": 1.0, "val_loss": v, "converged": i == 3}
               for i, v in enumerate([3, 1, 2, 2])]
    assert "| converged (plateau rule) |" in summary_markdown([Run("rule", stopped)])  # the campaign's stop
    going = [dict(e, converged=False) for e in stopped]  # a run still going, or stopped by hand
    assert "| no better in the last 2 epochs |" in summary_markdown([Run("going", going)])
    resumed = stopped + [dict(stopped[-1], epoch=5, converged=False)]  # resumed under a looser rule: going on
    assert "| no better in the last 3 epochs |" in summary_markdown([Run("resumed", resumed)])
    nan = [dict(e, val_loss=float("nan"), converged=False) for e in stopped]
    assert "| no finite val_loss: no epoch kept |" in summary_markdown([Run("diverged", nan)])
    (cache / "red-o12p8-0123456789abcdef" / "train_log.jsonl").write_text('{"epoch": 1}\n')
    r = CliRunner().invoke(main, ["curves", str(cache), "--out", str(tmp_path / "d.png")])
    assert r.exit_code == 2 and "train_log.jsonl:1: not a training-log line" in r.output
    assert not (tmp_path / "d.png").exists()
    r = CliRunner().invoke(main, ["curves", str(tmp_path / "c.png"), "--out", str(tmp_path / "e.png")])
    assert r.exit_code == 2 and "no train_log.jsonl" in r.output


@pytest.mark.parametrize("name", ["rrnn_vel", "slstm_disp"])
def test_the_paper_ade_is_the_mean_over_roll_outs_that_feed_back_draws(name, monkeypatch):
    """evaluate_model's ade/fde are the means of the k sampled roll-outs' errors; each roll-out feeds back its own
    draws, so a sampled path's later steps depend on its earlier draws (it is no independent draw per step)."""
    from trajkit.eval import metrics
    from trajkit.eval.evaluation import evaluate_model

    model = _model(RRNNVel) if name == "rrnn_vel" else _slstm(output="displacement")
    b = _mixed_batch() if name == "rrnn_vel" else crowd_batch(3, 4, 5, 6, seed=3)
    b.dataset, b.scene = ["synth"] * b.size, ["s"] * b.size  # generated batches carry no provenance
    b.start_frame = torch.zeros(b.size, dtype=torch.long)
    b.agent_id = torch.arange(b.pos.shape[1]).expand(b.size, -1).clone()

    class One:
        hz = b.hz

        def batches(self, size):
            yield b

        def n_batches(self, size):
            return 1

    model.horizon = {"obs_len": b.obs_len, "pred_len": b.pred_len, "hz": b.hz}
    rec = evaluate_model(model, One(), k=6, seed=11)
    with torch.no_grad():
        s = model.sample(b, 6, seed=11)
    sel = b.target & b.mask[:, :, -1]
    gt, fm = b.pos[:, :, b.obs_len:][sel], b.mask[:, :, b.obs_len:][sel]
    want = torch.stack([metrics.ade(x[sel], gt, fm) for x in s]).mean(0).numpy()
    np.testing.assert_allclose(rec["ade"].to_numpy(), want, rtol=1e-5, atol=1e-6)

    # fed back, with the noise chosen here: none at any step but the first, z0 there
    from trajkit.models import gaussian, social_lstm
    from trajkit.models.response_rnn import net as rrnn_net

    def noise_only_first(z0):
        def roll_noise(shape, sample, generator, like):
            if not sample or not shape[0]:
                return None
            z = torch.zeros((*shape, 2), dtype=like.dtype)
            z[0] = z0
            return z

        def draw(params, generator, z=None):  # the last step's own draw: none
            return gaussian.draw(params, generator, torch.zeros((*params.shape[:-1], 2)) if z is None else z)

        for mod in (social_lstm, rrnn_net):
            monkeypatch.setattr(mod, "roll_noise", roll_noise)
        for mod in (social_lstm, rrnn_net, rrnn_model):
            monkeypatch.setattr(mod, "draw", draw)

    with torch.no_grad():
        mean = model.predict(b).params[:, :, :, :2]
        noise_only_first(torch.zeros(2))
        zero = model.sample(b, 2, seed=0)
        z0 = torch.tensor([2.0, -1.5])
        noise_only_first(z0)
        moved = model.sample(b, 2, seed=0)
    torch.testing.assert_close(zero, mean.expand_as(zero), atol=1e-6, rtol=0)  # no noise: the mean roll-out
    p0 = model.predict(b).params[:, :, 0]  # step 0: the draw mu + L z0 of the first predicted Gaussian
    first = torch.stack([p0[..., 0] + p0[..., 2] * z0[0],
                         p0[..., 1] + p0[..., 3] * (p0[..., 4] * z0[0] + torch.sqrt(1 - p0[..., 4] ** 2) * z0[1])], -1)
    torch.testing.assert_close(moved[:, :, :, 0][:, sel], first.expand_as(moved[:, :, :, 0])[:, sel], atol=1e-5,
                               rtol=0)
    # no noise after step 0, yet every later step stays off the mean roll-out (both models predict steps from the
    # fed-back position, so the offset carries on; independent per-step draws would put the later steps back on
    # the mean roll-out, offset 0)
    off = (moved - mean).norm(dim=-1)[:, sel]  # [2, targets, pred_len]
    assert bool((off[..., 1:] > 0.5 * off[..., :1]).all()) and float(off[..., 0].min()) > 0.1
    # and the step after it differs from the mean roll-out's step: the network was fed the draw (draws summed along
    # the path without feeding them back give the same step to float32 rounding, < 1e-6 m here; fed back, each
    # target's step changes by 8e-5 m or more)
    step = moved[:, :, :, 1] - moved[:, :, :, 0]
    assert float((step - (mean[:, :, 1] - mean[:, :, 0])).norm(dim=-1)[:, sel].min()) > 2e-5


def test_a_model_saved_before_the_paper_forms_loads_as_what_it_was(tmp_path):
    """A model.json without the keys issue 12 added loads with the form it was trained with (legacy_config)."""
    import json

    model = registry.get("red_disp")({"hidden": 8, "embed": 4})
    model.net = model.build()
    model.horizon = {"obs_len": 5, "pred_len": 4, "hz": 15.0}
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    meta["name"] = "red"
    del meta["config"]["output"]  # as written before the key existed
    (tmp_path / "m" / "model.json").write_text(json.dumps(meta))
    assert registry.load(tmp_path / "m").config["output"] == "displacement"
    assert registry.get("red")().config["output"] == "position"  # a new one is the paper's
