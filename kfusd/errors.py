"""User-facing errors. The CLI prints each as one line and exits with its ``exit_code``; no traceback."""

from __future__ import annotations

from os import PathLike


class KfusdError(Exception):
    """An error a user can act on: names the file (and line, where known) and the problem."""

    exit_code = 2

    def __init__(self, path: str | PathLike[str] | None, problem: str, line: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.problem = problem
        self.line = line
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = self.path or "kfusd"
        if self.line is not None:
            where = f"{where}:{self.line}"
        return f"{where}: {self.problem}"


class InputError(KfusdError):
    """The input file is unreadable, malformed or unsupported (exit 2)."""


class UsageError(KfusdError):
    """The command line or options are wrong (exit 2)."""


class CheckFailed(KfusdError):
    """A policy check failed (exit 1)."""

    exit_code = 1
