"""One exception type for problems with a user's input, so the CLI can print them without a traceback."""

from __future__ import annotations


class TrajkitError(Exception):
    """An input or usage problem: the message names the file, line, column or topic at fault."""


class BadLineError(TrajkitError):
    """A malformed line in a raw input file."""

    def __init__(self, path: str, line: int | None, reason: str):
        self.path, self.line, self.reason = path, line, reason
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {reason}")
