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
        except KeyboardInterrupt:
            click.echo("trajkit: interrupted; no partial output was left", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="trajkit")
def main() -> None:
    """trajkit: trajectory data pipelines and a model zoo (ResponseRNN, RED, CTRV, Social-LSTM)."""


# --- pipelines --------------------------------------------------------------------------------------------------
