"""Wall and CPU seconds of fresh processes, for the start-up benches (``startup.py``, ``scheduler_overhead.py``).

No kfusd import here: the benches that use it time kfusd in child processes, and this process stays small. CPU
seconds are user + system of the child and every descendant it waited for (``RUSAGE_CHILDREN``), which a loaded
machine disturbs less than wall time; print ``uptime`` next to either.
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import time


def timed(argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one fresh process running ``argv`` to completion; CalledProcessError unless it
    exits 0. Its output is captured and dropped."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True)
    elapsed = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def median(argv: list[str], repeat: int) -> tuple[float, float]:
    """The median wall and the median CPU seconds of ``repeat`` fresh runs of ``argv`` (:func:`timed`)."""
    runs = [timed(argv) for _ in range(repeat)]
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)
