"""`trajkit train`, `evaluate`, `bench`: real runs on a small synthetic table, and each bad input as one clear error
(exit code 2, no traceback, no partial output)."""

from __future__ import annotations

import json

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
    assert rows[0]["ade"] > 0 and rows[0]["agents"] > 0
    again = _run("evaluate", "--model-dir", str(out), "--data", str(data), "--k", "5")
    assert again.output == r.output  # seeded: identical metrics


def test_bench_quick_prints_table1_and_caches(data, tmp_path):
    args = ["bench", "--models", "all", "--data", str(data), "--horizons", "8", "--quick", "--out", str(tmp_path)]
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


def test_every_documented_command_is_registered():
    """The README's commands all exist (guards against a section of cli.py going missing in a merge)."""
    from trajkit.cli import main

    assert {"run", "demo", "simulate", "fuse-lidar", "eval-tracks", "train", "evaluate", "bench",
            "models"} <= set(main.commands)
    assert "herd" in main.commands["simulate"].commands


def test_package_hash_covers_every_source_file(tmp_path):
    import shutil

    from trajkit.eval import benchmark

    copy = tmp_path / "trajkit"
    shutil.copytree(benchmark.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    base = benchmark.package_hash(copy)
    for rel in ("models/kernels/grouped.py", "models/kernels/fused_rollout.cpp", "models/kernels/fused_math.h",
                "models/gaussian.py",
                "table/windows.py", "table/batch.py", "models/training.py"):
        f = copy / rel
        old = f.read_bytes()
        f.write_bytes(old + b"\n")
        assert benchmark.package_hash.__wrapped__(copy) != base, rel
        f.write_bytes(old)
    assert benchmark.package_hash.__wrapped__(copy) == base


def test_bench_cache_is_not_reused_by_other_code(data, tmp_path, monkeypatch):
    from trajkit.eval import benchmark

    args = ["bench", "--models", "ctrv", "--data", str(data), "--horizons", "8", "--quick", "--out", str(tmp_path)]

    def cached() -> list[bool]:
        assert _run(*args).exit_code == 0
        return [t["cached"] for t in json.loads((tmp_path / "table1.json").read_text())["timings"]]

    assert cached() == [False] and cached() == [True]
    monkeypatch.setattr(benchmark, "package_hash", lambda: "other code")
    assert cached() == [False]


def test_bad_input_leaves_no_output_folder(tmp_path):
    for cmd in (["train", "--model", "red"], ["bench", "--models", "red", "--horizons", "8"]):
        out = tmp_path / "new" / "out"
        r = _run(*cmd, "--data", str(tmp_path / "missing"), "--out", str(out))
        assert r.exit_code == 2, r.output
        assert not (tmp_path / "new").exists(), cmd
