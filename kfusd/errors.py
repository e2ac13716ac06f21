"""User-facing errors and exit codes. The CLI prints each error as one line and exits with its ``exit_code``; no
traceback.

Exit codes: :data:`EXIT_OK` 0 success; :data:`EXIT_CHECK_FAILED` 1 a check failed; :data:`EXIT_BAD_INPUT` 2 bad
usage, an unreadable or invalid input, or the environment refusing a read or write (disk full, a file-size
limit, a read-only folder); :data:`EXIT_INTERNAL` 3 a bug; 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import warnings
from collections.abc import Iterator
from os import PathLike
from typing import Any

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3
EXIT_INTERRUPTED = 130
"""128 + SIGINT."""
EXIT_TERMINATED = 143
"""128 + SIGTERM."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread by kfusd's handler so that it unwinds like Ctrl-C (KeyboardInterrupt):
    temporary files removed, a half-committed output taken back; the CLI exits :data:`EXIT_TERMINATED`."""


REDELIVER_DELAY_S = 0.01
"""How long after an unraisable stop (see :func:`redeliver_stops_raised_in_callbacks`) the signal is sent again."""


def redeliver_stops_raised_in_callbacks() -> None:
    """Install a :data:`sys.unraisablehook` for a Ctrl-C or SIGTERM whose exception was raised inside a native
    callback (numba/llvmlite call back into Python while they compile a kernel), where it cannot unwind and
    Python would print it as "Exception ignored ... Traceback" and go on: the signal is sent again, so that it is
    handled as soon as Python code runs outside the callback (no traceback; the usual clean unwinding).
    Other unraisable exceptions go to the hook that was there before."""
    import signal
    import sys
    import threading

    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        exc = unraisable.exc_value
        if isinstance(exc, (KeyboardInterrupt, Terminated)):
            # sent from another thread a moment later: a handler run inside this hook would be unraisable again
            again = signal.SIGINT if isinstance(exc, KeyboardInterrupt) else signal.SIGTERM
            threading.Timer(REDELIVER_DELAY_S, os.kill, (os.getpid(), again)).start()
            return
        previous(unraisable)

    sys.unraisablehook = hook


OUT_OF_MEMORY = (
    "out of memory: the input is larger than this machine can process "
    "(see docs/robustness.md; KFUSD_MAX_MEMORY sets the budget kfusd checks before reading)"
)


def _escape(ch: str) -> str:
    code = ord(ch)
    if ch in _NAMED:
        return _NAMED[ch]
    if code <= 0xFF:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}"


_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}

_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069\ud800-\udfff]")
"""C0 and C1 controls (newline, CR, ESC...), DEL, line and paragraph separators, bidirectional overrides and lone
surrogates: what a crafted name could use to forge or hide terminal output."""


def printable(text: object) -> str:
    """``text`` safe to print on a terminal as one line: every control character (newline, CR, ESC, other C0/C1),
    line separator, bidirectional override and lone surrogate written as a visible escape (``\\n``, ``\\x1b``,
    ``\\ud800``), so that a file or animation named ``"x\\nkfusd: error: forged"`` prints on one line."""
    return _UNSAFE.sub(lambda m: _escape(m.group()), str(text))


NAME_CHARS = 64
"""The longest name (animation, joint, track, mesh) a one-line message or summary prints whole: a longer one is
shortened to this many characters by :func:`short_name`. The JSON report keeps every name whole."""


def short_name(name: object, limit: int = NAME_CHARS) -> str:
    """``name`` as text of at most ``limit`` characters: whole when it fits, else its start and its end around an
    ellipsis ("…"), so that names differing only at the end (``..._L``, ``..._R``) stay apart. Control
    characters are not escaped here: a message printed goes through :func:`printable` (:func:`one_line`)."""
    text = str(name)
    if len(text) <= limit:
        return text
    head = limit // 2
    return f"{text[:head]}…{text[len(text) - (limit - 1 - head) :]}"


def one_line(text: object) -> str:
    """``text`` as one printable line: surrounding whitespace dropped, runs of spaces kept, control characters
    escaped (:func:`printable`)."""
    return printable(str(text).strip())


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
        return one_line(f"{where}: {self.problem}")


class InputError(KfusdError):
    """The input file is unreadable, malformed or unsupported (exit 2)."""


class UsageError(KfusdError):
    """The command line or options are wrong (exit 2)."""


class CheckFailed(KfusdError):
    """A policy check failed (exit 1)."""

    exit_code = 1


def error_text(e: KfusdError) -> str:
    """The one-line message without a "kfusd:" placeholder where no file is concerned (it follows "kfusd: error:")."""
    return e.one_line() if e.path is not None else one_line(e.problem)


_ENVIRONMENT = {
    errno.ENOSPC: "the disk is full",
    errno.EFBIG: "a file-size limit (ulimit -f) stopped the write",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "no permission",
    errno.EPERM: "no permission",
    errno.EDQUOT: "the disk quota is used up",
}


def environment_error(path: str | PathLike[str] | None, e: OSError) -> str:
    """One line for an OSError met while reading or writing: the file, what the system said, and for the usual
    write failures what it means (see docs/robustness.md, "When the machine says no")."""
    where = e.filename or path or "kfusd"
    what = e.strerror or type(e).__name__
    hint = _ENVIRONMENT.get(e.errno or 0)
    return one_line(f"{where}: {what}" + (f" ({hint}; nothing was written)" if hint else ""))


@contextlib.contextmanager
def numeric_warnings_as_note() -> Iterator[list[str]]:
    """Catch numpy's RuntimeWarnings (overflow, invalid value, divide by zero) raised in the block, which would
    print source paths on stderr, and, after the block, leave at most one clean note about them in the yielded
    list. They come from odd but valid input (a metersPerUnit of 1e-300, huge time codes)."""
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        yield notes
    kinds = sorted({str(w.message).split(" encountered")[0] for w in caught if issubclass(w.category, RuntimeWarning)})
    if kinds:
        notes.append(
            f"numbers near the limits of floating point ({', '.join(kinds)} in the arithmetic): values such as a "
            "metersPerUnit of 1e-300 or huge time codes; measured figures may read 0, inf or null"
        )
