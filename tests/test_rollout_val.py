"""Roll-out validation (trajkit.models.rollout_val, issue 22 item 8): training scores the mean-feedback roll-out on
the validation windows every epoch, as `evaluate` scores it; the checkpoint kept is the best by the metric the config
names, recorded in the log and the checkpoint; a resume refuses a checkpoint kept by another metric; the roll-out
does not change what training draws; no validation windows is one error; the curves show the kept epoch."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table

from trajkit.cli import main
from trajkit.core.errors import TrajkitError
from trajkit.eval import metrics
from trajkit.eval.curves import find_runs, summary_markdown
from trajkit.eval.evaluation import evaluate_model
from trajkit.models import registry, rollout_val
from trajkit.models.training import CHECKPOINT_FILE, TrainConfig, read_log
from trajkit.table.schema import write_table
from trajkit.table.windows import Splits, build_windows, spec_for_horizon, split_windows

RED = {"hidden": 8, "embed": 8}
"""A small RED: seconds to train, the same loop as every torch model."""

BASE = dict(max_train_windows=64, max_val_windows=40, max_rollout_windows=24, batch_size=16, patience=0)


@pytest.fixture(scope="module")
def splits():
    table = synthetic_table(n_scenes=2, n_agents=5, duration_s=40, seed=7, robot=True)
    return split_windows(build_windows([table], spec_for_horizon(8)))


def _fit(splits, epochs=3, **kw):
    model = registry.get("red")(RED)
    history = model.fit(splits.train, splits.val, TrainConfig(epochs=epochs, **{**BASE, **kw}))
    return model, history


def test_metric_functions_are_those_of_eval_metrics():
    g = torch.Generator().manual_seed(3)
    pred, gt = torch.randn(7, 5, 2, generator=g), torch.randn(7, 5, 2, generator=g)
    mask = torch.rand(7, 5, generator=g) > 0.3
    raw = torch.randn(7, 5, 5, generator=g)
    params = torch.cat([raw[..., :2], raw[..., 2:4].exp(), raw[..., 4:].tanh()], dim=-1)
    for mine, theirs, a in ((rollout_val.ade, metrics.ade, pred), (rollout_val.fde, metrics.fde, pred),
                            (rollout_val.nll, metrics.nll, params)):
        torch.testing.assert_close(mine(a, gt, mask), theirs(a, gt, mask), equal_nan=True)


def test_rollout_validation_is_what_evaluate_scores(splits):
    model, _ = _fit(splits, epochs=1)
    val = splits.val.limit(30, seed=1)
    got = rollout_val.rollout_validation(model, val, batch_size=16, k=3, seed=5)
    recs = evaluate_model(model, val, k=0)
    assert got["rollout_agents"] == len(recs) > 0
    for field, col in (("rollout_ade", "ade_mean_fb"), ("rollout_fde", "fde_mean_fb"), ("rollout_nll", "nll")):
        assert got[field] == pytest.approx(float(recs[col].mean()), rel=1e-5), field
    assert got["rollout_sample_ade"] > 0 and got["rollout_sample_fde"] > got["rollout_sample_ade"]
    again = rollout_val.rollout_validation(model, val, batch_size=16, k=3, seed=5)
    assert {k: v for k, v in again.items() if k != "rollout_s"} == {k: v for k, v in got.items() if k != "rollout_s"}


def test_the_checkpoint_kept_is_the_best_by_the_configured_metric(splits, tmp_path):
    model, hist = _fit(splits, epochs=4, select="rollout_nll", rollout_samples=2, out_dir=str(tmp_path))
    assert hist == read_log(tmp_path)
    for h in hist:
        assert h["select"] == "rollout_nll" and h["rollout_windows"] == 24 and h["rollout_agents"] > 0
        assert all(math.isfinite(h[f]) for f in rollout_val.FIELDS) and h["val_s"] >= 0 and h["rollout_s"] > 0
    nll = [h["rollout_nll"] for h in hist]
    kept = int(np.argmin(nll))
    assert [h["best"] for h in hist] == [v < min(nll[:i], default=math.inf) for i, v in enumerate(nll)]
    # the model holds the kept epoch's weights: its roll-out scores what that epoch logged
    roll = splits.val.limit(BASE["max_val_windows"], seed=1).limit(24, seed=2)
    now = rollout_val.rollout_validation(model, roll, batch_size=16)
    assert now["rollout_nll"] == pytest.approx(nll[kept], rel=1e-6)
    ck = torch.load(tmp_path / CHECKPOINT_FILE, weights_only=True)
    assert ck["select"] == "rollout_nll" and ck["best_val"] == pytest.approx(nll[kept])


def test_selection_changes_only_the_epoch_kept(splits):
    _, by_loss = _fit(splits, epochs=3, select="val_loss")
    _, by_fde = _fit(splits, epochs=3, select="rollout_fde", rollout_samples=2)
    # the roll-out leaves the RNG as it was, so both runs train alike; only which epoch is kept may differ
    assert [h["train_loss"] for h in by_loss] == [h["train_loss"] for h in by_fde]
    assert [h["rollout_fde"] for h in by_loss] == [h["rollout_fde"] for h in by_fde]
    loss = [h["val_loss"] for h in by_loss]
    assert [h["best"] for h in by_loss] == [v < min(loss[:i], default=math.inf) for i, v in enumerate(loss)]
    _, none = _fit(splits, epochs=1, select="val_loss", max_rollout_windows=0)
    assert "rollout_fde" not in none[0] and none[0]["best"]


def test_identity_counts_the_rollout_settings_only_when_they_select():
    assert "select" not in TrainConfig(select="val_loss").identity()
    assert TrainConfig(select="val_loss", max_rollout_windows=8).identity() == TrainConfig(select="val_loss").identity()
    assert TrainConfig().identity()["select"] == rollout_val.DEFAULT_SELECT
    assert TrainConfig(max_rollout_windows=8).identity() != TrainConfig().identity()
    assert TrainConfig(rollout_samples=5).identity() == TrainConfig().identity()  # logged, never selected by


def test_resume_continues_and_refuses_another_selection(splits, tmp_path):
    _, whole = _fit(splits, epochs=3)
    _fit(splits, epochs=2, out_dir=str(tmp_path))
    _, resumed = _fit(splits, epochs=3, out_dir=str(tmp_path), resume=True)
    assert [{k: v for k, v in h.items() if not k.endswith("_s")} for h in resumed] == \
           [{k: v for k, v in h.items() if not k.endswith("_s")} for h in whole]
    with pytest.raises(TrajkitError, match=r"kept its best epoch by 'rollout_fde', this run by 'rollout_ade'"):
        _fit(splits, epochs=4, out_dir=str(tmp_path), resume=True, select="rollout_ade")


def test_bad_selection_settings_and_no_validation_windows_are_errors(splits):
    with pytest.raises(TrajkitError, match="select: input should be 'val_loss', 'rollout_ade'"):
        TrainConfig.from_dict({"select": "ade"})
    with pytest.raises(TrajkitError, match="max_rollout_windows = 0 leaves none"):
        _fit(splits, epochs=1, max_rollout_windows=0)
    with pytest.raises(TrajkitError, match="^no validation windows: the validation split is empty"):
        registry.get("red")(RED).fit(splits.train, splits.val.limit(0), TrainConfig(epochs=1, **BASE))


def test_train_without_validation_windows_is_one_line(splits, tmp_path, monkeypatch):
    import trajkit.app as app

    (tmp_path / "table").mkdir()
    write_table(synthetic_table(n_scenes=1, n_agents=4, duration_s=30, seed=2), tmp_path / "table" / "t.parquet")
    real = app.split_windows

    def no_val(ws):
        s = real(ws)
        return Splits(train=s.train, val=s.val.limit(0), test=s.test)

    monkeypatch.setattr(app, "split_windows", no_val)
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["train", "--model", "red", "--data", str(tmp_path / "table"), "--obs", "8",
                                  "--pred", "8", "--epochs", "1", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert r.output.strip().splitlines() == [
        f"trajkit: error: no validation windows: {tmp_path / 'table'} has none for 8+8 steps (the validation split "
        "is the last part of each scene's non-test frames, or the fold before the test fold), so no epoch can be "
        "chosen; use longer scenes or a shorter horizon"]
    assert not out.exists()


def test_train_says_what_it_kept_and_curves_show_it(tmp_path):
    (tmp_path / "table").mkdir()
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=30, seed=2, robot=True),
                tmp_path / "table" / "t.parquet")
    cfg = tmp_path / "red.toml"
    cfg.write_text("[model]\nhidden = 8\nembed = 8\n[train]\nbatch_size = 16\nmax_val_windows = 24\n"
                   "max_rollout_windows = 16\npatience = 0\n")
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["train", "--model", "red", "--data", str(tmp_path / "table"), "--obs", "8",
                                  "--pred", "8", "--epochs", "2", "--max-train-windows", "48", "--select",
                                  "rollout_ade", "--config", str(cfg), "--out", str(out)])
    assert r.exit_code == 0, r.output
    log = read_log(out)
    kept = min(log, key=lambda h: h["rollout_ade"])
    assert f"kept epoch {kept['epoch']} of 2 by rollout_ade {kept['rollout_ade']:.4f}: val loss" in r.output
    assert "(16 validation windows)" in r.output and "% of the training passes)" in r.output
    assert json.loads((out / "model.json").read_text())["history"] == log
    run = find_runs([out])[0]
    assert run.select == "rollout_ade" and run.best["epoch"] == kept["epoch"]
    assert f"| run | 2 | rollout_ade | {kept['epoch']} | {kept['rollout_ade']:.3f} |" in summary_markdown([run])
    r = CliRunner().invoke(main, ["curves", str(out), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_cli_offers_the_selection_metrics_of_the_loop():
    from trajkit.cli.models import SELECT_CHOICES

    assert SELECT_CHOICES == rollout_val.SELECT_CHOICES
