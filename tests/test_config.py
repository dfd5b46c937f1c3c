"""The one typed config check: a wrong type, an unknown key or a missing required key in a pipeline spec, a zoo
config, training or stage settings is one line naming the file, the table and the key, exit code 2, no traceback
and no output."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.core import resources
from trajkit.core.config import parse
from trajkit.core.errors import TrajkitError
from trajkit.datasets.samples import write_synthetic_sdd
from trajkit.table.schema import read_table
from trajkit.table.stages import StageSettings

SDD_SPEC = resources.packaged("pipelines", "sdd").read_text()


def _cli(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    return r


@pytest.fixture()
def sdd(tmp_path):
    return write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035}, n_agents=4, n_frames=200)


@pytest.mark.parametrize("old,new,expect", [
    ("max_gap_s = 0.5", 'max_gap_s = "0.5"', "[stages] max_gap_s: expected a number, got '0.5'"),
    ("n_folds = 5", "n_folds = 5.0", "[stages] n_folds: expected an integer, got 5.0"),
    ("source_fps = 29.97", "source_fps = 29.97\nfps = 30", "[reader] fps: unknown key; known: on_bad_line, source_fps"),
    ('on_bad_line = "error"', 'on_bad_line = "ignore"', "[reader] on_bad_line: input should be 'error' or 'skip'"),
    ('method = "landmarks"', 'method = "correspondences"', "[transform] method = 'correspondences' needs 'path'"),
    ('name = "sdd"\n', "", "[pipeline] name: missing required key"),
    ('exclude_types = ["car", "bus", "cart"]', 'exclude_types = "car"', "[stages] exclude_types: expected an array"),
])
def test_pipeline_spec_type_errors(tmp_path, sdd, old, new, expect):
    assert old in SDD_SPEC
    spec = tmp_path / "spec.toml"
    spec.write_text(SDD_SPEC.replace(old, new, 1))
    out = tmp_path / "out"
    r = _cli("run", spec, "--root", sdd, "--out", out, "--scenes", "hyang_7")
    assert r.exit_code == 2, r.output
    assert r.output.startswith(f"trajkit: error: {spec}: {expect}") and r.output.count("\n") == 1, r.output
    assert not out.exists()  # no output, not even an empty folder


def test_transform_override_is_checked_with_the_video_named(tmp_path, sdd):
    spec = tmp_path / "spec.toml"
    spec.write_text(SDD_SPEC + '\n[transform.overrides.hyang_7]\nmethod = "matrix"\n')
    r = _cli("run", spec, "--root", sdd, "--out", tmp_path / "out", "--scenes", "hyang_7")
    assert r.exit_code == 2
    assert f"{spec}: [transform.overrides.hyang_7] method = 'matrix' needs 'path'" in r.output


@pytest.mark.parametrize("text,expect", [
    ('[train]\nepochs = "3"\n', "[train] epochs: expected an integer, got '3'"),
    ('[train]\nlr = "fast"\n', "[train] lr: expected a number, got 'fast'"),
    ('[quick]\nmax_train_windows = 1.5\n', "[quick] max_train_windows: expected an integer, got 1.5"),
    ('[model]\nhidden = "32"\n', "[model] hidden: expected an integer, got '32'"),
    ('[model]\nhiden = 32\n', "[model] hiden: unknown key"),
    ('[modle]\nhidden = 32\n', "unknown section(s) ['modle']"),
])
def test_zoo_config_type_errors(tmp_path, text, expect):
    _zoo_config_fails(tmp_path, "red", text, expect)


def test_empty_list_defaults_are_typed_too(tmp_path):
    _zoo_config_fails(tmp_path, "rrnn_vel", "[model]\ntypes = [1]\n", "[model] types.0: expected a string, got 1")


def _zoo_config_fails(tmp_path, model, text, expect):
    cfg = tmp_path / f"{model}.toml"
    cfg.write_text(text)
    out = tmp_path / "model"
    r = _cli("train", "--model", model, "--data", tmp_path / "nowhere", "--out", out, "--config", cfg)
    assert r.exit_code == 2, r.output
    assert f"trajkit: error: {cfg}: {expect}" in r.output
    assert not out.exists()


def test_fuse_spec_type_errors(tmp_path):
    spec = tmp_path / "arath.toml"
    spec.write_text('[perception]\ncrop_radius_m = "20"\n')
    r = _cli("fuse-lidar", "--bag", tmp_path / "none.bag", "--out", tmp_path / "out", "--spec", spec)
    assert r.exit_code == 2
    assert f"{spec}: [perception] crop_radius_m: expected a number, got '20'" in r.output
    spec.write_text("[tracking]\nconfirm_hits = 3\ngate = 2.0\n")
    r = _cli("fuse-lidar", "--bag", tmp_path / "none.bag", "--out", tmp_path / "out", "--spec", spec)
    assert r.exit_code == 2 and f"{spec}: [tracking] gate: unknown key" in r.output
    assert not (tmp_path / "out").exists()


def test_an_int_is_a_number_but_a_bool_is_not():
    assert parse(StageSettings, {"max_gap_s": 1}, "x").max_gap_s == 1.0
    with pytest.raises(TrajkitError, match="x: test_fold: expected an integer, got True"):
        parse(StageSettings, {"test_fold": True}, "x")


def test_corrupt_table_metadata_is_a_clear_error(tmp_path, sdd):
    out = tmp_path / "o"
    assert _cli("run", "sdd", "--root", sdd, "--out", out, "--scenes", "hyang_7").exit_code == 0
    path = out / "sdd.parquet"
    t = pq.read_table(path)
    pq.write_table(t.replace_schema_metadata({b"trajkit": b"{not json"}), path)
    with pytest.raises(TrajkitError, match="corrupt 'trajkit' metadata"):
        read_table(path)
    pq.write_table(t.replace_schema_metadata({b"trajkit": json.dumps([1, 2]).encode()}), path)
    with pytest.raises(TrajkitError, match="not a JSON object"):
        read_table(path)


def test_table_name_cannot_leave_the_output_folder(tmp_path, sdd):
    spec = tmp_path / "spec.toml"
    spec.write_text(SDD_SPEC.replace('name = "sdd"', 'name = "../../x"', 1))
    r = _cli("run", spec, "--root", sdd, "--out", tmp_path / "out", "--scenes", "hyang_7")
    assert r.exit_code == 2 and "[pipeline] name: string should match pattern" in r.output, r.output
    assert not (tmp_path / "out").exists() and not (tmp_path.parent.parent / "x.parquet").exists()


def test_a_reader_without_a_reader_table_runs(tmp_path):
    """The generic pipeline asks nothing SDD-specific of a reader: a toy reader with no tables of its own works."""
    import numpy as np

    from trajkit.datasets import registry as readers

    @readers.register_reader("toy_for_test")
    class Toy(readers.DatasetReader):
        dataset = "toy"

        def scenes(self, root):
            return ["a"]

        def scene_path(self, root, scene):
            return root / f"{scene}.txt"

        def read(self, root, scenes, settings, spec_path):
            n = 300
            t = np.arange(n) / 15.0
            return readers.ReadResult(tracks=[{"dataset": ["toy"] * n, "scene": ["a"] * n, "agent_id": np.ones(n, int),
                                               "agent_type": ["pedestrian"] * n, "controlled": np.zeros(n, bool),
                                               "t": t, "x": t, "y": 0 * t}])

    (tmp_path / "a.txt").write_text("x")
    spec = tmp_path / "toy.toml"
    spec.write_text('[pipeline]\nname = "toy"\nreader = "toy_for_test"\n\n[stages]\nhz = 15.0\n')
    r = _cli("run", spec, "--root", tmp_path, "--out", tmp_path / "out")
    assert r.exit_code == 0, r.output
    assert read_table(tmp_path / "out" / "toy.parquet").meta["dropped"]["missing_scenes"] == []
    r = _cli("run", spec, "--root", tmp_path, "--out", tmp_path / "o2", "--on-bad-line", "skip")
    assert r.exit_code == 2 and "reader 'toy_for_test' takes no option(s) ['on_bad_line']" in r.output


def test_explicit_trajkit_data_that_does_not_exist_stops_the_run(tmp_path, monkeypatch):
    import subprocess
    import sys

    from trajkit.core.settings import data_root

    monkeypatch.setenv("TRAJKIT_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(TrajkitError, match="is not a folder"):
        data_root()
    root = Path(__file__).resolve().parents[1]  # a whole pytest session on the repository's tests: it stops at once
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--collect-only",
                        "tests/test_resampling.py"], capture_output=True, text=True, cwd=root,
                       env={**os.environ, "TRAJKIT_DATA": str(tmp_path / "nowhere")})
    assert r.returncode == 4 and "is not a folder" in r.stdout + r.stderr, r.stdout + r.stderr
