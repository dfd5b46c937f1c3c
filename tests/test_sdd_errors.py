"""Bad input to `trajkit run`: one clear line naming the file/line, exit code 2, no traceback, no partial output."""


import pytest
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.core import resources
from trajkit.datasets.samples import write_synthetic_sdd
from trajkit.datasets.sdd import sdd_video_path
from trajkit.table.schema import read_table

SPEC = str(resources.packaged("pipelines", "sdd"))


@pytest.fixture()
def sdd(tmp_path):
    return write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035, "quad_0": 0.045}, n_agents=4, n_frames=200)


def run(*args):
    r = CliRunner().invoke(main, ["run", SPEC, *map(str, args)])
    assert "Traceback" not in r.output
    return r


def corrupt(root, video, lineno, text):
    p = sdd_video_path(root, video)
    lines = p.read_text().splitlines()
    lines[lineno - 1] = text
    p.write_text("\n".join(lines) + "\n")
    return p


def assert_fails(r, *fragments, out=None):
    assert r.exit_code == 2, r.output
    for f in fragments:
        assert f in r.output, r.output
    if out is not None:
        assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize(
    "text,reason",
    [
        ("1 2 3", "expected 10 fields, got 3"),
        ('1 10 10 20 20 abc 0 0 0 "Pedestrian"', "non-numeric field"),
        ('1 10 10 20 20 7 0 0 0 "Unicorn"', "unknown label 'Unicorn'"),
    ],
)
def test_malformed_line_names_file_and_line(tmp_path, sdd, text, reason):
    p = corrupt(sdd, "hyang_7", 17, text)
    out = tmp_path / "out"
    r = run("--sdd-root", sdd, "--out", out, "--videos", "hyang_7,quad_0")
    assert_fails(r, f"{p}:17: {reason}", out=out)


def test_skip_bad_lines_counts_them(tmp_path, sdd):
    corrupt(sdd, "hyang_7", 17, "1 2 3")
    corrupt(sdd, "hyang_7", 30, '1 10 10 20 20 7 0 0 0 "Unicorn"')
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7", "--on-bad-line", "skip")
    assert r.exit_code == 0, r.output
    assert "2 bad lines" in r.output
    t = read_table(tmp_path / "o" / "sdd.parquet")
    assert t.meta["dropped"]["bad_lines"] == {"wrong_field_count": 1, "unknown_label": 1}


def test_empty_file(tmp_path, sdd):
    sdd_video_path(sdd, "quad_0").write_text("")
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "quad_0")
    assert_fails(r, "quad/video0/annotations.txt: empty annotations file", out=tmp_path / "o")


def test_duplicate_rows(tmp_path, sdd):
    p = sdd_video_path(sdd, "hyang_7")
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:10] + [lines[4]] + lines[10:]) + "\n")
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7")
    assert_fails(r, f"{p}:11: duplicate row for track", "(first at line 5)")


def test_degenerate_landmarks(tmp_path, sdd):
    h = sdd / "H_SDD.txt"
    lines = h.read_text().splitlines()
    f = lines[1].split("\t")
    f[7] = "0"  # Pixel X of hyang_7 A
    lines[1] = "\t".join(f)
    h.write_text("\n".join(lines) + "\n")
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7")
    assert_fails(r, "H_SDD.txt:2: degenerate landmark hyang_7 A", out=tmp_path / "o")


def test_video_without_landmarks_and_no_fallback(tmp_path, sdd):
    d = sdd / "hyang" / "video13"
    d.mkdir()
    (d / "annotations.txt").write_text(sdd_video_path(sdd, "hyang_7").read_text())
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7,hyang_13")
    assert_fails(r, "no measured landmarks for video hyang_13", out=tmp_path / "o")


def test_missing_videos_are_all_listed_or_skipped(tmp_path, sdd):
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7,gates_3,coupa_1")
    assert_fails(r, "2 listed scene(s) missing", "gates/video3/annotations.txt", "coupa/video1/annotations.txt")
    r = run("--sdd-root", sdd, "--out", tmp_path / "o", "--videos", "hyang_7,gates_3", "--skip-missing")
    assert r.exit_code == 0, r.output
    assert read_table(tmp_path / "o" / "sdd.parquet").meta["dropped"]["missing_videos"] == ["gates_3"]


def test_unwritable_output_folder(tmp_path, sdd):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = run("--sdd-root", sdd, "--out", blocker / "sub", "--videos", "hyang_7")
    assert_fails(r, "cannot create output folder")


def test_bad_spec_and_root(tmp_path, sdd):
    bad = tmp_path / "bad.toml"
    bad.write_text("[pipeline\nname=1")
    r = CliRunner().invoke(main, ["run", str(bad), "--sdd-root", str(sdd), "--out", str(tmp_path / "o")])
    assert_fails(r, "bad.toml: not valid TOML")
    r = run("--sdd-root", tmp_path / "nope", "--out", tmp_path / "o")
    assert_fails(r, "is not a folder")
