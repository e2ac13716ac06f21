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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def kfusd_process(*args: str | Path, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run ``python -m kfusd ARGS`` in ``cwd`` with this checkout importable."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, "-m", "kfusd", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def kfusd_in_process(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` run by :func:`kfusd.cli.main` in this process with ``cwd`` as the working folder, its
    stdout and stderr captured apart, and the exit code ``python -m kfusd`` would give (argparse's ``--help``,
    ``--version`` and usage errors end in SystemExit, whose code is taken). The working folder and the SIGTERM
    handler main installs are put back afterwards."""
    from kfusd.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    handler = signal.getsignal(signal.SIGTERM)
    before = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        os.chdir(before)
        signal.signal(signal.SIGTERM, handler)
    return subprocess.CompletedProcess(["kfusd", *argv], code, out.getvalue(), err.getvalue())
