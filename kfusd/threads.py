"""Independent work on the machine's cores: threads running code that releases the GIL (numba kernels compiled
``nogil=True``, large numpy operations), each item's result written where the serial loop would write it, so
results are bit-identical to running the items one after another.

A fresh pool per call: a process forked by ``--jobs`` never inherits a pool whose threads it does not have, and
no numba threading layer is involved (GNU OpenMP is not fork safe).

One malloc arena (glibc): by default each thread allocating gets an arena of its own, and what the threads free
stays in their arenas, out of reach of the main thread's later work: on the 20k-frame glb the peak grew by about
80 MiB. :func:`one_malloc_arena` asks glibc for a single arena; a process-wide setting, so only the ``kfusd``
command makes it (``kfusd.cli._starting_process``, before any thread runs): a program that imports kfusd keeps
glibc's default.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

MAX_WORKERS = 4
"""Most threads one call uses (this machine and CI have 2 cores)."""

_M_ARENA_MAX = -8
"""glibc's ``mallopt`` parameter for the most malloc arenas (``<malloc.h>``)."""


_arena_set = False


def one_malloc_arena() -> None:
    """Ask glibc for one malloc arena for all threads (see the module doc), once; no-op off glibc. Called by the
    ``kfusd`` command only (process-wide)."""
    global _arena_set
    if _arena_set or not sys.platform.startswith("linux"):
        return
    _arena_set = True
    import ctypes  # only where threads run (start-up time)

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt(_M_ARENA_MAX, 1)


def workers() -> int:
    """Threads worth running: the cores this process may use (``KFUSD_THREADS`` overrides; 1 = serial), at most
    :data:`MAX_WORKERS`."""
    forced = os.environ.get("KFUSD_THREADS", "").strip()
    if forced.isdigit() and int(forced) >= 1:
        return min(int(forced), MAX_WORKERS)
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_WORKERS))


def map_parts(fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
    """``[fn(x) for x in items]``, on up to :func:`workers` threads when there is more than one item; results in
    the order of ``items``; the first exception raised is re-raised (after the items running finish; the others
    do not start)."""
    n = min(workers(), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="kfusd-part")
    try:
        return list(pool.map(fn, items))
    finally:  # on an error or Ctrl-C, items not started are dropped, not run
        pool.shutdown(wait=True, cancel_futures=True)
