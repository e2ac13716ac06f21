"""Where ``--scheduler local:N`` spends its time beside ``--jobs N`` on one machine.

    python bench/scheduler_overhead.py [--files 8] [--workers 2]

Compresses ``--files`` copies of the small sample glb with ``--jobs N`` and with ``--scheduler local:N`` (fresh
processes, wall and CPU seconds of the whole tree), then times the fixed costs of a Dask LocalCluster alone:
importing ``distributed``, starting N worker processes (each a nanny and a worker, started by spawn, so each
imports Python, distributed and, on its first task, kfusd afresh) and closing them. Needs ``kfusd[dask]``.
Timings depend on the machine's load: print ``uptime`` next to them.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path

from process_time import timed

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "cmu_131_01_short.glb"


def cluster_costs(workers: int) -> list[tuple[str, float]]:
    """Seconds of: import distributed, LocalCluster up, a first trivial task, close."""
    out = []
    t = time.perf_counter()
    import distributed

    out.append(("import distributed", time.perf_counter() - t))
    t = time.perf_counter()
    cluster = distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
    )
    client = distributed.Client(cluster)
    out.append((f"LocalCluster({workers}) up", time.perf_counter() - t))
    t = time.perf_counter()
    client.submit(sum, [1, 2], pure=False).result()
    out.append(("first task (trivial)", time.perf_counter() - t))
    t = time.perf_counter()
    client.close()
    cluster.close()
    out.append(("close", time.perf_counter() - t))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    py, n = sys.executable, args.workers
    with tempfile.TemporaryDirectory() as folder:
        for i in range(args.files):
            shutil.copy(SAMPLE, Path(folder) / f"clip{i}.glb")
        runs = [("--jobs", ["--jobs", str(n)]), ("--scheduler", ["--scheduler", f"local:{n}"])]
        for name, flags in runs:
            for old in Path(folder).glob("*.kf.*"):
                old.unlink()
            argv = [py, "-m", "kfusd", "compress", *map(str, sorted(Path(folder).glob("clip*.glb"))), "-q", *flags]
            wall, cpu = timed(argv)
            print(f"{args.files} files {name} {n}: wall {wall:6.2f} s, cpu {cpu:6.2f} s")
    for name, seconds in cluster_costs(n):
        print(f"  {name:28s} {seconds:6.2f} s")


if __name__ == "__main__":
    main()
