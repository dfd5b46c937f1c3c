"""The `trajkit` command: pipelines, the model zoo, benchmarks. A user's mistake is one clear line, no traceback."""

from __future__ import annotations

import sys
from typing import Any

import click

from trajkit.errors import TrajkitError

EXIT_USER_ERROR = 2


class _Group(click.Group):
    """A click group that turns TrajkitError (bad input, bad usage) into a one-line message and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except TrajkitError as e:
            click.echo(f"trajkit: error: {e}", err=True)
            sys.exit(EXIT_USER_ERROR)
        except OSError as e:  # the environment (disk full, permissions): say what and where, no traceback
            where = f" ({e.filename})" if getattr(e, "filename", None) else ""
            click.echo(f"trajkit: error: {e.strerror or e}{where}", err=True)
            sys.exit(EXIT_USER_ERROR)
        except KeyboardInterrupt:
            click.echo("trajkit: interrupted; no partial output was left", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="trajkit")
def main() -> None:
    """trajkit: trajectory data pipelines and a model zoo (ResponseRNN, RED, CTRV, Social-LSTM)."""


# --- pipelines --------------------------------------------------------------------------------------------------


def _csv_list(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


@main.command("run")
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--sdd-root", "--root", "root", required=True, type=click.Path(),
              help="Dataset root (SDD: the folder holding H_SDD.txt).")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder for the table.")
@click.option("--videos", default=None,
              help="Comma-separated videos (e.g. hyang_7,quad_0), or 'all' for every video under the root; "
              "default: the spec's list.")
@click.option("--skip-missing", is_flag=True, help="Skip listed videos that are missing (counted in metadata).")
@click.option("--on-bad-line", type=click.Choice(["error", "skip"]), default=None,
              help="Malformed lines: stop with an error naming the line (default) or skip and count them.")
def run_cmd(spec: str, root: str, out: str, videos: str | None, skip_missing: bool, on_bad_line: str | None) -> None:
    """Run a dataset pipeline SPEC (e.g. pipelines/sdd.toml) and write one canonical Parquet table."""
    import time

    from trajkit.pipeline import run_pipeline
    from trajkit.schema import read_table

    t0 = time.perf_counter()
    path = run_pipeline(spec, root, out, videos=_csv_list(videos), skip_missing=skip_missing, on_bad_line=on_bad_line)
    table = read_table(path)
    m = table.meta
    click.echo(
        f"wrote {path}: {m['rows']} rows, {table.df['scene'].nunique()} scene(s), "
        f"{table.df.groupby('scene')['agent_id'].nunique().sum()} agents, {time.perf_counter() - t0:.2f} s"
    )
    for scene, rec in m["transforms"].items():
        how = rec["method"] + (" (ESTIMATE)" if rec["estimate"] else "")
        extra = f", A/B spread {100 * rec['spread_rel']:.1f}%" if "spread_rel" in rec else ""
        extra += f", reprojection RMS {rec['reprojection_rms_m']:.3f} m" if "reprojection_rms_m" in rec else ""
        click.echo(f"  {scene}: {how}{extra}")
    d = m["dropped"]
    click.echo(
        f"dropped: {d['lost_rows']} lost rows, {d['rows_in_frames_with_excluded_types']} rows in "
        f"{d['frames_with_excluded_types']} steps with excluded types, {sum(d['bad_lines'].values())} bad lines, "
        f"{len(d['missing_videos'])} missing videos"
    )


# --- demo -------------------------------------------------------------------------------------------------------
@main.command("demo")
@click.option("--out", default="out/demo", show_default=True, type=click.Path(file_okay=False))
def demo_cmd(out: str) -> None:
    """Run the main job on an embedded default: a generated SDD-format scene through the SDD pipeline."""
    from pathlib import Path

    from trajkit.pipeline import run_pipeline
    from trajkit.samples import write_synthetic_sdd
    from trajkit.schema import read_table

    spec = Path(__file__).resolve().parent.parent / "pipelines" / "sdd.toml"
    raw = write_synthetic_sdd(Path(out) / "raw_sdd", {"hyang_7": 0.0354, "quad_0": 0.0436})
    path = run_pipeline(spec, raw, Path(out) / "table", videos=["hyang_7", "quad_0"])
    t = read_table(path)
    click.echo(f"generated SDD-format videos in {raw}")
    click.echo(f"wrote {path}: {t.meta['rows']} rows at 15 Hz, {t.df.groupby('scene')['agent_id'].nunique().sum()} "
               f"agents, folds 0-4 (test fold {t.test_fold})")
