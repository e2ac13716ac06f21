"""Start-up cost of the ``kfusd`` command: the import time of ``kfusd.cli``, and the wall time of
``kfusd --version`` and of ``kfusd compress`` on the small sample glb, each the median of a few fresh processes.

    python bench/startup.py [--repeat 5]

Prints seconds: wall time, and the CPU time (user + system) of the process, which a loaded machine disturbs
less. Timings depend on the machine's load: print ``uptime`` next to them.

A warm-up run of each command first writes kfusd's bytecode (``.pyc``, as an installed kfusd has it), even where
``PYTHONDONTWRITEBYTECODE`` is set (it would make every timed process compile kfusd from source, ~0.2-0.4 s).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from process_time import median

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "cmu_131_01_short.glb"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    py = sys.executable
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "out.glb"
        rows = [
            ("python -c pass", [py, "-c", "pass"]),
            ("import kfusd.cli", [py, "-c", "import kfusd.cli"]),
            ("kfusd --version", [py, "-m", "kfusd", "--version"]),
            ("kfusd compress sample.glb", [py, "-m", "kfusd", "compress", str(SAMPLE), "-o", str(out), "-q"]),
        ]
        warm = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        for _, argv in rows:  # bytecode written, numba's cache and the files in the page cache
            subprocess.run(argv, check=True, capture_output=True, env=warm)
        print(f"{'':28s} {'wall':>8s} {'cpu':>8s}")
        for name, argv in rows:
            w, c = median(argv, args.repeat)
            print(f"{name:28s} {w:7.3f}s {c:7.3f}s")
    probe = "import sys, kfusd.cli; print('pxr imported' if 'pxr' in sys.modules else 'pxr not imported')"
    print("import kfusd.cli:", subprocess.run([py, "-c", probe], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
