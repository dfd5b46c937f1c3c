"""The `trajkit` group and what its commands share: one line and exit code 2 for a user's mistake (TrajkitError,
OSError), and the options several commands take."""

from __future__ import annotations

import sys
from typing import Any

import click

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import RANGES, check_range

EXIT_USER_ERROR = 2
MODEL_HELP = ("Folder written by `trajkit train`, a pretrained name (e.g. rrnn_vel@citr_h12: `trajkit models "
              "--pretrained`) or a model that needs no weights (ctrv).")
"""The help of every --model-dir (trajkit.models.pretrained resolves what it names)."""


class OptionValueError(click.BadParameter):
    """A value outside an option's range (trajkit.core.ranges): its message already names the option."""

    def format_message(self) -> str:
        return self.message


class Ranged(click.ParamType):
    """A numeric option whose legal values are the named range of trajkit.core.ranges (RANGES), the rule the
    library functions behind the command check too: the same one-line message either way."""

    def __init__(self, range_name: str):
        self.range_name = range_name
        self.name = "integer" if RANGES[range_name].integer else "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        try:
            return check_range(self.range_name, value)
        except TrajkitError as e:
            raise OptionValueError(str(e), ctx=ctx, param=param) from None


def ranged(range_name: str) -> Ranged:
    """The option type of the named range (every numeric option of the CLI has one; tests/test_cli_options.py)."""
    return Ranged(range_name)


class Device(click.ParamType):
    """--device: the CPU or a CUDA GPU this machine has (trajkit.models.device.check_device, the library's own
    check; torch is imported only for a device other than cpu)."""

    name = "device"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if str(value).strip() == "cpu":
            return "cpu"
        from trajkit.models.device import check_device

        try:
            return str(check_device(value))
        except TrajkitError as e:
            raise OptionValueError(str(e), ctx=ctx, param=param) from None


DEVICE = Device()


class _Group(click.Group):
    """A click group that turns TrajkitError (bad input, bad usage) and a bad option value into a one-line message
    and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.BadParameter as e:  # (click would print the usage first: one line names the option instead)
            click.echo(f"trajkit: error: {e.format_message()}", err=True)
            sys.exit(EXIT_USER_ERROR)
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


def csv_list(value: str | None) -> list[str] | None:
    """A comma-separated option as its non-empty items (None when not given)."""
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def named_tables(spec: str, option: str = "--data", names_alone: bool = False) -> list[tuple[str, str]]:
    """(name, table) pairs of a 'citr=out/citr,herd=out/herd' option; with `names_alone` a bare name has table ''
    (e.g. a campaign's own). A malformed item is one error naming the option."""
    out = []
    for item in filter(None, (x.strip() for x in spec.split(","))):
        name, eq, path = item.partition("=")
        if not (name and (path or (names_alone and not eq))):
            raise TrajkitError(f"{option} {item!r}: expected NAME=TABLE, e.g. citr=out/citr"
                               + (" (or NAME)" if names_alone else ""))
        out.append((name, path))
    return out


def executor_options(executor_help: str) -> Any:
    """--executor, --workers and --ray-address of the commands whose units of work (sources, bags) run on trajkit's
    executors (trajkit.core.executors)."""

    def deco(f: Any) -> Any:
        f = click.option("--ray-address", default=None,
                         help="Ray cluster to run on (ray.init(address=...), e.g. auto or head:6379); default: a "
                              "local Ray started for this run.")(f)
        f = click.option("--workers", type=ranged("workers"), default=None,
                         help="Processes for --executor process; for --executor ray, the CPUs of the local Ray "
                              "trajkit starts and the most tasks in flight. Default: the CPU count.")(f)
        return click.option("--executor", type=click.Choice(["local", "process", "ray"]), default="local",
                            show_default=True, help=executor_help)(f)

    return deco


def precision_option(f: Any) -> Any:
    """--precision of the commands that predict responses with a trained model (bfloat16: ResponseRNN only)."""
    return click.option("--precision", type=click.Choice(["float32", "bfloat16"]), default="float32",
                        show_default=True,
                        help="Inference precision; bfloat16 (ResponseRNN's fused CPU roll-out) is faster where the "
                             "CPU has AMX or AVX512-BF16, its effect on predictions measured in docs/respond.md.")(f)


@main.group()
def simulate() -> None:
    """Simulators that record bags with ground truth."""


