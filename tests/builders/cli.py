"""The ``kfusd`` command line for tests: for real in a fresh ``python -m kfusd`` process, or in this process
through :func:`kfusd.cli.main` (the same code from argument parsing to exit code, without paying the
interpreter's and kfusd's import time again, about 0.4-0.8 s of CPU per start).

Use :func:`kfusd_process` where the process itself is the point (the installed entry point, signals, what a
crash or an import does to a fresh interpreter); :func:`kfusd_in_process` everywhere else. Both return a
:class:`subprocess.CompletedProcess` with ``returncode``, ``stdout`` and ``stderr`` (text), so a test reads
them alike."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def kfusd_process(*args: str | Path, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run ``python -m kfusd ARGS`` in ``cwd`` with this checkout importable, stdin closed."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, "-m", "kfusd", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def kfusd_in_process(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` run by :func:`kfusd.cli.main` in this process with ``cwd`` as the working folder, and the
    exit code ``python -m kfusd`` would give (argparse's ``--help``, ``--version`` and usage errors end in
    SystemExit, whose code is taken).

    stdout and stderr are captured apart at the file-descriptor level, as a subprocess's pipes would be: what
    Python prints and what native code (usd-core's diagnostics) or a forked ``--jobs`` worker writes to fd 1 or 2
    land in one stream each, in the order written (Python's streams write through), encoded as a UTF-8 child's
    (stderr with ``backslashreplace``) and decoded like ``subprocess.run(text=True)``. The working folder, the
    file descriptors and the SIGTERM handler main installs are put back afterwards.

    Warnings are shown as a fresh interpreter shows them, on stderr (not recorded by pytest's warning capture):
    Python's default filters, each warning location shown once per call, so a warning the real process would
    print breaks a test's one-line-stderr check here too."""
    from kfusd.cli import main

    argv = [str(a) for a in args]
    handler = signal.getsignal(signal.SIGTERM)
    before = os.getcwd()
    with tempfile.TemporaryFile() as out_file, tempfile.TemporaryFile() as err_file:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out_file.fileno(), 1)
        os.dup2(err_file.fileno(), 2)
        out = io.TextIOWrapper(os.fdopen(os.dup(1), "wb"), encoding="utf-8", write_through=True)
        err = io.TextIOWrapper(
            os.fdopen(os.dup(2), "wb"), encoding="utf-8", errors="backslashreplace", write_through=True
        )
        os.chdir(cwd)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), _warnings_as_a_fresh_process():
                try:
                    code = main(argv)
                except SystemExit as e:
                    code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        finally:
            os.chdir(before)
            signal.signal(signal.SIGTERM, handler)
            out.close()
            err.close()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        texts = []
        for f in (out_file, err_file):
            f.seek(0)
            texts.append(io.TextIOWrapper(io.BytesIO(f.read()), encoding="utf-8").read())
    return subprocess.CompletedProcess(["kfusd", *argv], code, texts[0], texts[1])


_DEFAULT_FILTERS = (
    ("default", DeprecationWarning, "__main__"),
    ("ignore", DeprecationWarning, None),
    ("ignore", PendingDeprecationWarning, None),
    ("ignore", ImportWarning, None),
    ("ignore", ResourceWarning, None),
)
"""CPython's default warning filters (no -W, no PYTHONWARNINGS): what a fresh ``python -m kfusd`` starts with."""


@contextlib.contextmanager
def _warnings_as_a_fresh_process():
    """Inside: CPython's default filters, and warnings written to (the redirected) ``sys.stderr`` in the
    interpreter's own format; pytest's filters and recorder are put back afterwards. Changing the filters resets
    every module's once-per-location registry, so each call shows a warning as a new process would."""
    with warnings.catch_warnings():
        warnings.resetwarnings()
        for action, category, module in reversed(_DEFAULT_FILTERS):
            warnings.filterwarnings(action, category=category, module=module or "")
        warnings.showwarning = _show_on_stderr
        yield


def _show_on_stderr(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))
