"""Process-wide settings belong to the ``kfusd`` process, not to ``import kfusd``: the command (``kfusd.cli.main``
with no argv) asks glibc for one malloc arena before any work; a program that imports kfusd keeps glibc's
default (an arena per allocating thread). Seen in fresh interpreters through glibc's own ``malloc_info``."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc's malloc arenas"
)

ARENAS = r"""
import ctypes, json, os, sys, tempfile, threading


def heaps():
    # glibc's malloc_info XML names one <heap nr=...> per arena
    libc = ctypes.CDLL(None)
    libc.fopen.restype = ctypes.c_void_p
    libc.fopen.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
    libc.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
    libc.fclose.argtypes = [ctypes.c_void_p]
    fd, path = tempfile.mkstemp()
    os.close(fd)
    fp = libc.fopen(path.encode(), b"w")
    libc.malloc_info(0, fp)
    libc.fclose(fp)
    with open(path) as f:
        text = f.read()
    os.unlink(path)
    return text.count("<heap nr=")


def allocate_on_threads():
    def work():
        kept = [bytearray(1000) for _ in range(2000)]
        del kept

    threads = [threading.Thread(target=work) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


import kfusd.cli

code = 0
if sys.argv[1] == "process":  # the command as `kfusd --version` runs it (the settings come before any parsing)
    sys.argv = ["kfusd", "--version"]
    try:
        kfusd.cli.main()
    except SystemExit as stop:
        code = stop.code
allocate_on_threads()
print(json.dumps({"exit": code, "heaps": heaps()}))
"""


def _probe(*args: str, cwd: Path) -> dict:
    run = subprocess.run([sys.executable, "-c", ARENAS, *args], capture_output=True, text=True, timeout=300, cwd=cwd)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_the_kfusd_process_uses_one_malloc_arena_and_an_importer_keeps_glibcs(tmp_path: Path) -> None:
    process = _probe("process", cwd=tmp_path)
    assert process["exit"] == 0
    assert process["heaps"] == 1, "the kfusd command left glibc an arena per thread"
    library = _probe("library", cwd=tmp_path)
    # the probe can tell: without the setting, the two threads got arenas of their own
    assert library["heaps"] > 1, "import kfusd.cli changed glibc's malloc arenas process-wide"
