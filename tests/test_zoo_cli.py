"""`trajkit train`, `evaluate`, `bench`: real runs on a small synthetic table, and each bad input as one clear error
(exit code 2, no traceback, no partial output)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import click
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table, synthetic_tracks

from trajkit.cli import main
from trajkit.models import registry
from trajkit.table.schema import ARROW_SCHEMA, write_table
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, load_windows, split_windows

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str):
    return CliRunner().invoke(main, list(args))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("table")
    write_table(synthetic_table(n_scenes=1, n_agents=5, duration_s=40, seed=5, robot=True), d / "synth.parquet")
    return d


def test_train_then_evaluate(data, tmp_path):
    out = tmp_path / "red"
    r = _run("train", "--model", "red", "--data", str(data), "--obs", "12", "--pred", "8", "--out", str(out),
             "--epochs", "2", "--max-train-windows", "128")
    assert r.exit_code == 0, r.output
    assert "saved to" in r.output
    assert {"model.json", "weights.pt", "checkpoint.pt", "train_log.jsonl"} <= {p.name for p in out.iterdir()}
    r = _run("evaluate", "--model-dir", str(out), "--data", str(data), "--k", "5", "--out", str(tmp_path / "ev"))
    assert r.exit_code == 0, r.output
    assert "| synth | all |" in r.output and "| synth | within 5 m |" in r.output
    assert "type=pedestrian" in r.output
    rows = json.loads((tmp_path / "ev" / "evaluation.json").read_text())["rows"]
    # the headline ADE / FDE recomputed here from the saved model's predictions on the test windows (RED is
    # deterministic: one forecast, scored on the targets present at the last predicted step)
    model = registry.load(out)
    errs = []
    for b in split_windows(load_windows(data, WindowSpec(12, 8))).test.batches(64):
        sel = b.target & b.mask[:, :, -1]
        d = (model.predict(b).mean - b.pos[:, :, b.obs_len:]).norm(dim=-1)[sel]  # [targets, 8] metres
        m = b.mask[:, :, b.obs_len:][sel]
        errs += [(float(d[i][m[i]].mean()), float(d[i, -1])) for i in range(len(d))]
    ade, fde = (sum(e[j] for e in errs) / len(errs) for j in (0, 1))
    assert rows[0]["group"] == "all" and rows[0]["agents"] == len(errs) > 0
    assert rows[0]["ade"] == pytest.approx(ade, rel=1e-5) and rows[0]["fde"] == pytest.approx(fde, rel=1e-5)
    again = _run("evaluate", "--model-dir", str(out), "--data", str(data), "--k", "5")
    assert again.output == r.output  # seeded: identical metrics


def test_bench_quick_prints_table1_and_caches(data, tmp_path):
    # every registered model through bench and its cache, each on a small budget (one epoch of 64 windows, 32 test
    # windows, 2 draws): the point is that every row is trained, scored and cached, not how well
    args = ["bench", "--models", "all", "--data", str(data), "--horizons", "8", "--quick", "--epochs", "1",
            "--max-train-windows", "64", "--max-val-windows", "32", "--max-test-windows", "32", "--k", "2",
            "--out", str(tmp_path)]
    r = _run(*args)
    assert r.exit_code == 0, r.output
    for name in registry.names():
        assert f"| {registry.get(name).display_name} | " in r.output
    assert (tmp_path / "table1.md").read_text().splitlines()[0].startswith("| Model | synth 8 ADE | synth 8 FDE |")
    table = pd.read_csv(tmp_path / "table1.csv")
    assert len(table) == len(registry.names()) and (table["synth 8 ADE"] > 0).all()
    report = json.loads((tmp_path / "table1.json").read_text())
    assert not any(t["cached"] for t in report["timings"])
    again = _run(*args)
    assert again.exit_code == 0, again.output
    report2 = json.loads((tmp_path / "table1.json").read_text())
    assert all(t["cached"] for t in report2["timings"])
    assert report2["results"] == report["results"]


def test_bad_parquet_is_one_line_error(tmp_path):
    df = synthetic_table(duration_s=10).df.drop(columns=["fold"])
    df = df.astype({"dataset": str, "scene": str, "agent_type": str})
    schema = pa.schema([f for f in ARROW_SCHEMA if f.name != "fold"])
    d = tmp_path / "bad"
    d.mkdir()
    pq.write_table(pa.Table.from_pandas(df, schema=schema, preserve_index=False).replace_schema_metadata(
        {b"trajkit": json.dumps({"schema_version": 1}).encode()}), d / "bad.parquet")
    r = _run("train", "--model", "red", "--data", str(d), "--out", str(tmp_path / "o"))
    assert r.exit_code == 2
    assert "bad.parquet: missing column 'fold'" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o" / "model.json").exists()


def test_horizon_longer_than_any_scene(data, tmp_path):
    r = _run("train", "--model", "ctrv", "--data", str(data), "--obs", "400", "--pred", "400",
             "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "longer than any scene" in r.output


def test_no_windows_for_horizon_says_which_filters(tmp_path):
    t = build_table(synthetic_tracks(duration_s=20), StageSettings(), {})
    t.df = t.df[t.df["frame"] % 15 != 7].reset_index(drop=True)
    write_table(t, tmp_path / "gappy.parquet")
    r = _run("bench", "--models", "ctrv", "--data", str(tmp_path / "gappy.parquet"), "--horizons", "12",
             "--out", str(tmp_path / "b"))
    assert r.exit_code == 2
    assert "no windows of 20+12 steps" in r.output and "span a frame with no rows" in r.output
    assert not (tmp_path / "b" / "table1.md").exists()


def test_checkpoint_of_other_model_or_config(data, tmp_path):
    out = tmp_path / "m"
    assert _run("train", "--model", "ctrv", "--data", str(data), "--out", str(out)).exit_code == 0
    r = _run("evaluate", "--model-dir", str(tmp_path / "nothing"), "--data", str(data))
    assert r.exit_code == 2 and "not a trained trajkit model folder" in r.output
    red = tmp_path / "red"
    common = ["--data", str(data), "--out", str(red), "--epochs", "1", "--max-train-windows", "32"]
    assert _run("train", "--model", "red", *common).exit_code == 0
    cfg = tmp_path / "small.toml"
    cfg.write_text("[model]\nhidden = 16\n")
    r = _run("train", "--model", "red", *common, "--config", str(cfg), "--resume")
    assert r.exit_code == 2 and "checkpoint is of another model, config" in r.output
    r = _run("train", "--model", "red", "--data", str(data), "--out", str(red), "--obs", "20", "--pred", "12",
             "--resume", "--epochs", "1")
    assert r.exit_code == 2 and "checkpoint is of another model, config, horizon" in r.output


def test_unknown_model_and_bad_options(data, tmp_path):
    r = _run("train", "--model", "nope", "--data", str(data), "--out", str(tmp_path))
    assert r.exit_code == 2 and "unknown model 'nope'" in r.output
    r = _run("bench", "--data", str(data), "--horizons", "9")
    assert r.exit_code == 2 and "horizon 9" in r.output
    cfg = tmp_path / "typo.toml"
    cfg.write_text("[train]\nepoch = 3\n")
    r = _run("train", "--model", "red", "--data", str(data), "--out", str(tmp_path / "o"), "--config", str(cfg))
    assert r.exit_code == 2 and f"{cfg}: [train] epoch: unknown key" in r.output
    assert not (tmp_path / "o").exists()


def test_zoo_configs_are_valid_for_their_models():
    from trajkit.models.training import train_config_for

    for name in registry.names():
        sections = registry.load_config(name)
        registry.get(name)(sections["model"])  # unknown keys raise
        train_config_for(name, sections)
        train_config_for(name, sections, quick=True)
        assert registry.config_path(name).is_file(), f"zoo/{name}.toml missing"
        assert registry.config_path(name).with_suffix(".md").is_file(), f"zoo/{name}.md (model card) missing"


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error when CUDA is absent")
def test_device_cuda_without_cuda_is_an_error(data, tmp_path):
    r = _run("train", "--model", "red", "--data", str(data), "--out", str(tmp_path / "o"), "--device", "cuda",
             "--epochs", "1")
    assert r.exit_code == 2 and "no CUDA device is available" in r.output
    trained = _run("train", "--model", "red", "--data", str(data), "--out", str(tmp_path / "c"), "--epochs", "1")
    assert trained.exit_code == 0, trained.output
    r = _run("evaluate", "--model-dir", str(tmp_path / "c"), "--data", str(data), "--device", "cuda")
    assert r.exit_code == 2 and "no CUDA device is available" in r.output, r.output


DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _command_paths(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command of `group` as its words (`("simulate", "herd")`), subgroups walked."""
    out = []
    for name, cmd in sorted(group.commands.items()):
        out += _command_paths(cmd, (*prefix, name)) if isinstance(cmd, click.Group) else [(*prefix, name)]
    return out


def _shown_commands() -> list[tuple[str, str, list[str]]]:
    """(file, line, the words after `trajkit`) of each command line in the code blocks of README.md and docs/."""
    shown = []
    for f in DOCS:
        inside = False
        for line in f.read_text().splitlines():
            if line.lstrip().startswith("```"):
                inside = not inside
            elif inside and (m := re.match(r"\s*(?:\$\s*)?(?:\S.*\s-m\s+)?trajkit\s+([a-z].*)", line)):
                shown.append((f.name, line, m.group(1).split()))
    return shown


def test_every_command_is_documented_and_every_documented_command_exists():
    """Derived from the CLI itself, not a list typed here: every command of the `trajkit` group (subgroups walked)
    is named as `trajkit <command>` in README.md or docs/ and its --help runs; every `trajkit ...` line of their
    code blocks names a registered command (guards against a section of the CLI going missing in a merge, and
    against docs showing a command that no longer exists)."""
    paths = _command_paths(main)
    assert ("train",) in paths and ("simulate", "herd") in paths and len(paths) >= 15  # the walk found the CLI
    text = "\n".join(f.read_text() for f in DOCS)
    for words in paths:
        *head, last = words
        # `trajkit campaign run/status` names both subcommands
        pat = (r"trajkit\s+" + "".join(re.escape(w) + r"\s+" for w in head)
               + rf"(?:[a-z0-9-]+/)*{re.escape(last)}(?![a-z0-9-])")
        assert re.search(pat, text), f"`trajkit {' '.join(words)}` is not documented in README.md or docs/"
        r = _run(*words, "--help")
        assert r.exit_code == 0 and "Usage:" in r.output, (words, r.output)
    shown = _shown_commands()
    assert len(shown) >= 20  # the README's examples were found
    for name, line, words in shown:
        cmd = main.commands.get(words[0])
        assert cmd is not None, f"{name}: `{line.strip()}` names no command"
        if isinstance(cmd, click.Group):
            assert len(words) > 1 and words[1] in cmd.commands, f"{name}: `{line.strip()}` names no subcommand"


def test_bench_cache_is_not_reused_by_other_code(data, tmp_path, monkeypatch):
    from trajkit.eval import benchmark

    args = ["bench", "--models", "ctrv", "--data", str(data), "--horizons", "8", "--quick", "--out", str(tmp_path)]

    def cached() -> list[bool]:
        assert _run(*args).exit_code == 0
        return [t["cached"] for t in json.loads((tmp_path / "table1.json").read_text())["timings"]]

    assert cached() == [False] and cached() == [True]
    monkeypatch.setattr(benchmark, "model_code_hash", lambda module: "other code")
    assert cached() == [False]


def test_bad_input_leaves_no_output_folder(tmp_path):
    for cmd in (["train", "--model", "red"], ["bench", "--models", "red", "--horizons", "8"]):
        out = tmp_path / "new" / "out"
        r = _run(*cmd, "--data", str(tmp_path / "missing"), "--out", str(out))
        assert r.exit_code == 2, r.output
        assert not (tmp_path / "new").exists(), cmd
