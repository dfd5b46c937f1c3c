"""The `trajkit` command: pipelines, the model zoo, benchmarks. A user's mistake is one clear line, no traceback.

The group and its shared options live in `base`; the commands, by job, in `data`, `models`, `robot` and `campaign`
(importing them registers them on the group)."""

from trajkit.cli import campaign, data, models, robot  # noqa: F401  (registers the commands)
from trajkit.cli.base import EXIT_USER_ERROR, main

__all__ = ["EXIT_USER_ERROR", "main"]
