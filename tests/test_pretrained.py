"""Pretrained weights by name (issue 24 item 3) and `evaluate --split all` (item 6): a small campaign run packaged
into a temporary pretrained root (TRAJKIT_PRETRAINED: never the repository's zoo/) loads by name as it loads by
folder, is scored by `evaluate`, `bench` and `respond` by name, listed by `models --pretrained`; float16 packaging
records its measured change and is refused above 1 mm; the 30 MB limit holds; `ctrv` loads by name without weights;
an unknown name is one line listing the known ones; `--split all` cuts windows across fold boundaries."""

from __future__ import annotations

import json

import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table

import trajkit
from trajkit.app import campaign as cp
from trajkit.app import pretrained_pack, split_windows_of
from trajkit.app.response_eval import model_labels
from trajkit.cli import main
from trajkit.models import pretrained, registry
from trajkit.table.schema import write_table
from trajkit.table.windows import WindowSpec, load_windows, split_windows

SMALL = {"max_train_windows": 48, "max_val_windows": 24, "max_rollout_windows": 16, "batch_size": 16}
NAME = "red@synth_h8"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A finished campaign of RED (one epoch) and CTRV on a small table with a robot: (table folder, state)."""
    tmp = tmp_path_factory.mktemp("pre")
    table = tmp / "table"
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), table / "t.parquet")
    path = tmp / "c.toml"
    path.write_text(f"""[campaign]
name = "t"
out = "{tmp / 'state'}"
max_epochs = 1
min_steps = 1
k = 2
max_test_windows = 24

[[grid]]
models = ["red", "ctrv"]
datasets = {{ synth = "{table}" }}
horizons = [8]
train = {{ {", ".join(f"{k} = {v}" for k, v in SMALL.items())} }}
cap_reason = "seconds per test"
""")
    cp.run_campaign(path)
    return table, tmp / "state"


@pytest.fixture
def root(tmp_path, monkeypatch, runs):
    """A pretrained root holding the RED run as red@synth_h8 (float32), set as TRAJKIT_PRETRAINED."""
    monkeypatch.setenv(pretrained.ENV, str(tmp_path / "pre"))
    pretrained_pack.package_run(runs[1] / "red@synth_h8_f0_s0")
    return tmp_path / "pre"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _batch(table):
    return next(load_windows(table, WindowSpec(12, 8)).limit(8, seed=0).batches(8))


def test_load_by_name_is_load_by_folder(root, runs):
    table, state = runs
    by_name, by_folder = trajkit.load(NAME), registry.load(state / "red@synth_h8_f0_s0" / "model")
    batch = _batch(table)
    with torch.no_grad():
        torch.testing.assert_close(by_name.predict(batch).params, by_folder.predict(batch).params, rtol=0, atol=0)
    card = json.loads((root / NAME / "card.json").read_text())
    assert card["model"] == "red" and card["dataset"] == "synth" and card["fold"] == 0 and card["seed"] == 0
    assert card["horizon"]["obs_len"] == 12 and card["horizon"]["pred_len"] == 8 and card["precision"] == "float32"
    assert card["steps"] > 0 and card["windows_seen"] > 0 and card["converged"] in (True, False) and card["commit"]
    for key in ("ade", "fde", "ade_mean_fb", "fde_mean_fb", "min_ade", "min_fde", "nll", "col_i", "col_ii"):
        assert card["test"][key] is not None, key
    assert "RED" in (root / NAME / "card.md").read_text()
    listed = _run("models", "--pretrained")
    assert listed.exit_code == 0 and f"{NAME}\tsynth\t12+8\t" in listed.output and "MB" in listed.output


def test_evaluate_by_name_scores_what_the_campaign_scored(root, runs, tmp_path):
    table, state = runs
    r = _run("evaluate", "--model", NAME, "--data", table, "--k", 2, "--max-windows", 24, "--out", tmp_path / "e")
    assert r.exit_code == 0, r.output
    got = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    want = json.loads((state / "red@synth_h8_f0_s0" / "eval" / "evaluation.json").read_text())
    assert got["rows"] == want["rows"] and got["model_source"] == {"spec": NAME, "kind": "pretrained"}
    r = _run("evaluate", "--model", NAME, "--data", table, "--split", "all", "--k", 2, "--max-windows", 24,
             "--out", tmp_path / "a")  # the "done when" command
    assert r.exit_code == 0 and "across fold boundaries" in r.output, r.output


def test_unknown_names_are_one_line_listing_the_known_ones(root, runs):
    for bad, why in (("red@nowhere", "no pretrained model 'red@nowhere'"), ("rrnn_vel", "needs trained weights"),
                     ("nonsense", "not a model folder or a model name")):
        r = _run("evaluate", "--model-dir", bad, "--data", runs[0])
        assert r.exit_code == 2 and why in r.output and "Traceback" not in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1 and NAME in r.output and "without weights: ctrv" in r.output


def test_nothing_shipped_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv(pretrained.ENV, str(tmp_path / "empty"))
    r = _run("models", "--pretrained")
    assert r.exit_code == 0 and "no pretrained weights shipped yet" in r.output


def test_ctrv_by_name_needs_no_fit(runs, tmp_path):
    """CTRV by name predicts what the fitted one does (its sigmas give the NLL only), and says it is unfitted."""
    table, state = runs
    r = _run("evaluate", "--model", "ctrv", "--obs", 12, "--pred", 8, "--data", table, "--out", tmp_path / "n")
    assert r.exit_code == 0, r.output
    assert "loaded by name without a fit" in r.output
    fitted = _run("evaluate", "--model", state / "ctrv@synth_h8_f0_s0" / "model", "--data", table, "--out",
                  tmp_path / "f")
    assert fitted.exit_code == 0 and "loaded by name" not in fitted.output
    by_name, fit = (json.loads((tmp_path / d / "evaluation.json").read_text())["rows"][0] for d in "nf")
    assert by_name["ade"] == pytest.approx(fit["ade"]) and by_name["fde"] == pytest.approx(fit["fde"])
    assert by_name["nll"] != pytest.approx(fit["nll"])
    assert trajkit.load("ctrv").horizon == {"obs_len": 20, "pred_len": 12}  # the default: the paper's 20+12
    r = _run("evaluate", "--model", state / "ctrv@synth_h8_f0_s0" / "model", "--obs", 20, "--data", table)
    assert r.exit_code == 2 and "trained for 12+8 steps" in r.output


def test_by_name_models_take_the_horizon_of_the_others(root):
    models = model_labels([NAME, "ctrv"])
    assert models["ctrv"].horizon == {"obs_len": 12, "pred_len": 8}


def test_respond_and_bench_by_name(root, runs, tmp_path):
    table, _ = runs
    r = _run("respond", "--model", NAME, "--data", table, "--scene", "scene0", "--at", 10, "--k", 0,
             "--paths", "actual,keep", "--out", tmp_path / "r")
    assert r.exit_code == 0, r.output
    r = _run("bench", "--models", f"{NAME},ctrv", "--data", table, "--horizons", 8, "--quick", "--k", 2,
             "--out", tmp_path / "b")
    assert r.exit_code == 0, r.output
    assert "RED (pretrained synth_h8)" in r.output
    cached = [p.name for p in (tmp_path / "b" / "models").iterdir()]
    assert cached and all(n.startswith("ctrv-") for n in cached)  # the pretrained model was scored, not trained
    r = _run("bench", "--models", NAME, "--data", table, "--horizons", 12, "--out", tmp_path / "b12")
    assert r.exit_code == 2 and "trained for 12+8 steps" in r.output


def test_half_precision_records_its_measured_change(runs, tmp_path, monkeypatch):
    run = runs[1] / "red@synth_h8_f0_s0"
    line = pretrained_pack.package_run(run, half=True, root=tmp_path / "h", max_windows=40)
    assert "float16" in line
    card = json.loads((tmp_path / "h" / NAME / "card.json").read_text())
    half = card["half_precision"]
    assert card["precision"] == "float16" and half["windows"] == 40
    assert 0 <= half["ade_change_m"] < 1e-3 and 0 <= half["fde_change_m"] < 1e-3
    state = torch.load(tmp_path / "h" / NAME / "weights.pt", weights_only=True)
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float16}
    monkeypatch.setenv(pretrained.ENV, str(tmp_path / "h"))
    with torch.no_grad():
        torch.testing.assert_close(trajkit.load(NAME).predict(_batch(runs[0])).params,
                                   registry.load(run / "model").predict(_batch(runs[0])).params, rtol=0, atol=5e-3)
    monkeypatch.setattr(pretrained_pack, "HALF_LIMIT_M", 0.0)  # any change is then too much
    with pytest.raises(trajkit.TrajkitError, match="without --half"):
        pretrained_pack.package_run(run, name="red@other", half=True, root=tmp_path / "h", max_windows=40)
    assert not (tmp_path / "h" / "red@other").exists()


def test_the_size_limit_holds_over_every_shipped_model(root, runs, monkeypatch):
    size = pretrained.folder_bytes(root / NAME)
    monkeypatch.setattr(pretrained, "SIZE_LIMIT_BYTES", int(1.5 * size))  # room for one model, not two
    r = _run("package-pretrained", runs[1] / "red@synth_h8_f0_s0", "--name", "red@second")
    assert r.exit_code == 2 and "over the" in r.output and "MB limit" in r.output, r.output
    assert not (root / "red@second").exists() and (root / NAME / "card.json").is_file()
    r = _run("package-pretrained", runs[1] / "red@synth_h8_f0_s0")
    assert r.exit_code == 2 and "--replace" in r.output
    r = _run("package-pretrained", runs[1] / "red@synth_h8_f0_s0", "--replace")  # replacing counts it once
    assert r.exit_code == 0, r.output


def test_split_all_crosses_fold_boundaries(tmp_path):
    """Three short scenes fall back to time folds (5 per scene, 36 frames each): a 20+12 window fits few folds;
    --split all cuts every window of the table, --split test is the training split's test fold as before."""
    write_table(synthetic_table(n_scenes=3, n_agents=3, duration_s=12, seed=1), tmp_path / "t" / "t.parquet")
    data = tmp_path / "t"
    inside = load_windows(data, WindowSpec(20, 12))
    every = split_windows_of(data, 20, 12, "all")
    assert len(every) > len(inside) and not every.spec.within_fold
    r = _run("evaluate", "--model", "ctrv", "--data", data, "--split", "all")
    assert r.exit_code == 0 and f"({len(every)} windows, 20+12 steps" in r.output and "across fold" in r.output
    test = split_windows(inside).test
    r = _run("evaluate", "--model", "ctrv", "--data", data, "--split", "test")
    assert r.exit_code == 0 and f"on test ({len(test)} windows, 20+12 steps" in r.output, r.output
    assert len(split_windows_of(data, 20, 12, "test")) == len(test)


def test_a_run_without_weights_packages_too(root, runs):
    """A fitted CTRV run (sigmas in model.json, no weights.pt) ships and loads by name with its fitted sigmas."""
    pretrained_pack.package_run(runs[1] / "ctrv@synth_h8_f0_s0")
    card = json.loads((root / "ctrv@synth_h8" / "card.json").read_text())
    assert card["num_params"] == 0 and card["converged"] is None
    assert not (root / "ctrv@synth_h8" / "weights.pt").exists()
    assert len(trajkit.load("ctrv@synth_h8").sigma) == 8
    with pytest.raises(trajkit.TrajkitError, match="drop --half"):
        pretrained_pack.package_run(runs[1] / "ctrv@synth_h8_f0_s0", name="ctrv@h", half=True)


def test_the_best_seed_of_a_campaign_ships_under_the_name(runs, tmp_path, monkeypatch):
    """`trajkit campaign package`: of several finished seeds the best roll-out validation ships; CTRV (no weights)
    is not packaged (it loads by name)."""
    import shutil

    table, state = runs
    shutil.copytree(state, tmp_path / "state")
    s0, s1 = tmp_path / "state" / "red@synth_h8_f0_s0", tmp_path / "state" / "red@synth_h8_f0_s1"
    shutil.copytree(s0, s1)
    rec = json.loads((s1 / "run.json").read_text())
    rec.update(id=s1.name, seed=1, best_select_value=rec["best_select_value"] / 2)  # seed 1 validated better
    (s1 / "run.json").write_text(json.dumps(rec))
    camp = (state.parent / "c.toml").read_text().replace(str(state), str(tmp_path / "state"))
    (tmp_path / "c.toml").write_text(camp.replace("horizons = [8]", "horizons = [8]\nseeds = [0, 1]"))
    assert pretrained_pack.best_seeds(tmp_path / "c.toml") == {NAME: s1}
    r = _run("campaign", "package", tmp_path / "c.toml", "--root", tmp_path / "pre")
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"packaged {s1} as {NAME}") and "ctrv" not in r.output
    assert json.loads((tmp_path / "pre" / NAME / "card.json").read_text())["seed"] == 1
    rec.update(best_select_value=rec["best_select_value"] * 4)  # now seed 0 is the better one: it replaces seed 1
    (s1 / "run.json").write_text(json.dumps(rec))
    assert _run("campaign", "package", tmp_path / "c.toml", "--root", tmp_path / "pre").exit_code == 0
    assert json.loads((tmp_path / "pre" / NAME / "card.json").read_text())["seed"] == 0
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "pre").rglob("*"))
    monkeypatch.setattr(pretrained, "SIZE_LIMIT_BYTES", 10)  # every model refused: nothing may change
    rec.update(best_select_value=rec["best_select_value"] / 8)
    (s1 / "run.json").write_text(json.dumps(rec))
    r = _run("campaign", "package", tmp_path / "c.toml", "--root", tmp_path / "pre")
    assert r.exit_code == 2 and "MB limit" in r.output and "Traceback" not in r.output, r.output
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "pre").rglob("*")) == before
    assert json.loads((tmp_path / "pre" / NAME / "card.json").read_text())["seed"] == 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".pre.")]
