"""Batch throughput of the real CLI: files per second over the corpus for ``--jobs 1``, ``--jobs 2`` and
``--scheduler local:2`` (issue 15's closing figure).

Each run is one whole ``python -m kfusd compress LIBRARY --no-config -q --json`` process, timed from start to
exit (so the LocalCluster's start-up and shutdown count, as a user waits for them). The corpus's animation files
are copied once into a temporary library folder; before every run kfusd's outputs of the previous run are
deleted, so each run does all the work. The figure per mode is the median wall time of ``--repeat`` runs (3);
files per second = files processed / median seconds. Timings depend on the machine and its load: say which.

    python bench/batch_throughput.py                          # the whole corpus, median of 3
    python bench/batch_throughput.py --only gltf usd --repeat 1
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
FOLDERS = ("bvh", "gltf", "usd")
"""The corpus folders holding animation files (SOURCES.md, inventory files are left out)."""

MODES = {
    "--jobs 1": ["--jobs", "1"],
    "--jobs 2": ["--jobs", "2"],
    "--scheduler local:2": ["--scheduler", "local:2"],
}


def make_library(dest: Path, folders: list[str]) -> None:
    for name in folders:
        shutil.copytree(CORPUS / name, dest / name)
    for p in dest.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)


def clear_outputs(library: Path) -> None:
    """Delete what an earlier run wrote (``*.kf.*``, ``*.kf2.*`` files and hidden temporaries)."""
    for p in list(library.rglob("*")):
        if p.is_file() and (".kf" in p.name or p.name.startswith(".")):
            p.unlink()


def run_once(library: Path, mode: list[str]) -> tuple[float, dict[str, int]]:
    """Wall seconds of one CLI process, and its rows counted by status."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    argv = [sys.executable, "-m", "kfusd", "compress", str(library), "--no-config", "-q", "--json", *mode]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=library, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    try:
        rows = json.loads(proc.stdout)["results"]
    except (ValueError, KeyError):
        sys.exit(f"{' '.join(mode)}: exit {proc.returncode}, no JSON: {proc.stderr.strip()[-500:]}")
    count: dict[str, int] = {}
    for r in rows:
        count[r["status"]] = count.get(r["status"], 0) + 1
    return seconds, count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per mode; the median counts (default 3)")
    ap.add_argument("--only", nargs="+", choices=FOLDERS, default=list(FOLDERS), help="corpus folders to use")
    ap.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES), metavar="MODE")
    a = ap.parse_args()
    if not CORPUS.is_dir():
        sys.exit(f"corpus not found at {CORPUS}: set KFUSD_CORPUS")
    with tempfile.TemporaryDirectory(prefix="kfusd-throughput-") as tmp:
        library = Path(tmp) / "library"
        make_library(library, a.only)
        print(f"library: {', '.join(a.only)} folders of {CORPUS.name}; {os.cpu_count()} cores; median of {a.repeat}")
        table = []
        for name in a.modes:
            times, counts = [], {}
            for _ in range(a.repeat):
                clear_outputs(library)
                seconds, counts = run_once(library, MODES[name])
                times.append(seconds)
            files = sum(counts.values())
            median = statistics.median(times)
            status = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
            runs = " ".join(f"{t:.1f}" for t in times)
            table.append((name, files, status, median, files / median, runs))
        head = ("mode", "files", "rows", "median s", "files/s", "runs s")
        rows = [(n, str(f), s, f"{m:.1f}", f"{r:.2f}", t) for n, f, s, m, r, t in table]
        widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
        for line in [head, tuple("-" * w for w in widths), *rows]:
            print("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())


if __name__ == "__main__":
    main()
